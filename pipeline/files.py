"""Opening files that come from outside: only regular files, with their size known first.

A FIFO, a socket or a device (or a symlink to one) named like an artifact would otherwise block
the reader forever or feed it without end. :func:`open_regular` opens without blocking, checks
with ``fstat`` on the open descriptor (no race with a rename) that the file is regular, and
refuses files over a size bound before anything is read.
"""

from __future__ import annotations

import os
import stat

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



