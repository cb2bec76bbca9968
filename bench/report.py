"""The benchmarks' results as Markdown: ``make bench`` rewrites the generated block of
``docs/performance.md`` from ``bench/results/*.json`` with this script.

Each results file becomes a section: its lists of records (and mappings of records, e.g. one per
horizon) as tables, its other values as a list of ``key: value`` lines, nested keys joined by dots.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

BEGIN = "<!-- bench results: written by `make bench` (bench/report.py) from bench/results/*.json; do not edit -->"
END = "<!-- end of bench results -->"


def _flat(value: Any, prefix: str = "") -> dict[str, Any]:
    """Nested mappings flattened to dotted keys."""
    if not isinstance(value, dict):
        return {prefix: value}
    out: dict[str, Any] = {}
    for key, item in value.items():
        out.update(_flat(item, f"{prefix}.{key}" if prefix else str(key)))
    return out


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, list):
        return ", ".join(_cell(v) for v in value)
    return "-" if value is None else str(value)


def _table(records: list[dict[str, Any]]) -> list[str]:
    rows = [_flat(r) for r in records]
    columns = list(dict.fromkeys(k for row in rows for k in row))
    return (["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
            + ["| " + " | ".join(_cell(row.get(c)) for c in columns) + " |" for row in rows] + [""])


def _is_records(value: Any) -> bool:
    return isinstance(value, list) and bool(value) and all(isinstance(v, dict) for v in value)


def render(name: str, result: dict[str, Any]) -> list[str]:
    """One results file's section."""
    lines, scalars = [f"### {name}", ""], {}
    for key, value in result.items():
        if _is_records(value):
            lines += [f"`{key}`:", "", *_table(value)]
        elif isinstance(value, dict) and value and all(isinstance(v, dict) for v in value.values()):
            lines += [f"`{key}`:", "", *_table([{key: k, **v} for k, v in value.items()])]
        else:
            scalars.update(_flat(value, key))
    return lines + [f"- `{k}`: {_cell(v)}" for k, v in scalars.items()] + [""]


def block(paths: list[Path]) -> str:
    """The generated block for the results files ``paths``."""
    body = [line for path in paths for line in render(path.stem, json.loads(path.read_text()))]
    return "\n".join([BEGIN, "", *body, END])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", nargs="+", type=Path, help="bench/results/*.json")
    parser.add_argument("--out", type=Path, required=True, help="the page whose block is rewritten")
    args = parser.parse_args(argv)
    text = args.out.read_text()
    start, end = text.find(BEGIN), text.find(END)
    if start < 0 or end < start:
        print(f"error: {args.out}: no bench results block ({BEGIN!r} ... {END!r})", file=sys.stderr)
        return 2
    try:
        new = text[:start] + block(sorted(args.results)) + text[end + len(END):]
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    args.out.write_text(new)
    print(f"bench: {len(args.results)} results -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
