"""Shared test set-up: one stage cache per test session, never the repository's.

``cache_dir`` defaults to ``${oc.env:KOOPMAN_QUAD_CACHE,artifacts/.cache}``; pointing the
variable at a temporary folder keeps test runs out of ``artifacts/.cache`` and lets the
stages of one session (in-process or in subprocesses, which inherit it) share their work.
"""

from __future__ import annotations

import os
import shutil
import tempfile

_CREATED: list[str] = []


def pytest_configure(config) -> None:
    folder = tempfile.mkdtemp(prefix="koopman-quad-cache-")
    _CREATED.append(folder)
    os.environ["KOOPMAN_QUAD_CACHE"] = folder


def pytest_unconfigure(config) -> None:
    for folder in _CREATED:
        shutil.rmtree(folder, ignore_errors=True)
