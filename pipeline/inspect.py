"""Look inside artifacts and check that an artifact tree is consistent.

``python -m pipeline.inspect PATH [--verify] [--json] [--artifacts-dir DIR]``

* ``PATH`` an ``.npz`` file: its arrays (shape, dtype, short strings) and provenance.
* ``PATH`` an ``.mcap`` file: channels, schemas, message counts, time ranges, metadata, attachments.
* ``PATH`` a folder (an ``artifacts_dir``): every artifact below it as a DAG built from the
  provenance records (stage, inputs), with each artifact's and each stage's status.

``--verify`` starts from the stage manifests (``{stage}/manifest.json``): every output a
manifest lists, of any file type (tables, figures, ``report.md`` at the root of the tree), must
exist and hash as recorded; a stage folder without a (sound) manifest, a listed output that is
missing, a file the manifest does not list, or a stage whose last run was killed mid-swap is
``incomplete``; so is any other file below the folder that no stage wrote (a loose or truncated
file), and a folder with nothing to check fails too. Every npz / MCAP artifact is also read in full (npz member CRCs, MCAP chunk /
data / summary CRCs), checked against its schema (:mod:`pipeline.schemas`), and its recorded
input hashes are checked against the files on disk. Each file is then exactly one of ``ok``,
``stale`` (an input, or an upstream artifact, changed since), ``missing input``,
``incomplete``, ``unknown schema version`` or ``corrupt``. Exit status: 0 when all are ok (or,
without ``--verify``, when the listing worked), 1 when ``--verify`` found a problem, 2 on an
error (one line on stderr, no traceback).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from pipeline.artifacts import load_npz, read_mcap, read_provenance
from pipeline.errors import ArtifactError, PipelineError
from pipeline.files import is_regular
from pipeline.provenance import UnknownSchemaVersion, read_manifest, safe_relative_path, sha256_file
from pipeline.schemas import schema_for

OK = "ok"
STALE = "stale"
MISSING_INPUT = "missing input"
INCOMPLETE = "incomplete"
CORRUPT = "corrupt"
UNKNOWN_SCHEMA_VERSION = "unknown schema version"
#: Statuses from best to worst; a stage's status is the worst of its artifacts'.
STATUSES: tuple[str, ...] = (OK, STALE, MISSING_INPUT, INCOMPLETE, UNKNOWN_SCHEMA_VERSION, CORRUPT)
MANIFEST = "manifest.json"

ARTIFACT_SUFFIXES: tuple[str, ...] = (".npz", ".mcap")
_NS_PER_S = 1e9
_SHORT = 72


@dataclass(frozen=True)
class VerifyResult:
    """Outcome of checking one artifact.

    ``path`` is relative to the artifacts_dir (POSIX); ``stage`` and ``inputs`` come from the
    provenance (``None`` / empty when it could not be read); ``detail`` says what is wrong in one
    line (empty when ok); ``sha256`` is the artifact's current hash.
    """

    path: str
    status: str
    detail: str
    stage: str | None
    inputs: tuple[str, ...]
    sha256: str

    @property
    def ok(self) -> bool:
        """Whether the status is ``ok``."""
        return self.status == OK


class _Hashes:
    """SHA-256 of files, each computed once per check of a tree."""

    def __init__(self) -> None:
        self._known: dict[Path, str] = {}

    def __call__(self, path: Path) -> str:
        # realpath, unlike Path.resolve, does not raise on a symlink loop: hashing it then
        # reports the loop as the file's damage.
        key = Path(os.path.realpath(path))
        if key not in self._known:
            self._known[key] = sha256_file(key)
        return self._known[key]


def _relative(path: Path, artifacts_dir: Path) -> str:
    # Symlinks are not followed: a link in the tree is named where it is.
    for a, b in ((path.absolute(), artifacts_dir.absolute()),
                 (Path(os.path.realpath(path.parent)) / path.name, Path(os.path.realpath(artifacts_dir)))):
        try:
            return a.relative_to(b).as_posix()
        except ValueError:
            continue
    return path.as_posix()


def _read_checked(path: Path, deep: bool, rel: str | None = None) -> dict[str, Any]:
    """Provenance of ``path``; with ``deep`` the whole file is read and CRC-checked first, and
    checked against the schema of ``rel`` (its path in the tree), if it has one."""
    if not deep:
        return read_provenance(path)
    if path.suffix == ".npz":
        return load_npz(path, schema_for(rel) if rel else None)[1]
    if path.suffix == ".mcap":
        provenance = read_mcap(path).provenance
        assert provenance is not None, "read_mcap requires provenance by default"
        return provenance
    raise ArtifactError(path, "not an artifact (expected .npz or .mcap)")


def _check(
    path: Path, inputs_root: Path, shown_from: Path, deep: bool, hashes: _Hashes
) -> VerifyResult:
    """Check ``path``; its recorded inputs are relative to ``inputs_root``, and every path in
    the result is given relative to ``shown_from``."""
    if not path.exists():
        raise ArtifactError(path, "missing")
    rel = _relative(path, shown_from)
    try:
        digest = hashes(path)
    except ArtifactError as exc:
        return VerifyResult(rel, CORRUPT, _reason(exc), None, (), "")
    try:
        provenance = _read_checked(path, deep, _relative(path, inputs_root))
    except UnknownSchemaVersion as exc:
        return VerifyResult(rel, UNKNOWN_SCHEMA_VERSION, _reason(exc), None, (), digest)
    except ArtifactError as exc:
        return VerifyResult(rel, CORRUPT, _reason(exc), None, (), digest)
    stage, recorded = provenance["stage"], provenance["inputs"]
    in_tree = _relative(path, inputs_root)
    if "/" in in_tree and in_tree.split("/")[0] != stage:
        return VerifyResult(rel, CORRUPT, f"its provenance names stage {stage!r}, but it lies in "
                                          f"{in_tree.split('/')[0]}/", stage, (), digest)
    files, wanted = {}, {}
    unsafe = [name for name in recorded if not safe_relative_path(name)]
    if unsafe:
        return VerifyResult(rel, CORRUPT, f"corrupt provenance: input path {unsafe[0]!r} leaves "
                                          f"artifacts_dir", stage, (), digest)
    for name, digest_recorded in recorded.items():
        shown = _relative(inputs_root / name, shown_from)
        files[shown], wanted[shown] = inputs_root / name, digest_recorded
    inputs = tuple(files)
    missing = [name for name, file in files.items() if not file.is_file()]
    if missing:
        more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
        return VerifyResult(
            rel, MISSING_INPUT, f"input {missing[0]} is missing{more}", stage, inputs, digest
        )
    changed = [name for name, file in files.items() if hashes(file) != wanted[name]]
    if changed:
        more = f" (and {len(changed) - 1} more)" if len(changed) > 1 else ""
        return VerifyResult(
            rel,
            STALE,
            f"input {changed[0]} changed since this was written{more}",
            stage,
            inputs,
            digest,
        )
    return VerifyResult(rel, OK, "", stage, inputs, digest)


def inputs_root(path: str | Path, top: str | Path | None = None) -> Path:
    """The artifacts_dir that ``path``'s recorded inputs are relative to.

    That is the nearest folder above ``path`` (no higher than ``top``, if given) in which every
    recorded input exists; failing that ``top``, or ``path``'s own folder. This lets a folder
    holding several artifact trees (``artifacts/<experiment>/...``) be checked in one go.
    """
    path = Path(path)
    fallback = Path(top) if top is not None else path.parent
    try:
        names = list(read_provenance(path)["inputs"])
    except ArtifactError:
        return fallback  # the check itself reports the damage; the root does not matter then
    stop = fallback.resolve() if top is not None else None
    for folder in path.resolve().parents:
        if all((folder / name).is_file() for name in names):
            return folder
        if folder == stop:
            break
    return fallback


def _reason(exc: ArtifactError) -> str:
    # The path is reported separately; keep just what is wrong.
    text = str(exc)
    prefix = f"{exc.path}: "
    return text[len(prefix) :] if text.startswith(prefix) else text


def _manifest_status(
    path: Path, tree: Path, shown_from: Path, hashes: _Hashes
) -> tuple[str, str] | None:
    """What the stage manifest of ``path`` (in the tree rooted at ``tree``) says about it:
    ``None`` when it lists ``path`` with its current hash, else (status, detail)."""
    rel = _relative(path, tree)
    stage = rel.split("/")[0] if "/" in rel else None
    manifests = [tree / stage / MANIFEST] if stage else [
        m for m in sorted(tree.glob(f"*/{MANIFEST}")) if not m.parent.name.startswith(".")]
    for manifest_path in manifests:
        if not manifest_path.exists():
            continue
        try:
            manifest = read_manifest(manifest_path)
        except ArtifactError as exc:
            return INCOMPLETE, f"{_relative(manifest_path, shown_from)}: {_reason(exc)}"
        if rel in manifest["outputs"]:
            if hashes(path) != manifest["outputs"][rel]:
                return CORRUPT, (f"changed since its stage wrote it (sha256 differs from "
                                 f"{_relative(manifest_path, shown_from)})")
            return None
        if stage:
            return INCOMPLETE, f"not listed in {_relative(manifest_path, shown_from)}"
    if stage is None:
        return INCOMPLETE, "listed in no stage manifest"
    return INCOMPLETE, f"no manifest ({_relative(tree / stage / MANIFEST, shown_from)} is missing)"


def verify_artifact(
    path: str | Path, artifacts_dir: str | Path, *, deep: bool = True
) -> VerifyResult:
    """Check one artifact against the files its provenance names and its stage's manifest.

    Parameters
    ----------
    path
        The ``.npz`` / ``.mcap`` artifact.
    artifacts_dir
        Root the recorded input paths are relative to.
    deep
        Read the whole artifact (all CRCs, its schema) rather than just its provenance.

    Raises
    ------
    ArtifactError
        ``path`` does not exist.
    """
    root, hashes = Path(artifacts_dir), _Hashes()
    result = _check(Path(path), root, root, deep, hashes)
    if result.ok:
        found = _manifest_status(Path(path), root, root, hashes)
        if found is not None:
            result = VerifyResult(result.path, *found, result.stage, result.inputs, result.sha256)
    return result


def _visible(path: Path, root: Path) -> bool:
    return not any(part.startswith(".") for part in path.relative_to(root).parts)


def _walk(root: Path) -> list[Path]:
    """Every entry below ``root`` that is not a folder (files, links, FIFOs), hidden names
    skipped, sorted; links to folders are not followed (a link loop ends nowhere)."""
    found = []
    for folder, dirs, files in os.walk(root):
        dirs[:] = [d for d in dirs if not d.startswith(".") and not os.path.islink(os.path.join(folder, d))]
        found += [Path(folder) / f for f in files if not f.startswith(".")]
        found += [Path(folder) / d for d in os.listdir(folder)
                  if not d.startswith(".") and os.path.islink(os.path.join(folder, d))
                  and os.path.isdir(os.path.join(folder, d))]
    return sorted(found)


def find_artifacts(artifacts_dir: str | Path) -> list[Path]:
    """Every ``.npz`` / ``.mcap`` file below ``artifacts_dir``, sorted, skipping hidden names
    (temporary files, staging areas, the stage cache)."""
    root = Path(artifacts_dir)
    return [path for path in _walk(root) if path.suffix in ARTIFACT_SUFFIXES and is_regular(path)]


def dag_order(results: Iterable[VerifyResult]) -> list[VerifyResult]:
    """``results`` with every artifact after the artifacts it reads (ties by path)."""
    pending = {r.path: r for r in results}
    ordered: list[VerifyResult] = []
    while pending:
        ready = sorted(p for p, r in pending.items() if not any(i in pending for i in r.inputs))
        # A cycle cannot come from real hashes, but a hand-edited tree must still be listed.
        for path in ready or sorted(pending):
            ordered.append(pending.pop(path))
    return ordered


def _stage_folders(root: Path) -> dict[Path, Path]:
    """Stage folder -> the tree (artifacts_dir) it belongs to, for every tree below ``root``.

    A stage folder holds a manifest, or an artifact whose provenance names it (the nearest
    folder above the artifact with the stage's name); its tree is the folder above it.
    """
    folders: dict[Path, Path] = {}
    for manifest in (p for p in _walk(root) if p.name == MANIFEST):
        if manifest.parent != root:
            folders[manifest.parent] = manifest.parent.parent
    for path in find_artifacts(root):
        if any(folder in path.parents for folder in folders):
            continue
        try:
            stage = read_provenance(path)["stage"]
        except ArtifactError:
            stage = None
        parents = [p for p in path.parents if p == root or root in p.parents]
        named = [p for p in parents if p.name == stage and p != root]
        folder = named[0] if named else path.parent
        if folder != root:
            folders.setdefault(folder, folder.parent)
    return folders


def _files_below(folder: Path) -> list[Path]:
    return _walk(folder)


def verify_tree(artifacts_dir: str | Path, *, deep: bool = True) -> list[VerifyResult]:
    """Check every stage output below ``artifacts_dir`` against its stage's manifest, and every
    artifact against its schema and the inputs its provenance names (module docstring).

    An artifact whose own inputs match is still ``stale`` when one of those inputs is not ok:
    it was computed from something that must be rebuilt; so is every other file of its stage.
    The folder may also hold several artifact trees (one per experiment); each is checked on
    its own. All paths in the results are relative to ``artifacts_dir``.

    Returns
    -------
    list of VerifyResult
        In DAG order (inputs before the artifacts that read them).

    Raises
    ------
    ArtifactError
        ``artifacts_dir`` is not a folder.
    """
    root = Path(artifacts_dir)
    if not root.is_dir():
        raise ArtifactError(root, "not a folder")
    hashes = _Hashes()
    results: dict[str, VerifyResult] = {}
    folder_of: dict[str, Path] = {}

    def add(result: VerifyResult, folder: Path) -> None:
        results[result.path] = result
        folder_of[result.path] = folder

    stage_folders = _stage_folders(root)
    for folder, tree in sorted(stage_folders.items()):
        stage = folder.name
        manifest_path = folder / MANIFEST
        manifest: dict[str, Any] | None = None
        problem: tuple[str, str] | None = None
        if not manifest_path.exists():
            problem = (INCOMPLETE, f"no manifest ({_relative(manifest_path, root)} is missing)")
        else:
            try:
                manifest = read_manifest(manifest_path)
                if manifest["stage"] != stage:
                    raise ArtifactError(manifest_path, f"corrupt manifest: records stage "
                                                       f"{manifest['stage']!r}, not {stage!r}")
            except ArtifactError as exc:
                manifest = None
                add(VerifyResult(_relative(manifest_path, root), CORRUPT, _reason(exc), stage, (), ""),
                    folder)
                problem = (INCOMPLETE, f"{_relative(manifest_path, root)} is unusable")
        if (tree / ".staging" / f"{stage}.commit").exists():
            problem = (INCOMPLETE, "its stage's last run was killed while swapping in its "
                                   f"outputs; rerun `python -m stages.{stage}`")
        listed = dict(manifest["outputs"]) if manifest else {}
        present = {_relative(p, tree) for p in _files_below(folder)} - {_relative(manifest_path, tree)}
        for rel in sorted(present | set(listed)):
            path = tree / rel
            shown = _relative(path, root)
            if not (path.exists() or path.is_symlink()):
                add(VerifyResult(shown, INCOMPLETE, f"missing, but listed in "
                                 f"{_relative(manifest_path, root)}", stage, (), ""), folder)
                continue
            if path.suffix in ARTIFACT_SUFFIXES and is_regular(path):
                result = _check(path, tree, root, deep, hashes)
            else:
                try:
                    result = VerifyResult(shown, OK, "", stage, (), hashes(path))
                except ArtifactError as exc:
                    result = VerifyResult(shown, CORRUPT, _reason(exc), stage, (), "")
            if result.ok:
                if problem is not None:
                    result = VerifyResult(shown, *problem, result.stage, result.inputs, result.sha256)
                elif rel not in listed:
                    result = VerifyResult(shown, INCOMPLETE, f"not listed in "
                                          f"{_relative(manifest_path, root)}", result.stage,
                                          result.inputs, result.sha256)
                elif result.sha256 != listed[rel]:
                    result = VerifyResult(shown, CORRUPT, f"changed since its stage wrote it "
                                          f"(sha256 differs from {_relative(manifest_path, root)})",
                                          result.stage, result.inputs, result.sha256)
            add(result, folder)
    # A file at the root of a tree belongs to a stage (report.md to evaluate) or is documentation.
    for tree in sorted(set(stage_folders.values())):
        for path in sorted(p for p in tree.iterdir() if not p.is_dir() and _visible(p, tree)):
            shown = _relative(path, root)
            if shown not in results and not path.name.upper().startswith("README"):
                add(VerifyResult(shown, INCOMPLETE, "listed in no stage manifest (its stage's "
                                 "folder or manifest is gone)", None, (), ""), tree)
    # Anything else (a loose or truncated file outside every stage folder) is no stage's output.
    for path in _walk(root):
        shown = _relative(path, root)
        if shown in results or path.name.upper().startswith("README") or (
                path.name == MANIFEST and path.parent in stage_folders):
            continue
        if path.suffix in ARTIFACT_SUFFIXES and is_regular(path):
            result = _check(path, path.parent, root, deep, hashes)
            if not result.ok:
                add(result, path.parent)
                continue
        add(VerifyResult(shown, INCOMPLETE, "not the output of any stage (no stage manifest lists "
                         "it)", None, (), ""), path.parent)
    ordered = dag_order(results.values())
    for result in ordered:
        if results[result.path].ok:
            bad = [i for i in result.inputs if i in results and not results[i].ok]
            if bad:
                upstream = results[bad[0]]
                results[result.path] = VerifyResult(
                    result.path, STALE, f"upstream {upstream.path} is {upstream.status}",
                    result.stage, result.inputs, result.sha256,
                )
    # The other outputs of a stage whose artifacts are stale were computed from the same inputs.
    stale_folders = {folder_of[p]: r.path for p, r in results.items() if r.status == STALE}
    for path, result in results.items():
        folder = folder_of[path]
        if result.ok and folder in stale_folders:
            results[path] = VerifyResult(path, STALE, f"{stale_folders[folder]} of its stage is stale",
                                         result.stage, result.inputs, result.sha256)
    return [results[r.path] for r in ordered]


def stage_statuses(results: Sequence[VerifyResult]) -> dict[str, str]:
    """Stage -> worst status among its artifacts, in DAG order; artifacts whose provenance could
    not be read count under ``"(unknown)"``."""
    stages: dict[str, str] = {}
    for result in results:
        stage = result.stage or "(unknown)"
        current = stages.get(stage, OK)
        stages[stage] = max(current, result.status, key=STATUSES.index)
    return stages


# --------------------------------------------------------------------------------------------
# Descriptions
# --------------------------------------------------------------------------------------------


def _short(text: str) -> str:
    text = " ".join(text.split())
    return text if len(text) <= _SHORT else text[: _SHORT - 3] + "..."


def _size(n: int) -> str:
    value, unit = float(n), "B"
    for larger in ("kB", "MB", "GB"):
        if value < 1000:
            break
        value, unit = value / 1000, larger
    return f"{n} B" if unit == "B" else f"{value:.1f} {unit}"


def _seconds(ns: int | None) -> str:
    return "-" if ns is None else f"{ns / _NS_PER_S:.6f} s"


def describe_npz(path: Path) -> dict[str, Any]:
    """JSON-ready description of an npz artifact: arrays and provenance."""
    arrays, provenance = load_npz(path)
    listed = {}
    for name, value in arrays.items():
        if isinstance(value, str):
            listed[name] = {"shape": [], "dtype": "str", "value": _short(value)}
        else:
            listed[name] = {"shape": list(value.shape), "dtype": str(value.dtype)}
    return {
        "kind": "npz",
        "path": str(path),
        "size": path.stat().st_size,
        "sha256": sha256_file(path),
        "arrays": listed,
        "provenance": provenance,
    }


def describe_mcap(path: Path) -> dict[str, Any]:
    """JSON-ready description of an MCAP file (ours or not)."""
    content = read_mcap(path, decode=False, require_provenance=False)
    span = content.time_range
    return {
        "kind": "mcap",
        "path": str(path),
        "size": path.stat().st_size,
        "sha256": sha256_file(path),
        "message_count": content.message_count,
        "time_range_ns": list(span) if span else None,
        "channels": [
            {
                "topic": ch.topic,
                "schema": ch.schema_name,
                "schema_encoding": ch.schema_encoding,
                "message_encoding": ch.message_encoding,
                "message_count": ch.message_count,
                "start_ns": ch.start_ns,
                "end_ns": ch.end_ns,
            }
            for ch in content.channels
        ],
        "schemas": sorted({ch.schema_name for ch in content.channels if ch.schema_name}),
        "metadata": content.metadata,
        "attachments": [
            {
                "name": a.name,
                "media_type": a.media_type,
                "size": len(a.data),
                "log_time_ns": a.log_time_ns,
            }
            for a in content.attachments
        ],
        "provenance": content.provenance,
    }


def describe_tree(artifacts_dir: Path, deep: bool) -> dict[str, Any]:
    """JSON-ready description of an artifact tree: the DAG with statuses."""
    results = verify_tree(artifacts_dir, deep=deep)
    return {
        "kind": "tree",
        "path": str(artifacts_dir),
        "verified": deep,
        # Nothing to check is no success: `make verify` of a tree never built must fail.
        "ok": bool(results) and all(r.ok for r in results),
        "stages": stage_statuses(results),
        "artifacts": [asdict(r) | {"inputs": list(r.inputs)} for r in results],
    }


def _provenance_lines(provenance: dict[str, Any] | None) -> list[str]:
    if provenance is None:
        return ["provenance: none"]
    code = provenance["code"]
    commit = code.get("commit")
    state = "" if code.get("dirty") is None else (" (dirty)" if code["dirty"] else " (clean)")
    lines = [
        "provenance:",
        f"  stage {provenance['stage']}, schema version {provenance['schema_version']}, "
        f"seed {provenance['seed']}",
        f"  code {commit[:12] + state if commit else 'outside git'}, "
        f"source_hash {code['source_hash'][:16]}",
        "  versions " + ", ".join(f"{k} {v}" for k, v in provenance["versions"].items()),
        f"  config {_short(json.dumps(provenance['config'], sort_keys=True))}",
    ]
    inputs = provenance["inputs"]
    lines.append("  inputs" + ("" if inputs else " none"))
    lines += [f"    {name}  sha256 {digest[:16]}" for name, digest in inputs.items()]
    return lines


def _format_npz(info: dict[str, Any]) -> list[str]:
    lines = [f"{info['path']}  npz, {_size(info['size'])}, sha256 {info['sha256'][:16]}", "arrays:"]
    width = max((len(n) for n in info["arrays"]), default=0)
    for name, a in info["arrays"].items():
        if a["dtype"] == "str":
            lines.append(f"  {name:<{width}}  str  {json.dumps(a['value'])}")
        else:
            lines.append(f"  {name:<{width}}  {tuple(a['shape'])}  {a['dtype']}")
    return lines + _provenance_lines(info["provenance"])


def _format_mcap(info: dict[str, Any]) -> list[str]:
    span = info["time_range_ns"] or (None, None)
    lines = [
        f"{info['path']}  mcap, {_size(info['size'])}, sha256 {info['sha256'][:16]}",
        f"messages: {info['message_count']}, time {_seconds(span[0])} .. {_seconds(span[1])}",
        "channels:",
    ]
    width = max((len(ch["topic"]) for ch in info["channels"]), default=0)
    for ch in info["channels"]:
        lines.append(
            f"  {ch['topic']:<{width}}  {ch['schema'] or '(no schema)'} "
            f"[{ch['schema_encoding'] or '-'}/"
            f"{ch['message_encoding']}]  {ch['message_count']} msgs  "
            f"{_seconds(ch['start_ns'])} .. {_seconds(ch['end_ns'])}"
        )
    lines.append("schemas: " + (", ".join(info["schemas"]) or "none"))
    lines.append("metadata:" + ("" if info["metadata"] else " none"))
    for name, record in info["metadata"].items():
        if name != "provenance":
            lines += [f"  {name}.{key} = {_short(value)}" for key, value in record.items()]
    lines.append("attachments:" + ("" if info["attachments"] else " none"))
    lines += [f"  {a['name']}  {a['media_type']}  {_size(a['size'])}" for a in info["attachments"]]
    return lines + _provenance_lines(info["provenance"])


def _format_tree(info: dict[str, Any]) -> list[str]:
    artifacts = info["artifacts"]
    check = (
        "verified (full read)" if info["verified"] else "quick check (--verify reads every file)"
    )
    lines = [f"{info['path']}: {len(artifacts)} artifacts, {len(info['stages'])} stages, {check}"]
    present = {a["path"] for a in artifacts}
    width = max((len(a["path"]) for a in artifacts), default=0)
    for stage, status in info["stages"].items():
        lines.append(f"stage {stage}: {status}")
        for a in artifacts:
            if (a["stage"] or "(unknown)") != stage:
                continue
            detail = f" ({a['detail']})" if a["detail"] else ""
            lines.append(f"  {a['path']:<{width}}  {a['status']}{detail}")
            lines += [
                f"      <- {i}{'' if i in present else ' (not an artifact here)'}"
                for i in a["inputs"]
            ]
    if info["verified"]:
        counts = {s: sum(a["status"] == s for a in artifacts) for s in STATUSES}
        lines.append(
            "verify: " + ", ".join(f"{n} {s}" for s, n in counts.items() if n)
            if artifacts
            else "verify: no artifacts (nothing to verify)"
        )
    return lines


def tree_root(path: str | Path) -> Path:
    """The artifacts_dir of the artifact ``path``: the folder above the nearest folder named
    after its stage (``.../improved`` for ``.../improved/lift/lifted.npz``), else
    :func:`inputs_root`."""
    path = Path(path)
    try:
        stage = read_provenance(path)["stage"]
    except ArtifactError:
        return inputs_root(path)
    for folder in path.absolute().parents:
        if folder.name == stage:
            return folder.parent
    return inputs_root(path)


def _verify_file_info(path: Path, artifacts_dir: Path | None) -> dict[str, Any]:
    root = artifacts_dir if artifacts_dir is not None else tree_root(path)
    result = verify_artifact(path, root)
    return {
        "kind": "verify",
        "artifacts_dir": str(root),
        "ok": result.ok,
        **asdict(result),
        "inputs": list(result.inputs),
    }


def _format_verify(info: dict[str, Any]) -> list[str]:
    detail = f" ({info['detail']})" if info["detail"] else ""
    return [f"{info['path']}: {info['status']}{detail}"]


def run(
    path: Path, verify: bool, as_json: bool, artifacts_dir: Path | None = None
) -> tuple[list[str], bool]:
    """What the CLI prints for ``path`` (lines), and whether everything checked out.

    Raises
    ------
    ArtifactError
        ``path`` does not exist, is not an artifact, or (without ``--verify``) cannot be read.
    """
    if path.is_dir():
        info = describe_tree(path, deep=verify)
        lines, ok = _format_tree(info), info["ok"] or not verify
    elif not path.exists():
        raise ArtifactError(path, "no such file or folder")
    elif path.suffix not in ARTIFACT_SUFFIXES:
        raise ArtifactError(path, "not an artifact (expected .npz, .mcap or a folder)")
    elif verify:
        info = _verify_file_info(path, artifacts_dir)
        lines, ok = _format_verify(info), info["ok"]
    elif path.suffix == ".npz":
        info = describe_npz(path)
        lines, ok = _format_npz(info), True
    else:
        info = describe_mcap(path)
        lines, ok = _format_mcap(info), True
    if as_json:
        lines = [json.dumps(info, indent=2, sort_keys=True, default=_json_bytes)]
    return lines, ok


def _json_bytes(obj: object) -> str:
    if isinstance(obj, bytes):
        return obj.decode("utf-8", errors="replace")
    raise TypeError(f"{type(obj).__name__} is not JSON-serialisable")


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point; returns the exit status (0 ok, 1 verify found problems, 2 error)."""
    parser = argparse.ArgumentParser(
        prog="python -m pipeline.inspect",
        description="Show an .npz / .mcap artifact, or an artifacts folder as a DAG; "
        "--verify checks hashes and CRCs.",
    )
    parser.add_argument("path", type=Path, help="an .npz or .mcap file, or an artifacts folder")
    parser.add_argument(
        "--verify",
        action="store_true",
        help="read everything, check hashes and CRCs; exit 1 unless all ok",
    )
    parser.add_argument("--json", action="store_true", help="print JSON instead of text")
    parser.add_argument(
        "--artifacts-dir",
        type=Path,
        default=None,
        help="root the recorded inputs are relative to, for --verify of one file "
        "(default: the folder above the one named after its stage)",
    )
    args = parser.parse_args(argv)
    try:
        lines, ok = run(args.path, args.verify, args.json, args.artifacts_dir)
    except PipelineError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    try:
        print("\n".join(lines))
        sys.stdout.flush()
    except BrokenPipeError:
        # A reader such as `head` closed the pipe; point stdout at devnull so that the flush
        # at interpreter exit does not fail again.
        sys.stdout = open(os.devnull, "w")
    except OSError as exc:  # a full device
        sys.stdout = open(os.devnull, "w")
        print(f"error: stdout: cannot write: {(exc.strerror or str(exc)).lower()}", file=sys.stderr)
        return 2
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
