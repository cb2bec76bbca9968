"""Opening files that come from outside: only regular files, with their size known first; and
writing only into folders the run owns.

A FIFO, a socket or a device (or a symlink to one) named like an artifact would otherwise block
the reader forever or feed it without end. :func:`open_regular` opens without blocking, checks
with ``fstat`` on the open descriptor (no race with a rename) that the file is regular, and
refuses files over a size bound before anything is read.
"""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path
from typing import BinaryIO

from pipeline.errors import ArtifactError

#: Default bound on any artifact read (bytes); far above what any stage writes.
MAX_ARTIFACT_BYTES = 64 << 30

_KINDS = {
    stat.S_IFDIR: "a folder",
    stat.S_IFIFO: "a FIFO",
    stat.S_IFSOCK: "a socket",
    stat.S_IFCHR: "a character device",
    stat.S_IFBLK: "a block device",
}


def _reason(exc: OSError) -> str:
    return (exc.strerror or str(exc)).lower()


def open_regular(path: str | os.PathLike[str], max_bytes: int = MAX_ARTIFACT_BYTES,
                 missing: str = "missing") -> tuple[BinaryIO, int]:
    """Open ``path`` for reading if it is a regular file of at most ``max_bytes``.

    Returns
    -------
    (file, size)
        A binary file object (the caller closes it) and the file's size in bytes.

    Raises
    ------
    ArtifactError
        Missing (message ``missing``), not a regular file (``"is a FIFO, not a regular
        file"``), larger than ``max_bytes``, or unreadable.
    """
    try:
        # O_NONBLOCK: opening a FIFO without a writer must not wait for one.
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except FileNotFoundError:
        raise ArtifactError(path, missing) from None
    except IsADirectoryError:
        raise ArtifactError(path, "is a folder, not a regular file") from None
    except OSError as exc:
        raise ArtifactError(path, f"cannot read: {_reason(exc)}") from None
    try:
        info = os.fstat(fd)
        kind = stat.S_IFMT(info.st_mode)
        if kind != stat.S_IFREG:
            raise ArtifactError(path, f"is {_KINDS.get(kind, 'not a file')}, not a regular file")
        if info.st_size > max_bytes:
            raise ArtifactError(path, f"is {info.st_size:,} bytes, over the limit of {max_bytes:,}")
        os.set_blocking(fd, True)
        return os.fdopen(fd, "rb"), info.st_size
    except BaseException:
        os.close(fd)
        raise


def read_regular(path: str | os.PathLike[str], max_bytes: int = MAX_ARTIFACT_BYTES,
                 missing: str = "missing") -> bytes:
    """The bytes of a regular file of at most ``max_bytes`` (see :func:`open_regular`).

    Reads exactly the size ``fstat`` reported, so a file that grows while read is not followed.
    """
    fh, size = open_regular(path, max_bytes, missing)
    try:
        with fh:
            data = fh.read(size)
    except OSError as exc:
        raise ArtifactError(path, f"cannot read: {_reason(exc)}") from None
    if len(data) != size:
        raise ArtifactError(path, f"truncated while read ({len(data)} of {size} bytes)")
    return data


def is_regular(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` (followed if a symlink) is a regular file; never blocks."""
    try:
        return stat.S_ISREG(os.stat(path).st_mode)
    except (OSError, ValueError):
        return False





# --------------------------------------------------------------------------------------------
# Writing only where the run owns the path (a shared cache, a planted symlink)
# --------------------------------------------------------------------------------------------

_NOFOLLOW = os.O_NOFOLLOW | os.O_CLOEXEC


def owned_folder(folder: str | os.PathLike[str], root: str | os.PathLike[str]) -> Path:
    """Make ``folder`` (below ``root``) exist as real folders, refusing a symlink or a file at
    any level between ``root`` (the user's choice, which may be a link) and ``folder``.

    A link planted where the run keeps its staging area, locks or cache entries would make it
    write, or remove, files elsewhere.

    Raises
    ------
    ArtifactError
        A level is a symlink or not a folder, or cannot be created.
    """
    root, folder = Path(root), Path(folder)
    current = root
    for part in folder.relative_to(root).parts:
        current = current / part
        try:
            os.mkdir(current, 0o755)
            continue
        except FileExistsError:
            pass
        except OSError as exc:
            raise ArtifactError(current, f"cannot create: {_reason(exc)}") from None
        info = os.lstat(current)
        if stat.S_ISLNK(info.st_mode):
            raise ArtifactError(current, "is a symlink; runs write only into folders they own "
                                         "(remove the link)")
        if not stat.S_ISDIR(info.st_mode):
            raise ArtifactError(current, "is not a folder (remove it)")
    return folder


def open_nofollow(path: str | os.PathLike[str], flags: int, mode: int = 0o644) -> int:
    """``os.open`` that refuses to follow ``path`` itself if it is a symlink.

    Raises
    ------
    ArtifactError
        ``path`` is a symlink, or cannot be opened.
    """
    try:
        return os.open(path, flags | _NOFOLLOW, mode)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise ArtifactError(path, "is a symlink; refusing to write through it") from None
        raise ArtifactError(path, f"cannot open: {_reason(exc)}") from None


def create_new(path: str | os.PathLike[str], mode: int = 0o644) -> int:
    """A new, empty file at ``path`` opened for writing (its descriptor): whatever was there (a
    stale file, a planted symlink) is unlinked first, and the file is created exclusively
    without following links, so nothing but the new file is ever written.

    Raises
    ------
    OSError
        The file cannot be created (the caller words the error).
    """
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass
    return os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | _NOFOLLOW, mode)
