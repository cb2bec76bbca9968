"""A minimal ULog writer for test fixtures, written from the ULog file format specification
(PX4 docs, "ULog File Format"), independently of pyulog: a header, the flag bits, one format and
one subscription per topic, and the data messages in time order."""

from __future__ import annotations

import struct
from collections.abc import Mapping, Sequence

import numpy as np

MAGIC = b"ULog\x01\x12\x35"
#: ULog field type -> struct code.
CODES = {"uint64_t": "Q", "uint16_t": "H", "uint8_t": "B", "float": "f"}


def _message(kind: str, payload: bytes) -> bytes:
    return struct.pack("<HB", len(payload), ord(kind)) + payload


def write_ulog(path: str, topics: Mapping[str, tuple[Sequence[tuple[str, str, int]], Mapping[str, np.ndarray]]],
               start_us: int = 0) -> None:
    """Write ``topics`` (name -> (fields ``[(type, name, count)]`` with ``uint64_t timestamp``
    first, columns ``{name: (n,) or (n, count)}``)) as a ULog file at ``path``."""
    out = bytearray(MAGIC + b"\x01" + struct.pack("<Q", start_us))
    out += _message("B", bytes(16) + struct.pack("<3Q", 0, 0, 0))
    for name, (fields, _) in topics.items():
        text = "".join(f"{t}[{n}] {f};" if n > 1 else f"{t} {f};" for t, f, n in fields)
        out += _message("F", f"{name}:{text}".encode())
    data = []
    for msg_id, (name, (fields, columns)) in enumerate(topics.items()):
        out += _message("A", struct.pack("<BH", 0, msg_id) + name.encode())
        code = "<H" + "".join(CODES[t] * n for t, _, n in fields)
        for i in range(len(columns["timestamp"])):
            values = [v for _, f, n in fields for v in np.atleast_1d(columns[f][i]).tolist()]
            data.append((int(columns["timestamp"][i]), msg_id, _message("D", struct.pack(code, msg_id, *values))))
    for _, _, message in sorted(data, key=lambda d: (d[0], d[1])):
        out += message
    with open(path, "wb") as fh:
        fh.write(bytes(out))
