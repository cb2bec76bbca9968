"""A no-op ``make reproduce`` in milliseconds: a stat stamp of everything a run depends on.

Deciding that every stage is up to date the full way costs about a second per experiment:
importing torch, matplotlib and Hydra, composing the config, hashing every input and source.
After a run of ``stages.reproduce`` that succeeded, :func:`write` records, like git's index,
the ``(size, mtime_ns, ctime_ns, inode)`` of every file the decision read or could read: the
sources and config files (``pipeline/``, ``stages/``, ``conf/``), the installed packages'
folders, and every file and folder of the experiment's ``artifacts_dir``; with the command-line
overrides and the environment variables that can change the config. :func:`up_to_date` (standard
library only, before any heavy import) compares the current stats with that record; only if all
agree does it print the lines the full check printed and end the process. Anything else (an
edited file, an override, a deleted or rewritten artifact, a new file in a stage folder, an
interrupted stage) runs the full check, which reruns exactly the stages affected.

A file rewritten in the same tick of the file-system clock as it was stat-ed would keep its
mtime; :func:`write` therefore stats only files whose mtime and ctime are older than a probe
file written just before (otherwise it waits a tick and tries again), so that any later change
moves one of them. Tools that reset mtime and ctime together cannot (ctime is set by the
kernel). ``make verify`` still re-hashes every output, whatever the stamp says.
"""

from __future__ import annotations

import fcntl
import json
import os
import sys
import sysconfig
import time
from pathlib import Path

from pipeline.determinism import DETERMINISM_ENVIRONMENT

#: The stamp's name in ``artifacts_dir`` (dot files are not artifacts: ``verify`` skips them).
STAMP_NAME = ".reproduce-stamp.json"
#: Bumped whenever what the stamp records changes.
VERSION = 2
REPO_ROOT = Path(__file__).resolve().parent.parent
SOURCE_FOLDERS = ("pipeline", "stages", "conf")
#: Environment variables that reach the composed config or the numbers.
ENVIRONMENT = ("KOOPMAN_QUAD_CACHE", "PYTHONHASHSEED", *DETERMINISM_ENVIRONMENT)
#: Names in ``artifacts_dir`` that hold no outputs (locks are touched by every run).
_PROBE_NAME = STAMP_NAME + ".tmp"
_SKIPPED = frozenset({".locks", STAMP_NAME, _PROBE_NAME})
_TICK_S = 0.005
_STAMP_MAX_BYTES = 64 << 20
#: The lock file of a run holding the folder (``stages._store.TREE_LOCK``).
TREE_LOCK_FILE = "artifacts_dir.lock"


def _overrides_supported(argv: list[str]) -> bool:
    """Plain ``key=value`` overrides only; flags (``-m``, ``--help``, ``--cfg``) and ``force``
    always take the full path."""
    for arg in argv:
        if arg.startswith("-") or "=" not in arg:
            return False
        key = arg.split("=", 1)[0].lstrip("+~")
        if key == "force" or key.startswith("hydra"):
            return False
    return True


def artifacts_dir_of(argv: list[str]) -> Path | None:
    values = [a.split("=", 1)[1] for a in argv if a.split("=", 1)[0] == "artifacts_dir"]
    if len(values) != 1 or not values[0] or "${" in values[0]:
        return None
    return Path(values[0])


def _stat(path: Path) -> list[int]:
    st = path.stat()
    return [st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino, st.st_mode]


def _walk(top: Path, skip: frozenset[str] = frozenset(), itself: bool = True) -> dict[str, list[int]]:
    """Stats of ``top`` (if ``itself``) and everything below it (``__pycache__`` and ``skip``
    names aside)."""
    found: dict[str, list[int]] = {}
    if not top.is_dir():
        return found
    if itself:
        found["."] = _stat(top)
    for folder, dirs, files in os.walk(top):
        dirs[:] = sorted(d for d in dirs if d != "__pycache__" and d not in skip)
        base = Path(folder)
        for name in sorted(dirs) + sorted(f for f in files if f not in skip):
            path = base / name
            found[path.relative_to(top).as_posix()] = _stat(path)
    return found


def signature(argv: list[str], root: Path = REPO_ROOT) -> dict | None:
    """What a full check of ``stages.reproduce argv`` depends on, or ``None`` where the fast path
    does not apply (unsupported arguments, no explicit ``artifacts_dir``, an interrupted stage)."""
    if not _overrides_supported(argv):
        return None
    artifacts = artifacts_dir_of(argv)
    if artifacts is None:
        return None
    if not artifacts.is_dir() or (artifacts / ".staging").exists():
        return None
    packages = sorted({sysconfig.get_paths()[k] for k in ("purelib", "platlib")})
    return {
        "version": VERSION,
        "argv": list(argv),
        "cwd": os.getcwd(),
        "python": [sys.executable, sys.version],
        "cpu_count": os.cpu_count(),
        "environment": {k: os.environ.get(k) for k in ENVIRONMENT},
        "packages": {p: _stat(Path(p)) if Path(p).is_dir() else None for p in packages},
        "sources": {folder: _walk(root / folder) for folder in SOURCE_FOLDERS},
        # Not the folder itself: writing the stamp changes its mtime; its entries are listed.
        "artifacts": _walk(artifacts, _SKIPPED, itself=False),
    }


def _tree_busy(artifacts: Path) -> bool:
    """Whether a run holds ``artifacts`` (``stages._runner.hold_tree``): its stamp may be about
    to stop being true, so the full check (which waits for that run) must answer."""
    try:
        fd = os.open(artifacts / ".locks" / TREE_LOCK_FILE, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except FileNotFoundError:
        return False
    except OSError:
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        return False
    except OSError:
        return True
    finally:
        os.close(fd)  # drops the shared lock


def up_to_date(argv: list[str], root: Path = REPO_ROOT) -> bool:
    """Print the recorded "up to date" lines and return True if nothing has changed since the
    stamp was written and no run holds the folder; otherwise (or without a stamp) return False
    and print nothing."""
    sig = signature(argv, root)
    artifacts = artifacts_dir_of(argv)
    if sig is None or artifacts is None or _tree_busy(artifacts):
        return False
    try:
        fd = os.open(artifacts / STAMP_NAME, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
        with os.fdopen(fd, "rb") as fh:
            stamp = json.loads(fh.read(_STAMP_MAX_BYTES))
    except (OSError, ValueError):
        return False
    if not isinstance(stamp, dict) or stamp.get("signature") != sig:
        return False
    for line in stamp.get("lines", []):
        print(line)
    return True


def write(argv: list[str], lines: list[str], root: Path = REPO_ROOT) -> None:
    """Record the stamp after a run that found or made every stage up to date and printed
    ``lines`` for them; does nothing where the fast path does not apply."""
    artifacts = artifacts_dir_of(argv)
    if artifacts is None or signature(argv, root) is None:
        return
    stamp = artifacts / STAMP_NAME
    probe = artifacts / _PROBE_NAME
    for _ in range(200):
        _write_new(probe, b"")
        now = os.lstat(probe).st_mtime_ns
        sig = signature(argv, root)
        if sig is None:
            probe.unlink(missing_ok=True)
            return
        if all(s[1] < now and s[2] < now for s in _file_stats(sig)):
            break
        time.sleep(_TICK_S)  # something was written this very tick: wait for the clock to move
    else:
        probe.unlink(missing_ok=True)
        return
    _write_new(probe, json.dumps({"signature": sig, "lines": lines}, sort_keys=True).encode())
    os.replace(probe, stamp)


def _write_new(path: Path, data: bytes) -> None:
    """Write ``path`` as a new file: a file or link planted there is unlinked, never followed."""
    path.unlink(missing_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)


def _file_stats(sig: dict) -> list[list[int]]:
    tree = [sig["artifacts"], *sig["sources"].values()]
    return [s for entries in tree for s in entries.values()]
