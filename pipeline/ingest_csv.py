"""CSV files: one recording per file, one row per sample, a header naming the columns.

``ingest.csv.columns`` maps each stream to its columns: ``time`` (one), ``position``,
``velocity``, ``angular_velocity`` (three each), ``attitude`` (four, in the order
``conventions.quaternion``) and ``input`` (four). Every stream shares the time column; rows
with an empty cell in a stream are left out of that stream only (sensors at different rates).
"""

from __future__ import annotations

import csv
from collections.abc import Mapping
from typing import Any

import numpy as np

from pipeline.errors import ArtifactError, ConfigError, DataError
from pipeline.ingest import STREAM_DIMS, Streams, stream


def read(path: str, cfg: Mapping[str, Any]) -> Streams:
    """The flight streams of the CSV file ``path`` (columns from ``cfg["csv"]["columns"]``).

    Raises
    ------
    ArtifactError
        The file is missing or unreadable.
    DataError
        A mapped column is missing, or a cell is not a number (naming the column and row).
    """
    columns = cfg["csv"]["columns"]
    for name, dim in {"time": 1, **STREAM_DIMS}.items():
        names = columns.get(name)
        if not isinstance(names, list) or len(names) != dim:
            raise ConfigError(f"csv.columns.{name}", f"must list {dim} column name(s), got {names!r}")
    try:
        with open(path, newline="") as fh:
            rows = list(csv.reader(fh))
    except FileNotFoundError:
        raise ArtifactError(path, "missing") from None
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise ArtifactError(path, f"cannot read as CSV: {' '.join(str(exc).split())}") from None
    if len(rows) < 2:
        raise DataError(f"{path}: no data rows under the header")
    header = [h.strip() for h in rows[0]]

    def values(names: list[str]) -> np.ndarray:
        out = np.full((len(rows) - 1, len(names)), np.nan)
        for j, name in enumerate(names):
            if name not in header:
                raise DataError(f"{path}: no column {name!r} (has: {', '.join(header)})")
            col = header.index(name)
            for i, row in enumerate(rows[1:]):
                cell = row[col].strip() if col < len(row) else ""
                if cell:
                    try:
                        out[i, j] = float(cell)
                    except ValueError:
                        raise DataError(f"{path}: column {name!r} row {i + 2} is not a number: {cell!r}") from None
        return out

    t = values(columns["time"])[:, 0]
    signals = {}
    for name in STREAM_DIMS:
        v = values(columns[name])
        keep = np.isfinite(v).all(axis=1) & np.isfinite(t)
        signals[name] = stream(t[keep], v[keep], name, f"{path} ({name})")
    return Streams(signals)
