"""The process settings, besides config, code and package versions, that decide an artifact's bytes.

Standard library only: the stat stamp of a no-op ``make reproduce`` (``stages._stamp``) reads them
before anything heavy is imported.
"""

from __future__ import annotations

import os
import platform

#: Environment variables that fix how many threads reduce floats (and so the last bits of a
#: sum) or which kernels do: the Makefile sets the thread counts; an unset one means the
#: library's default, one thread per core, so the core count is recorded with it. The hash seed
#: of strings (PYTHONHASHSEED) is not among them: no output depends on it (tests/test_determinism.py).
DETERMINISM_ENVIRONMENT: tuple[str, ...] = (
    "OMP_NUM_THREADS",
    "MKL_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
    "NUMEXPR_NUM_THREADS",
    "MKL_CBWR",
    "MKL_ENABLE_INSTRUCTIONS",
    "OPENBLAS_CORETYPE",
    "KMP_DETERMINISTIC_REDUCTION",
)


def determinism_environment() -> dict[str, str | None]:
    """The settings that fix thread counts and kernels (:data:`DETERMINISM_ENVIRONMENT`), as
    set in the environment (``None`` where unset), the machine's architecture and, where a
    thread count is unset, the number of cores (that library's thread count then)."""
    found: dict[str, str | None] = {name: os.environ.get(name) for name in DETERMINISM_ENVIRONMENT}
    if any(found[name] is None for name in DETERMINISM_ENVIRONMENT if name.endswith("_THREADS")):
        found["cpu_count"] = str(os.cpu_count())
    found["machine"] = platform.machine()
    return found
