"""Where stage outputs live while they are made, how they are swapped in, and the stage cache.

Three mechanisms make a stage run a transaction (README, "Artifacts" and "Caching"):

* :class:`FolderLock`: an advisory ``flock`` per stage folder, in ``{artifacts_dir}/.locks/``.
  A stage takes its own folder's lock exclusively and its inputs' folders' locks shared, always
  in pipeline order, so no two runs write one stage folder at once, no stage reads a folder
  while it is being swapped, and no two runs can deadlock.
* :class:`Staging`: a stage writes every output below ``{artifacts_dir}/.staging/{stage}/``,
  laid out like ``artifacts_dir`` itself (``{stage}/...`` and root files such as
  ``report.md``). :meth:`Staging.commit` first writes a journal
  (``.staging/{stage}.commit``, the commit point), then renames the old stage folder aside, the
  new one in and each root file over the old one, then removes journal and staging. A run that
  finds a journal finishes the swap (roll forward); one that finds staging without a journal
  removes it (the killed run never committed). Either way the folder holds the complete old or
  the complete new result.
* :class:`StageCache`: finished outputs stored in ``{cache_dir}/{stage}/{fingerprint}/`` and
  restored by copy (a reflink where the file system has them), never by hard link: a tree's
  files share no inode with the cache or another tree, so writing one in place changes nothing
  else. A lock per fingerprint lets concurrent jobs compute a stage once; entries are published
  by renaming a finished folder into place, re-hashed against their manifest when restored, and
  dropped only when their own files are damaged (a restore that fails for want of space keeps
  the entry).

Locks, logs and temporary files are opened without following symlinks, and the folders the
runner keeps (``.locks``, ``.staging``, the cache's stage folders) must be real folders: a link
planted there (a cache on a shared path) is refused in one line, never written through.

Nothing here knows what a stage computes; ``stages._runner`` drives it.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from pipeline.artifacts import atomic_write, fsync_folder
from pipeline.errors import ArtifactError
from pipeline.files import create_new, open_nofollow, open_regular, owned_folder
from pipeline.provenance import os_error_reason, read_manifest, sha256_file

_POLL_S = 0.05


def _remove_tree(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    elif path.exists() or path.is_symlink():
        path.unlink(missing_ok=True)


class FolderLock:
    """An advisory ``flock`` on ``path`` (created with its folder), exclusive or shared.

    The exclusive holder writes its pid into the file, so that a waiting run can say whom it
    waits for. The lock goes with the process: a killed holder releases it.
    """

    def __init__(self, path: Path, what: str, shared: bool = False) -> None:
        self.path = path
        self.what = what
        self.shared = shared
        self._fd: int | None = None

    def _holder(self) -> str:
        try:
            fd = open_nofollow(self.path, os.O_RDONLY)
            try:
                pid = os.read(fd, 32).decode(errors="replace").strip()
            finally:
                os.close(fd)
        except (OSError, ArtifactError):
            return "another run"
        return f"another run (pid {pid})" if pid.isdigit() else "another run"

    def acquire(self, wait: bool, timeout: float, say: Callable[[str], None]) -> None:
        """Take the lock; wait up to ``timeout`` s (saying so once) or, unless ``wait``, refuse.

        Raises
        ------
        ArtifactError
            The lock is held by another run and ``wait`` is false, or still after ``timeout``.
        """
        try:
            # The lock folder must be the run's own, the lock file not a link to another file.
            self.path.parent.parent.mkdir(parents=True, exist_ok=True)
            owned_folder(self.path.parent, self.path.parent.parent)
            fd = open_nofollow(self.path, os.O_RDWR | os.O_CREAT)
        except OSError as exc:
            raise ArtifactError(self.path, f"cannot create lock: {os_error_reason(exc)}") from None
        except ArtifactError as exc:
            raise ArtifactError(exc.path, f"cannot lock: {str(exc)[len(exc.path) + 2:]}") from None
        mode = fcntl.LOCK_SH if self.shared else fcntl.LOCK_EX
        deadline = time.monotonic() + timeout
        told = False
        try:
            while True:
                try:
                    fcntl.flock(fd, mode | fcntl.LOCK_NB)
                    break
                except BlockingIOError:
                    holder = self._holder()
                    if not wait:
                        raise ArtifactError(self.what, f"in use by {holder}; lock=fail does not "
                                                       f"wait (lock=wait waits up to lock_timeout)")
                    if time.monotonic() >= deadline:
                        raise ArtifactError(self.what, f"still in use by {holder} after "
                                                       f"lock_timeout={timeout:g} s")
                    if not told:
                        say(f"{self.what}: in use by {holder}; waiting up to {timeout:g} s "
                            f"(lock_timeout)")
                        told = True
                    time.sleep(_POLL_S)
        except BaseException:
            os.close(fd)
            raise
        if not self.shared:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd = fd

    def release(self) -> None:
        if self._fd is not None:
            if not self.shared:
                os.ftruncate(self._fd, 0)
            os.close(self._fd)  # closing drops the flock
            self._fd = None


def lock_path(root: Path, stage: str) -> Path:
    """The lock file of ``{root}/{stage}``."""
    return root / ".locks" / f"{stage}.lock"


#: The lock a run holds on its whole ``artifacts_dir`` (``.locks/{TREE_LOCK}.lock``; the stamp's
#: fast path checks it as ``stages._stamp.TREE_LOCK_FILE``).
TREE_LOCK = "artifacts_dir"


class Staging:
    """The staging area of one stage run in ``root`` (see the module docstring).

    Call only while holding the stage's exclusive :class:`FolderLock`.
    """

    def __init__(self, root: Path, stage: str) -> None:
        self.root = root
        self.stage = stage
        self.dir = root / ".staging" / stage
        self.journal = root / ".staging" / f"{stage}.commit"

    @staticmethod
    def interrupted(root: Path, stage: str) -> bool:
        """Whether a swap of ``stage`` into ``root`` was committed but not finished."""
        return not (root / ".staging").is_symlink() and (root / ".staging" / f"{stage}.commit").is_file()

    def check(self) -> None:
        """Refuse a ``.staging`` that is a symlink or a file: the run would remove or write
        the target's files.

        Raises
        ------
        ArtifactError
            Naming ``.staging``.
        """
        parent = self.dir.parent
        if parent.is_symlink() or (parent.exists() and not parent.is_dir()):
            raise ArtifactError(parent, "is a symlink or a file, not the run's own staging folder; "
                                        "remove it")

    def recover(self) -> str | None:
        """Finish a committed swap, or drop an uncommitted staging area; what was done, if any."""
        self.check()
        if self.journal.is_file():
            self._apply(self._read_journal())
            return "finished an interrupted commit"
        if self.dir.exists() or self.dir.is_symlink():
            _remove_tree(self.dir)
            self._remove_empty_parent()
            return "removed an unfinished run's staging folder"
        return None

    def _remove_empty_parent(self) -> None:
        try:
            self.dir.parent.rmdir()  # only if no other stage is staging
        except OSError:
            pass

    def start(self) -> None:
        """An empty staging area (after :meth:`recover`)."""
        self.check()
        _remove_tree(self.dir)
        try:
            owned_folder(self.dir / self.stage, self.root)
        except OSError as exc:
            raise ArtifactError(self.dir, f"cannot write: {os_error_reason(exc)}") from None

    def files(self) -> list[str]:
        """Every file in the staging area, as a POSIX path relative to it, sorted."""
        if not self.dir.is_dir():
            return []
        return sorted(p.relative_to(self.dir).as_posix() for p in self.dir.rglob("*")
                      if p.is_file() or p.is_symlink())

    def _read_journal(self) -> list[str]:
        try:
            record = json.loads(self.journal.read_text())
            files = record["root_files"]
            if not (isinstance(files, list) and all(isinstance(f, str) and "/" not in f
                                                    and f not in ("", ".", "..") for f in files)):
                raise ValueError
            return files
        except (OSError, ValueError, KeyError, TypeError):
            # Written atomically, so an unreadable journal was damaged by hand: the commit point
            # is lost, keep the old result.
            self.journal.unlink(missing_ok=True)
            _remove_tree(self.dir)
            return []

    def commit(self, root_files: list[str]) -> None:
        """Swap the staged stage folder and ``root_files`` into ``root`` together."""
        with atomic_write(self.journal) as fh:
            fh.write((json.dumps({"stage": self.stage, "root_files": root_files}) + "\n").encode())
        self._apply(root_files)

    def _apply(self, root_files: list[str]) -> None:
        """The renames of a committed swap; each step can be redone after a kill."""
        new, live, old = self.dir / self.stage, self.root / self.stage, self.dir / f".old-{self.stage}"
        try:
            if new.is_dir():
                if live.exists() or live.is_symlink():
                    _remove_tree(old)
                    os.rename(live, old)
                os.rename(new, live)
            for name in root_files:
                if (self.dir / name).is_file():
                    os.replace(self.dir / name, self.root / name)
            fsync_folder(self.root)
        except OSError as exc:
            raise ArtifactError(live, f"cannot swap in the new outputs: {os_error_reason(exc)}") from None
        self.journal.unlink(missing_ok=True)
        _remove_tree(self.dir)
        self._remove_empty_parent()

    def discard(self) -> None:
        """Remove the staging area unless a commit is pending (then the next run finishes it)."""
        if not self.journal.exists():
            _remove_tree(self.dir)
            self._remove_empty_parent()


#: ``ioctl`` request of a reflink (``FICLONE``): a copy that shares blocks copy-on-write.
_FICLONE = 0x40049409


def copy_file(src: Path, dst: Path) -> str:
    """Copy ``src`` to a new file ``dst`` (a reflink where the file system can, else the bytes)
    and return the sha256 of what ``dst`` holds.

    ``dst`` is created exclusively (never through a link planted there) and fsync-ed; it shares
    no inode with ``src``.

    Raises
    ------
    ArtifactError
        ``src`` is not a readable regular file (its error), or ``dst`` cannot be written
        (``"cannot write: no space left on device"``).
    """
    owned = dst.parent
    try:
        owned.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ArtifactError(owned, f"cannot write: {os_error_reason(exc)}") from None
    fin, _ = open_regular(src)
    with fin:
        try:
            fd = create_new(dst)
        except OSError as exc:
            raise ArtifactError(dst, f"cannot write: {os_error_reason(exc)}") from None
        try:
            with os.fdopen(fd, "wb") as fout:
                try:
                    fcntl.ioctl(fout.fileno(), _FICLONE, fin.fileno())
                    cloned = True
                except OSError:
                    cloned = False
                digest = hashlib.sha256()
                if not cloned:
                    while block := fin.read(1 << 20):
                        digest.update(block)
                        fout.write(block)
                fout.flush()
                os.fsync(fout.fileno())
        except OSError as exc:
            dst.unlink(missing_ok=True)
            raise ArtifactError(dst, f"cannot write: {os_error_reason(exc)}") from None
    return sha256_file(dst) if cloned else digest.hexdigest()


class StageCache:
    """Stage outputs keyed by fingerprint, shared by every ``artifacts_dir`` (module docstring).

    An entry ``{folder}/{stage}/{fingerprint}/`` mirrors an artifacts_dir: the stage's
    ``{stage}/manifest.json``, every output it lists, nothing else.
    """

    def __init__(self, folder: Path) -> None:
        self.folder = folder

    def entry(self, stage: str, fingerprint: str) -> Path:
        return self.folder / stage / fingerprint

    def lock(self, stage: str, fingerprint: str) -> FolderLock:
        return FolderLock(self.folder / ".locks" / f"{fingerprint}.lock",
                          f"{self.folder} ({stage} {fingerprint[:12]})")

    def lookup(self, stage: str, fingerprint: str) -> dict[str, Any] | None:
        """The manifest of the entry for ``fingerprint``, ``None`` if there is no sound one."""
        path = self.entry(stage, fingerprint) / stage / "manifest.json"
        if not path.is_file():
            return None
        try:
            manifest = read_manifest(path)
        except ArtifactError:
            return None
        if manifest["stage"] != stage or manifest["fingerprint"] != fingerprint:
            return None
        return manifest

    def restore(self, stage: str, manifest: Mapping[str, Any], staging: Path) -> bool:
        """Copy the entry's files into ``staging``; ``False`` if one of them no longer hashes as
        its manifest says (edited or deleted: the caller computes the stage, and its publish
        replaces the entry).

        Raises
        ------
        ArtifactError
            ``staging`` cannot be written (disk full): the entry is kept.
        """
        entry = self.entry(stage, manifest["fingerprint"])
        files = {**manifest["outputs"], f"{stage}/manifest.json": None}
        for rel, digest in files.items():
            try:
                got = copy_file(entry / rel, staging / rel)
            except ArtifactError as exc:
                if Path(exc.path) == staging / rel or staging in Path(exc.path).parents:
                    raise ArtifactError(exc.path, f"cannot restore from the cache: "
                                                  f"{str(exc)[len(exc.path) + 2:]}") from None
                return False  # the entry's file is missing or unreadable
            if digest is not None and got != digest:
                return False
        return True

    def publish(self, stage: str, fingerprint: str, staging: Path, files: list[str]) -> None:
        """Store ``files`` (relative to ``staging``) as the entry for ``fingerprint``.

        The copy is made in a folder created exclusively for it; only once complete does it
        take the place of an older entry.

        Raises
        ------
        OSError, ArtifactError
            The cache folder cannot be written (the caller decides whether that matters).
        """
        entry = self.entry(stage, fingerprint)
        owned_folder(entry.parent, self.folder)
        tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{fingerprint}-", dir=entry.parent))
        aside = None
        try:
            for rel in files:
                copy_file(staging / rel, tmp / rel)
            os.chmod(tmp, 0o755)  # mkdtemp's 0700 would hide the entry from the cache's other users
            if entry.exists() or entry.is_symlink():
                # force=true recomputed it, or the old one was damaged: the new one replaces it.
                aside = Path(tempfile.mkdtemp(prefix=f".old-{fingerprint}-", dir=entry.parent))
                os.rename(entry, aside / "entry")
            os.rename(tmp, entry)
            fsync_folder(entry.parent)
        finally:
            _remove_tree(tmp)
            if aside is not None:
                _remove_tree(aside)

    def log(self, event: Mapping[str, Any]) -> None:
        """Append ``event`` as one JSON line to ``{folder}/events.jsonl`` (best effort).

        One ``write`` of a short line on an ``O_APPEND`` file, so concurrent jobs do not mix
        lines; sweeps count executions and restores from it.
        """
        line = (json.dumps(dict(event), sort_keys=True) + "\n").encode()
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            fd = open_nofollow(self.folder / "events.jsonl", os.O_WRONLY | os.O_APPEND | os.O_CREAT)
            try:
                os.write(fd, line)
            finally:
                os.close(fd)
        except OSError as exc:
            print(f"warning: {self.folder}/events.jsonl: {os_error_reason(exc)}", file=sys.stderr)
        except ArtifactError as exc:
            print(f"warning: {exc}", file=sys.stderr)
