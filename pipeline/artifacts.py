"""Artifact I/O: deterministic, atomic ``.npz`` and MCAP files that carry their provenance.

Identical inputs give byte-identical files: nothing wall-clock is written (zip member dates are
fixed, MCAP times come from simulation time) and members / messages are written in a fixed
order. Every file is written through :func:`atomic_write`, so a crash or ``kill -9`` leaves the
previous version intact.

Any unreadable, truncated or corrupt artifact raises :class:`~pipeline.errors.ArtifactError`
naming the file; one written under an unknown schema version raises its subclass
:class:`~pipeline.provenance.UnknownSchemaVersion`.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import io
import json
import os
import re
import struct
import sys
import zipfile
import zlib
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np
import zstandard
from google.protobuf.message import DecodeError
from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, DataEnd, Footer, Message, Metadata, Schema, Statistics
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, IndexType, Writer
from numpy.typing import ArrayLike, NDArray
from tqdm import tqdm

from pipeline.errors import ArtifactError, DataError
from pipeline.files import create_new, open_regular, read_regular
from pipeline.schemas import Dim, Dims, Spec, check_arrays
from pipeline.provenance import (
    UnknownSchemaVersion,
    canonical_json,
    check_provenance,
    os_error_reason,
    parse_provenance,
)

PathLike = str | os.PathLike[str]

# --------------------------------------------------------------------------------------------
# Atomic writes
# --------------------------------------------------------------------------------------------

_TEMP_NAME = re.compile(r"\A\..+\.tmp-(\d+)\Z")


def temp_path(path: PathLike) -> Path:
    """The temporary file :func:`atomic_write` uses for ``path``: ``.{name}.tmp-{pid}`` beside
    it."""
    path = Path(path)
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


@contextlib.contextmanager
def atomic_write(path: PathLike) -> Iterator[IO[bytes]]:
    """Write ``path`` all-or-nothing.

    Yields a binary file object on a temporary file in the same folder (created if needed). On a
    clean exit the data is flushed and fsync-ed, the temporary file atomically replaces ``path``
    and the folder is fsync-ed, so the new file survives a power cut. On an exception the
    temporary file is removed and ``path`` is left as it was; a ``kill -9`` leaves only a stray
    temporary file, which :func:`cleanup_stale_temps` removes.

    Raises
    ------
    ArtifactError
        The folder cannot be created or written (``"cannot write: permission denied"``), or
        writing fails (disk full, ...).
    """
    path = Path(path)
    folder = path.parent
    tmp = temp_path(path)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        # Created anew, never through a link planted at the temporary name.
        fh = os.fdopen(create_new(tmp), "wb")
    except OSError as exc:
        raise ArtifactError(folder, f"cannot write: {os_error_reason(exc)}") from None
    try:
        with fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise ArtifactError(path, f"cannot write: {os_error_reason(exc)}") from exc
        raise
    fsync_folder(folder)


def fsync_folder(folder: Path) -> None:
    """Make renames and new files in ``folder`` durable (best effort where unsupported)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        # Some file systems (network mounts) refuse to open folders; the rename is done anyway.
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # Same as above: fsync on a folder is unsupported there, not a failed write.
    finally:
        os.close(fd)


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        # A stage cleans up before it writes, so a temp with its own pid was left by an earlier
        # process that happened to get the same pid.
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def cleanup_stale_temps(folder: PathLike) -> list[Path]:
    """Remove temporary files (``.*.tmp-{pid}``) left in ``folder`` by killed writers.

    Files whose writer process is still running are kept, so writers in other processes may
    share the folder; call it before this process starts writing there. Sub-folders are not
    searched.

    Returns
    -------
    list of Path
        The files removed, sorted.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return []
    removed = []
    for entry in sorted(folder.iterdir()):
        match = _TEMP_NAME.match(entry.name)
        if match and entry.is_file() and not _pid_alive(int(match.group(1))):
            entry.unlink(missing_ok=True)
            removed.append(entry)
    return removed


def _missing(path: Path, producer: str | None) -> ArtifactError:
    if producer:
        return ArtifactError(path, f"missing; run `python -m stages.{producer}` first")
    return ArtifactError(path, "missing")


def _missing_text(producer: str | None) -> str:
    return f"missing; run `python -m stages.{producer}` first" if producer else "missing"


def _read_bytes(path: Path, producer: str | None = None) -> bytes:
    try:
        return read_regular(path, missing=_missing_text(producer))
    except MemoryError:
        raise ArtifactError(path, f"too large to read into memory ({path.stat().st_size:,} bytes)") from None


# --------------------------------------------------------------------------------------------
# npz
# --------------------------------------------------------------------------------------------

#: npz member holding the provenance record as a JSON string.
PROVENANCE_KEY = "__provenance__"

_KEY = re.compile(r"\A[A-Za-z0-9_][A-Za-z0-9_.\-]*\Z")
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)
_ZIP_UNIX = 3
_ZIP_MODE = 0o100644 << 16  # regular file, rw-r--r--



def _storable(key: str, value: NDArray[Any] | str) -> NDArray[Any]:
    if isinstance(value, str):
        return np.array(value)
    array = np.asarray(value)
    if array.dtype.hasobject:
        raise TypeError(f"{key}: object arrays need pickle; store text as str")
    # C order makes the bytes depend on the values only, not on the caller's memory layout.
    return array if array.flags.c_contiguous else array.copy(order="C")


def save_npz(
    path: PathLike, arrays: Mapping[str, NDArray[Any] | str], provenance: Mapping[str, Any]
) -> None:
    """Write ``arrays`` and ``provenance`` to an ``.npz`` file, atomically and byte-reproducibly.

    Parameters
    ----------
    path
        Destination; its folder is created if needed.
    arrays
        Member name -> array (any shape / non-object dtype, stored as given) or ``str`` (stored as
        a 0-d unicode array). Names are ``[A-Za-z0-9_][A-Za-z0-9_.-]*``.
    provenance
        Record from :func:`pipeline.provenance.build_provenance`, stored as JSON in the member
        ``__provenance__``.

    Notes
    -----
    Members are uncompressed, in sorted order, dated 1980-01-01 with mode 0644, so equal inputs
    give equal bytes. ``np.load(path)`` reads the file (no pickle needed).
    """
    members: dict[str, NDArray[Any]] = {}
    for key, value in arrays.items():
        if not isinstance(key, str) or not _KEY.match(key) or key == PROVENANCE_KEY:
            raise ValueError(f"invalid npz member name {key!r}")
        members[key] = _storable(key, value)
    members[PROVENANCE_KEY] = np.array(canonical_json(check_provenance(dict(provenance), path)))
    with (
        atomic_write(path) as fh,
        zipfile.ZipFile(fh, "w", zipfile.ZIP_STORED, allowZip64=True) as zf,
    ):
        for key in sorted(members):
            info = zipfile.ZipInfo(f"{key}.npy", date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_STORED
            info.create_system = _ZIP_UNIX
            info.external_attr = _ZIP_MODE
            with zf.open(info, "w", force_zip64=True) as member:
                np.lib.format.write_array(member, members[key], allow_pickle=False)


#: Most bytes the compressed members of one npz may inflate to. The artifacts store members
#: uncompressed (as large as the file); a compressed member comes from elsewhere, and a few kB
#: of deflated zeros must not make a reader allocate gigabytes.
NPZ_MAX_INFLATED_BYTES = 64 << 20


def _check_inflated(path: Path, infos: list[zipfile.ZipInfo]) -> None:
    """Refuse an npz whose compressed members declare more than :data:`NPZ_MAX_INFLATED_BYTES`
    together, before any is read (zipfile reads no more than a member declares)."""
    inflated = sum(i.file_size for i in infos if i.compress_type != zipfile.ZIP_STORED)
    if inflated > NPZ_MAX_INFLATED_BYTES:
        raise ArtifactError(path, f"corrupt npz: compressed members would inflate to {inflated:,} bytes, "
                                  f"over the limit of {NPZ_MAX_INFLATED_BYTES:,} (a decompression bomb?)")


def _member_fits(info: zipfile.ZipInfo, fh: IO[bytes], file_size: int) -> None:
    """Refuse a member whose declared sizes could not come from a file of ``file_size`` bytes,
    before its array is allocated (a forged header must not exhaust memory)."""
    # Deflate expands at most ~1032-fold; stored members are as large as they say.
    ratio = 1 if info.compress_type == zipfile.ZIP_STORED else 1032
    if info.compress_size > file_size or info.file_size > ratio * max(info.compress_size, 1):
        raise ValueError(f"declares {info.file_size:,} bytes in a file of {file_size:,}")
    version = np.lib.format.read_magic(fh)
    if version == (1, 0):
        shape, _, dtype = np.lib.format.read_array_header_1_0(fh)
    elif version == (2, 0):
        shape, _, dtype = np.lib.format.read_array_header_2_0(fh)
    else:
        raise ValueError(f"unsupported npy format version {version}")
    count = 1
    for size in shape:
        count *= int(size)
    if dtype.hasobject:
        raise ValueError("object arrays are not allowed")
    if count * dtype.itemsize > info.file_size:
        raise ValueError(f"array of shape {tuple(shape)} {dtype} is larger than the member")
    fh.seek(0)


def _read_npz_members(path: Path, producer: str | None, only: str | None = None) -> dict[str, Any]:
    """Members of an npz file (0-d unicode arrays as ``str``), CRC-checked; only ``only`` if
    given."""
    raw, file_size = open_regular(path, missing=_missing_text(producer))
    members: dict[str, Any] = {}
    where = ""
    # Once the file is open, any failure (including OSError from seeking to a damaged offset, or
    # tokenize/syntax errors from a damaged npy header) means the bytes are bad.
    try:
        with raw, zipfile.ZipFile(raw) as zf:
            _check_inflated(path, zf.infolist())
            for info in zf.infolist():
                where = f"member {info.filename!r}: "
                if not info.filename.endswith(".npy"):
                    raise ArtifactError(path, f"corrupt npz: unexpected {where[:-2]}")
                key = info.filename[: -len(".npy")]
                if only is not None and key != only:
                    continue
                if key in members:
                    raise ArtifactError(path, f"corrupt npz: duplicate {where[:-2]}")
                with zf.open(info) as fh:
                    _member_fits(info, fh, file_size)
                    array = np.lib.format.read_array(fh, allow_pickle=False)
                    # Reading to the end makes zipfile check the member's CRC.
                    if fh.read(1):
                        raise ArtifactError(
                            path, f"corrupt npz: {where}trailing bytes after the array"
                        )
                members[key] = (
                    array.item() if array.ndim == 0 and array.dtype.kind == "U" else array
                )
    except ArtifactError:
        raise
    except Exception as exc:  # noqa: BLE001 - untrusted bytes: every failure is "corrupt"
        raise ArtifactError(path, f"corrupt npz: {where}{_one_line(exc)}") from None
    return members


def _npz_provenance(path: Path, members: Mapping[str, Any]) -> dict[str, Any]:
    if PROVENANCE_KEY not in members:
        raise UnknownSchemaVersion(path, f"unknown schema version: no {PROVENANCE_KEY} member")
    if not isinstance(members[PROVENANCE_KEY], str):
        raise ArtifactError(path, f"corrupt npz: {PROVENANCE_KEY} is not a string")
    return parse_provenance(members[PROVENANCE_KEY], path)


def check_producer(path: PathLike, provenance: Mapping[str, Any], producer: str | None,
                   writers: Sequence[str] = ()) -> None:
    """Refuse an artifact whose provenance names another stage than ``producer`` (if given) or
    one of ``writers``, the other stages that write ``producer``'s folder (``stages.config.FOLDERS``:
    ingest writes where simulate writes).

    Raises
    ------
    ArtifactError
        The recorded stage differs: the file was copied or renamed from another stage's outputs.
    """
    if producer is not None and provenance["stage"] != producer and provenance["stage"] not in writers:
        raise ArtifactError(path, f"its provenance says stage {provenance['stage']!r} wrote it, not "
                                  f"{producer!r}: not this stage's output")


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def check_schema(
    path: PathLike, arrays: Mapping[str, Any], schema: Mapping[str, Spec | Sequence[Dim]],
    dims: Dims | None = None,
) -> None:
    """Check that ``arrays`` has every key of ``schema`` (see :func:`pipeline.schemas.check_arrays`).

    Raises
    ------
    ArtifactError
        A key is missing, or its kind, shape, values or finiteness do not match.
    """
    check_arrays(path, arrays, schema, dims)


def load_npz(
    path: PathLike,
    schema: Mapping[str, Spec | Sequence[Dim]] | None = None,
    *,
    producer: str | None = None,
    writers: Sequence[str] = (),
    dims: Dims | None = None,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Read an ``.npz`` artifact written by :func:`save_npz`.

    Parameters
    ----------
    path
        The file.
    schema
        Optional key -> :class:`~pipeline.schemas.Spec` (or bare shape), see :func:`check_schema`.
    producer
        Stage that writes the file; a missing file then says
        ``run `python -m stages.<producer>` first``, and one whose provenance names another
        stage is refused.
    writers
        Other stages that write ``producer``'s folder, whose files are accepted too.
    dims
        Dimension sizes bound by other files read by the same stage (cross-file shapes).

    Returns
    -------
    arrays : dict
        Member name -> ``np.ndarray`` (strings come back as ``str``), without the provenance.
    provenance : dict
        The embedded provenance record.

    Raises
    ------
    ArtifactError
        Missing, truncated or corrupt file, bad member, missing key or wrong shape.
    UnknownSchemaVersion
        No provenance, or one with a schema version this code does not know.
    """
    path = Path(path)
    arrays = _read_npz_members(path, producer)
    provenance = _npz_provenance(path, arrays)
    check_producer(path, provenance, producer, writers)
    del arrays[PROVENANCE_KEY]
    if schema:
        check_schema(path, arrays, schema, dims)
    return arrays, provenance


def read_npz_text(path: PathLike, key: str, *, producer: str | None = None) -> str:
    """The text member ``key`` of an ``.npz`` artifact, reading no other member (a stage that
    needs the record of a large file, e.g. the vehicle in ``trajectories.npz``'s ``params``).

    Raises
    ------
    ArtifactError
        Missing or corrupt file, or no text member ``key``.
    """
    path = Path(path)
    members = _read_npz_members(path, producer, only=key)
    if not isinstance(members.get(key), str):
        raise ArtifactError(path, f"missing key {key!r} (a JSON text)")
    return members[key]


# --------------------------------------------------------------------------------------------
# CSV tables
# --------------------------------------------------------------------------------------------

#: Largest CSV table read (the stages write a few kB).
CSV_MAX_BYTES = 64 << 20
_CSV_KINDS = {"str": str, "float": float, "int": int}


def read_csv(
    path: PathLike, columns: Mapping[str, str], *, missing: str = "missing"
) -> list[dict[str, str]]:
    """Rows of a CSV table (as written by :func:`pipeline.tables.to_csv`), checked.

    Parameters
    ----------
    path
        The file (a regular file of at most :data:`CSV_MAX_BYTES`).
    columns
        Column -> ``"str"``, ``"float"`` or ``"int"``: each must be present and every value
        must parse as that kind (``float`` accepts ``nan``).
    missing
        Message when the file does not exist.

    Returns
    -------
    list of dict
        Each row as column -> text, unchanged (so tables built from it keep their formatting).

    Raises
    ------
    ArtifactError
        Missing, unreadable or not UTF-8, malformed CSV, a missing column or a bad value; the
        message names the row and column.
    """
    data = read_regular(path, CSV_MAX_BYTES, missing)
    try:
        reader = csv.DictReader(io.StringIO(data.decode("utf-8"), newline=""))
        fields = reader.fieldnames or []
        rows = list(reader)
    except UnicodeDecodeError:
        raise ArtifactError(path, "not UTF-8 text") from None
    except csv.Error as exc:
        raise ArtifactError(path, f"malformed CSV ({_one_line(exc)})") from None
    absent = [c for c in columns if c not in fields]
    if absent:
        raise ArtifactError(path, f"missing column {absent[0]!r} (has: {', '.join(map(str, fields)) or 'nothing'})")
    for number, row in enumerate(rows, start=2):
        for column, kind in columns.items():
            value = row.get(column)
            try:
                if value is None:
                    raise ValueError
                _CSV_KINDS[kind](value)
            except ValueError:
                what = "a number" if kind == "float" else "an integer" if kind == "int" else "text"
                raise ArtifactError(path, f"line {number}: {column!r} is not {what}: {value!r}") from None
    return rows


# --------------------------------------------------------------------------------------------
# MCAP
# --------------------------------------------------------------------------------------------

#: Metadata record holding the provenance JSON under key ``"json"``.
PROVENANCE_RECORD = "provenance"
JSON_MESSAGE_ENCODING = "json"
PROTOBUF_ENCODING = "protobuf"

_NS_PER_S = 1_000_000_000
_FOOTER_SIZE = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, crc
_DATA_END_SIZE = 1 + 8 + 4  # opcode, length, data_section_crc
_MAGIC = b"\x89MCAP0\r\n"


@dataclasses.dataclass(frozen=True)
class McapChannel:
    """A channel to write: topic, protobuf message class (its full name is the schema name) and
    channel metadata."""

    topic: str
    message_type: type
    metadata: Mapping[str, str] = dataclasses.field(default_factory=dict)

    @property
    def schema_name(self) -> str:
        """The message type's full protobuf name, e.g. ``foxglove.FrameTransforms``."""
        return self.message_type.DESCRIPTOR.full_name


@dataclasses.dataclass(frozen=True)
class McapAttachment:
    """A file embedded in an MCAP (e.g. a config YAML); ``log_time_ns`` is simulation time."""

    name: str
    media_type: str
    data: bytes
    log_time_ns: int = 0


@dataclasses.dataclass(frozen=True)
class McapChannelInfo:
    """A channel as read back, with its message count and log-time range (ns, ``None`` if empty)."""

    topic: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    message_encoding: str
    metadata: dict[str, str]
    message_count: int
    start_ns: int | None
    end_ns: int | None


@dataclasses.dataclass(frozen=True)
class McapContent:
    """Everything in an MCAP file.

    ``messages`` maps topic -> list of ``(log_time_ns, message)`` in time order, the message
    decoded into a dict (:func:`message_dict` for protobuf, ``json.loads`` for JSON), or its raw
    bytes when read with ``decode=False`` or in another encoding.
    ``provenance`` is the parsed ``"provenance"`` metadata record, ``None`` if there is none.
    """

    channels: tuple[McapChannelInfo, ...]
    messages: dict[str, list[tuple[int, Any]]]
    metadata: dict[str, dict[str, str]]
    attachments: tuple[McapAttachment, ...]
    provenance: dict[str, Any] | None

    @property
    def message_count(self) -> int:
        """Total number of messages."""
        return sum(ch.message_count for ch in self.channels)

    @property
    def time_range(self) -> tuple[int, int] | None:
        """``(first, last)`` log time over all messages (ns), ``None`` if there are none."""
        starts = [ch.start_ns for ch in self.channels if ch.start_ns is not None]
        ends = [ch.end_ns for ch in self.channels if ch.end_ns is not None]
        return (min(starts), max(ends)) if starts else None


def seconds_to_ns(t: float | ArrayLike) -> int | NDArray[np.int64]:
    """Simulation time (s, scalar or array) -> integer nanoseconds for MCAP log times.

    Rounded to the nearest ns, so ``k * dt`` maps to the same integer on every run.

    Raises
    ------
    ValueError
        A time is negative or not finite.
    """
    seconds = np.asarray(t, dtype=np.float64)
    if not np.all(np.isfinite(seconds)) or np.any(seconds < 0):
        raise ValueError("times must be finite and >= 0 s")
    ns = np.rint(seconds * _NS_PER_S).astype(np.int64)
    return int(ns) if ns.ndim == 0 else ns


def json_record(obj: Any) -> dict[str, str]:
    """An MCAP metadata record (str -> str) holding ``obj`` as canonical JSON under ``"json"``."""
    return {"json": canonical_json(obj)}


def _log_time(topic: str, t: object) -> int:
    if isinstance(t, bool) or not isinstance(t, (int, np.integer)) or not 0 <= t < 2**64:
        raise ValueError(f"log time on {topic!r} must be an integer number of ns >= 0, got {t!r}")
    return int(t)


def _str_map(what: str, mapping: Mapping[str, str]) -> dict[str, str]:
    if not all(isinstance(k, str) and isinstance(v, str) for k, v in mapping.items()):
        raise TypeError(f"{what}: keys and values must be str")
    return dict(mapping)


def write_mcap(
    path: PathLike,
    channels: Sequence[McapChannel],
    messages: Iterable[tuple[str, int, Mapping[str, Any]]],
    metadata: Mapping[str, Mapping[str, str]] | None = None,
    attachments: Iterable[McapAttachment] = (),
    *,
    provenance: Mapping[str, Any],
    progress: bool = False,
) -> None:
    """Write a Foxglove-ready MCAP file, atomically and byte-reproducibly.

    Parameters
    ----------
    path
        Destination; its folder is created if needed.
    channels
        Channels in the order they are registered; topics must be unique.
    messages
        ``(topic, log_time_ns, message)`` with integer ns from simulation time (see
        :func:`seconds_to_ns`) and a message of the channel's protobuf class, or its serialized
        bytes (:mod:`pipeline.recording` encodes those). Written sorted by (log time, channel
        order), ties in the given order; publish time = log time, sequence = per-channel index.
    metadata
        Record name -> {str: str}, e.g. ``{"config": json_record(cfg)}``; written sorted by name.
    attachments
        Embedded files, in the given order.
    provenance
        Record from :func:`pipeline.provenance.build_provenance`, stored as the metadata record
        ``"provenance"`` = ``{"json": ...}``.
    progress
        Show a tqdm bar over the messages written (only when stderr is a terminal).

    Notes
    -----
    Protobuf messages with ``protobuf`` schemas (each a ``FileDescriptorSet`` of the message's
    file and its dependencies, as ``mcap-protobuf-support`` builds them), zstd-compressed chunks,
    chunk, data-section and summary CRCs, full indexes and statistics.

    Raises
    ------
    ArtifactError
        The file cannot be written.
    """
    # Imported here: protobuf is not needed by the stages' up-to-date checks, which read no MCAP.
    from mcap_protobuf.schema import build_file_descriptor_set

    records = {PROVENANCE_RECORD: json_record(check_provenance(dict(provenance), path))}
    for name, record in (metadata or {}).items():
        if name == PROVENANCE_RECORD:
            raise ValueError(f"metadata record {PROVENANCE_RECORD!r} is written from `provenance`")
        records[name] = _str_map(f"metadata {name!r}", record)
    order: dict[str, int] = {}
    for index, channel in enumerate(channels):
        if channel.topic in order:
            raise ValueError(f"duplicate MCAP topic {channel.topic!r}")
        order[channel.topic] = index
    encoded = []
    for topic, log_time, message in messages:
        if topic not in order:
            raise ValueError(f"message on unregistered topic {topic!r}")
        t = _log_time(topic, log_time)
        if not isinstance(message, bytes):
            if not isinstance(message, channels[order[topic]].message_type):
                raise TypeError(f"message on {topic!r} is a {type(message).__name__}, "
                                f"not {channels[order[topic]].schema_name}")
            message = message.SerializeToString(deterministic=True)
        encoded.append((t, order[topic], message))
    encoded.sort(key=lambda item: (item[0], item[1]))

    with atomic_write(path) as fh:
        writer = Writer(
            fh,
            compression=CompressionType.ZSTD,
            index_types=IndexType.ALL,
            enable_crcs=True,
            enable_data_crcs=True,
        )
        writer.start()
        for name in sorted(records):
            writer.add_metadata(name, records[name])
        for attachment in attachments:
            writer.add_attachment(
                create_time=0,
                log_time=_log_time(attachment.name, attachment.log_time_ns),
                name=attachment.name,
                media_type=attachment.media_type,
                data=bytes(attachment.data),
            )
        schema_ids: dict[str, int] = {}
        channel_ids = []
        for channel in channels:
            if channel.schema_name not in schema_ids:
                schema_ids[channel.schema_name] = writer.register_schema(
                    channel.schema_name, PROTOBUF_ENCODING,
                    build_file_descriptor_set(channel.message_type).SerializeToString(deterministic=True),
                )
            channel_ids.append(
                writer.register_channel(
                    channel.topic,
                    PROTOBUF_ENCODING,
                    schema_ids[channel.schema_name],
                    _str_map(f"channel {channel.topic!r} metadata", channel.metadata),
                )
            )
        sequence = [0] * len(channel_ids)
        show = progress and sys.stderr.isatty()
        with tqdm(total=len(encoded), disable=not show, desc=f"write {Path(path).name}", unit="msg",
                  unit_scale=True, leave=False) as bar:
            for i, (t, index, data) in enumerate(encoded):
                writer.add_message(
                    channel_ids[index], log_time=t, data=data, publish_time=t, sequence=sequence[index]
                )
                sequence[index] += 1
                if i % 4096 == 4095:
                    bar.update(4096)
        writer.finish()


class _Corrupt(Exception):
    """A structural inconsistency the mcap library itself does not check."""


# Whatever the mcap library or the decompressors raise on damaged bytes.
_MCAP_FAILURES = (
    McapError,
    _Corrupt,
    struct.error,
    ValueError,
    EOFError,
    zstandard.ZstdError,
    KeyError,
    IndexError,
    OverflowError,
    MemoryError,
    RuntimeError,
    TypeError,  # a protobuf schema that does not build
    DecodeError,
)


def _describe_mcap_failure(exc: BaseException) -> str:
    if isinstance(exc, McapError) and not str(exc):
        return (
            "truncated (unexpected end of file)"
            if isinstance(exc, EndOfFile)
            else type(exc).__name__
        )
    return _one_line(exc)


def _check_tail(data: bytes, footer: Footer | None, data_end: DataEnd | None) -> None:
    """The footer must end the file, the summary section must match its CRC, and the data-end
    record must sit intact right before the summary (no CRC covers the data-end record itself)."""
    if footer is None or len(data) < _FOOTER_SIZE + len(_MAGIC):
        raise _Corrupt("no footer")
    at = len(data) - len(_MAGIC) - _FOOTER_SIZE
    opcode, length, summary_start, offset_start, crc = struct.unpack(
        "<BQQQI", data[at : -len(_MAGIC)]
    )
    if (opcode, length, summary_start, offset_start, crc) != (
        Opcode.FOOTER,
        _FOOTER_SIZE - 9,
        footer.summary_start,
        footer.summary_offset_start,
        footer.summary_crc,
    ):
        raise _Corrupt("bytes after the footer")
    start = summary_start or at
    if not _DATA_END_SIZE <= start <= at:
        raise _Corrupt(f"summary offset {summary_start} out of range")
    if data_end is None or struct.unpack_from("<BQI", data, start - _DATA_END_SIZE) != (
        Opcode.DATA_END,
        _DATA_END_SIZE - 9,
        data_end.data_section_crc,
    ):
        # Without an intact data-end record the data-section CRC was not (or wrongly) checked.
        raise _Corrupt("damaged or missing data end record")
    if crc != 0:
        actual = zlib.crc32(data[start : at + _FOOTER_SIZE - 4])
        if actual != crc:
            raise _Corrupt(f"summary CRC mismatch: expected {crc}, calculated {actual}")


def _remember(table: dict[int, Any], record: Schema | Channel, what: str) -> None:
    # The summary section repeats schemas and channels; a copy that differs means damage.
    if table.setdefault(record.id, record) != record:
        raise _Corrupt(f"conflicting {what} records for id {record.id}")


def message_dict(message: Any) -> dict[str, Any]:
    """A decoded protobuf message as a dict of its fields (nested messages as dicts, repeated
    fields as lists); a proto2 field that is not set is left out."""
    out: dict[str, Any] = {}
    for field in message.DESCRIPTOR.fields:
        value = getattr(message, field.name)
        if field.is_repeated:
            out[field.name] = [message_dict(v) for v in value] if field.message_type else list(value)
        elif field.has_presence and not message.HasField(field.name):
            continue
        else:
            out[field.name] = message_dict(value) if field.message_type else value
    return out


def _protobuf_decoder(decoders: dict[int, Any], channel: Channel, schemas: Mapping[int, Schema]) -> Any:
    """The decoding function of ``channel``'s protobuf schema (built once per schema)."""
    if channel.schema_id not in decoders:
        from mcap_protobuf.decoder import DecoderFactory

        decoder = DecoderFactory().decoder_for(PROTOBUF_ENCODING, schemas.get(channel.schema_id))
        if decoder is None:
            raise _Corrupt(f"channel {channel.topic!r}: protobuf messages without a protobuf schema")
        decoders[channel.schema_id] = decoder
    return decoders[channel.schema_id]
#: Most bytes an MCAP file's chunks may decompress to, as a multiple of the file's size (with
#: :data:`MCAP_MIN_INFLATED_BYTES` for small files). The recordings compress about 3-fold.
MCAP_MAX_INFLATION = 32
MCAP_MIN_INFLATED_BYTES = 16 << 20


def _check_chunk_sizes(fh: IO[bytes], size: int) -> None:
    """Walk the top-level records of an MCAP file of ``size`` bytes (seeking past each) and
    refuse chunks that declare more decompressed bytes than the file could honestly hold: the
    decompressor allocates what a chunk declares."""
    limit = max(MCAP_MIN_INFLATED_BYTES, MCAP_MAX_INFLATION * size)
    at, total = len(_MAGIC), 0
    while at + 9 <= size:
        fh.seek(at)
        head = fh.read(9 + 24)
        if len(head) < 9:
            break
        opcode, length = struct.unpack_from("<BQ", head)
        if opcode == Opcode.CHUNK and len(head) == 33:
            total += struct.unpack_from("<Q", head, 9 + 16)[0]  # after start and end times
            if total > limit:
                raise _Corrupt(f"chunks declare {total:,} decompressed bytes in a file of "
                               f"{size:,}, over the limit of {limit:,} (a decompression bomb?)")
        if opcode == Opcode.FOOTER:
            break
        at += 9 + length
    fh.seek(0)


def _parse_mcap(data: bytes, decode: bool) -> McapContent:
    """Every record of an MCAP file, all CRCs checked; ``provenance`` is left ``None``."""
    _check_chunk_sizes(io.BytesIO(data), len(data))
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    per_channel: dict[int, list[tuple[int, Any]]] = {}
    metadata: dict[str, dict[str, str]] = {}
    attachments: list[McapAttachment] = []
    statistics: Statistics | None = None
    footer: Footer | None = None
    data_end: DataEnd | None = None
    decoders: dict[int, Any] = {}
    reader = StreamReader(io.BytesIO(data), validate_crcs=True, record_size_limit=len(data))
    for record in reader.records:
        if isinstance(record, Schema):
            _remember(schemas, record, "schema")
        elif isinstance(record, Channel):
            _remember(channels, record, "channel")
        elif isinstance(record, Message):
            channel = channels.get(record.channel_id)
            if channel is None:
                raise _Corrupt(f"message on unknown channel id {record.channel_id}")
            payload: Any = bytes(record.data)
            if decode and channel.message_encoding == JSON_MESSAGE_ENCODING:
                payload = json.loads(payload)
            elif decode and channel.message_encoding == PROTOBUF_ENCODING:
                payload = message_dict(_protobuf_decoder(decoders, channel, schemas)(payload))
            per_channel.setdefault(record.channel_id, []).append((record.log_time, payload))
        elif isinstance(record, Metadata):
            if record.name in metadata:
                raise _Corrupt(f"duplicate metadata record {record.name!r}")
            metadata[record.name] = dict(record.metadata)
        elif isinstance(record, Attachment):
            attachments.append(
                McapAttachment(record.name, record.media_type, bytes(record.data), record.log_time)
            )
        elif isinstance(record, Statistics):
            statistics = record
        elif isinstance(record, DataEnd):
            data_end = record
        elif isinstance(record, Footer):
            footer = record
    _check_tail(data, footer, data_end)
    counts = {cid: len(msgs) for cid, msgs in per_channel.items()}
    if statistics is not None and (
        statistics.message_count != sum(counts.values())
        or {cid: n for cid, n in statistics.channel_message_counts.items() if n} != counts
    ):
        raise _Corrupt("statistics disagree with the messages found")

    infos = []
    messages: dict[str, list[tuple[int, Any]]] = {}
    for cid in sorted(channels):
        channel = channels[cid]
        schema = schemas.get(channel.schema_id)
        if channel.schema_id and schema is None:
            raise _Corrupt(
                f"channel {channel.topic!r} refers to missing schema id {channel.schema_id}"
            )
        msgs = sorted(per_channel.get(cid, []), key=lambda m: m[0])
        messages.setdefault(channel.topic, []).extend(msgs)
        infos.append(
            McapChannelInfo(
                topic=channel.topic,
                schema_name=schema.name if schema else "",
                schema_encoding=schema.encoding if schema else "",
                schema_data=bytes(schema.data) if schema else b"",
                message_encoding=channel.message_encoding,
                metadata=dict(channel.metadata),
                message_count=len(msgs),
                start_ns=msgs[0][0] if msgs else None,
                end_ns=msgs[-1][0] if msgs else None,
            )
        )
    return McapContent(tuple(infos), messages, metadata, tuple(attachments), provenance=None)


def _mcap_provenance(path: Path, metadata: Mapping[str, Mapping[str, str]]) -> dict[str, Any]:
    record = metadata.get(PROVENANCE_RECORD)
    if record is None:
        raise UnknownSchemaVersion(
            path, f"unknown schema version: no {PROVENANCE_RECORD!r} metadata record"
        )
    if "json" not in record:
        raise ArtifactError(
            path, f"corrupt MCAP: {PROVENANCE_RECORD!r} metadata record has no 'json' key"
        )
    return parse_provenance(record["json"], path)


def read_mcap(
    path: PathLike,
    *,
    decode: bool = True,
    require_provenance: bool = True,
    producer: str | None = None,
) -> McapContent:
    """Read and fully validate an MCAP file.

    Every record is parsed and the chunk, data-section and summary CRCs are checked, so any
    flipped byte or truncation is reported.

    Parameters
    ----------
    path
        The file.
    decode
        Decode protobuf and JSON messages into dicts (``False`` keeps raw bytes; faster for
        listings).
    require_provenance
        Raise :class:`UnknownSchemaVersion` if there is no ``"provenance"`` metadata record
        (``False`` to read MCAP files from elsewhere).
    producer
        Stage that writes the file, named in the error when it is missing.

    Raises
    ------
    ArtifactError
        Missing file, or ``"corrupt MCAP: <what>"`` for any damage.
    UnknownSchemaVersion
        The provenance is absent (when required) or of an unknown schema version.
    """
    path = Path(path)
    data = _read_bytes(path, producer)
    try:
        content = _parse_mcap(data, decode)
    except _MCAP_FAILURES as exc:
        raise ArtifactError(path, f"corrupt MCAP: {_describe_mcap_failure(exc)}") from None
    if require_provenance or PROVENANCE_RECORD in content.metadata:
        content = dataclasses.replace(content, provenance=_mcap_provenance(path, content.metadata))
        check_producer(path, content.provenance, producer)
    return content


def read_provenance(path: PathLike) -> dict[str, Any]:
    """The provenance of an ``.npz`` or ``.mcap`` artifact, reading as little as possible.

    Unlike :func:`load_npz` / :func:`read_mcap` this does not check the rest of the file.

    Raises
    ------
    ArtifactError
        Missing or unreadable file, unknown suffix, or damaged provenance.
    UnknownSchemaVersion
        No provenance, or an unknown schema version.
    """
    path = Path(path)
    if path.suffix == ".npz":
        return _npz_provenance(path, _read_npz_members(path, None, only=PROVENANCE_KEY))
    if path.suffix != ".mcap":
        raise ArtifactError(path, "not an artifact (expected .npz or .mcap)")
    fh, size = open_regular(path)
    try:
        with fh:
            # The seeking reader finds metadata via the summary index, decompressing no chunk;
            # without one it reads every record, so the chunks' declared sizes are checked first.
            _check_chunk_sizes(fh, size)
            metadata = {m.name: dict(m.metadata) for m in make_reader(fh).iter_metadata()}
    except _MCAP_FAILURES as exc:
        raise ArtifactError(path, f"corrupt MCAP: {_describe_mcap_failure(exc)}") from None
    except OSError as exc:
        raise ArtifactError(path, f"cannot read: {os_error_reason(exc)}") from None
    return _mcap_provenance(path, metadata)
