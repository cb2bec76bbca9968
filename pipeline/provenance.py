"""Provenance of artifacts: what produced a file, from which inputs, with which code.

Every artifact embeds a provenance record (a JSON object). It holds nothing wall-clock, so a
rerun with the same config, inputs and code writes byte-identical files. :func:`fingerprint`
condenses the part of it that decides whether a stage must rerun.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import json
import math
import os
import platform
import re
import subprocess
import time
from collections.abc import Mapping
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.determinism import determinism_environment
from pipeline.errors import ArtifactError, ConfigError
from pipeline.files import open_regular, read_regular

#: Layout version of the provenance record and of the artifacts that embed it.
SCHEMA_VERSION: int = 1
KNOWN_SCHEMA_VERSIONS: frozenset[int] = frozenset({1})

#: Folders (relative to the project root) and suffixes whose contents make up ``source_hash``.
SOURCE_FOLDERS: tuple[str, ...] = ("pipeline", "stages", "conf")
SOURCE_SUFFIXES: tuple[str, ...] = (".py", ".yaml")
#: The project's packages, whose modules a stage's source hash follows.
PACKAGES: tuple[str, ...] = ("pipeline", "stages")

#: Distributions whose versions are recorded, every one that can change a stage's bytes: the
#: numerics (numpy and scipy with their BLAS, torch with MKL, python-control, OSQP), the file
#: formats (zstandard and lz4 decide the bytes of MCAP chunks), config composition, and the
#: figures (matplotlib rasterises with its own Agg, writes PNG through pillow and embeds fonts
#: subset by fonttools). Optional extras that write artifacts are listed too (``None`` when
#: absent), so installing one changes the fingerprint of what it could touch.
TRACKED_PACKAGES: tuple[str, ...] = (
    "numpy",
    "scipy",
    "torch",
    "control",
    "osqp",
    "mcap",
    "zstandard",
    "lz4",
    "hydra-core",
    "omegaconf",
    "PyYAML",
    "matplotlib",
    "pillow",
    "fonttools",
    "kiwisolver",
    "contourpy",
    "protobuf",
    "mcap-protobuf-support",
    "foxglove-schemas-protobuf",
    "rotorpy",
    "pyulog",
    "rosbags",
)
#: A string constant naming a project module (``"pipeline.mpc"`` in a registry's module list).
_MODULE_NAME = re.compile(r"\A(?:pipeline|stages)(?:\.[A-Za-z_][A-Za-z0-9_]*)+\Z")

_REQUIRED_KEYS: dict[str, type | tuple[type, ...]] = {
    "stage": str,
    "config": dict,
    "inputs": dict,
    "code": dict,
    "versions": dict,
    "seed": (int, type(None)),
}

_HASH_BLOCK = 1 << 20
#: Digests :func:`sha256_file` computed with ``reuse``, by the file's stat key.
_DIGESTS: dict[tuple[int, int, int, int, int], str] = {}
#: A file changed less than this long before it was hashed is not remembered (the coarse
#: file-system clock lags the real one by up to a scheduler tick).
_SETTLED_NS = 50_000_000


class UnknownSchemaVersion(ArtifactError):
    """An artifact records no schema version, or one this code cannot read."""


def canonical_json(obj: Any) -> str:
    """Serialise ``obj`` to one deterministic JSON line (sorted keys, no whitespace, no NaN).

    NumPy scalars are converted to Python numbers; anything else that JSON cannot represent
    raises ``TypeError`` (a bug in the caller, not a user error).
    """
    return json.dumps(
        obj,
        sort_keys=True,
        separators=(",", ":"),
        ensure_ascii=True,
        allow_nan=False,
        default=_json_default,
    )


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"{type(obj).__name__} is not JSON-serialisable: {obj!r}")


def sha256_file(path: str | os.PathLike[str], *, reuse: bool = False) -> str:
    """Hex SHA-256 of a file's bytes.

    With ``reuse``, a digest this process computed before is returned for a file whose
    ``(device, inode, size, mtime_ns, ctime_ns)`` are unchanged since (the stages of one
    ``reproduce`` process hash the same inputs several times: as inputs, in the stale check,
    in the freshness check). Only files left alone for :data:`_SETTLED_NS` before they were
    hashed are remembered, so that a rewrite within the same tick of the file-system clock
    cannot keep a stale digest. ``verify`` and the cache's restore checks always re-hash.

    Raises
    ------
    ArtifactError
        The file is missing, not a regular file, or cannot be read.
    """
    digest = hashlib.sha256()
    fh, _ = open_regular(path)  # a FIFO or device would block or never end
    try:
        with fh:
            key = _stat_key(os.fstat(fh.fileno())) if reuse else None
            if key is not None and key in _DIGESTS:
                return _DIGESTS[key]
            while block := fh.read(_HASH_BLOCK):
                digest.update(block)
            settled = key is not None and _stat_key(os.fstat(fh.fileno())) == key
    except OSError as exc:
        raise ArtifactError(path, f"cannot read: {os_error_reason(exc)}") from None
    hexdigest = digest.hexdigest()
    if settled and max(key[3], key[4]) < time.time_ns() - _SETTLED_NS:
        _DIGESTS[key] = hexdigest
    return hexdigest


def _stat_key(info: os.stat_result) -> tuple[int, int, int, int, int]:
    return (info.st_dev, info.st_ino, info.st_size, info.st_mtime_ns, info.st_ctime_ns)


def os_error_reason(exc: OSError) -> str:
    """The lower-case reason of an ``OSError`` without its path (``"permission denied"``)."""
    return (exc.strerror or str(exc)).lower()


def source_hash(root: str | os.PathLike[str], module: str | None = None,
                also: tuple[str, ...] = ()) -> str:
    """SHA-256 over the project's sources, in sorted relative-path order.

    Parameters
    ----------
    root
        Project root.
    module
        A dotted module (``"stages.identify"``): hash only the ``.py`` files it runs, i.e. its
        file and every module of ``pipeline``/``stages`` it imports, directly or through others,
        at module level or inside functions (:func:`import_closure`), so that editing a module
        reruns only the stages that use it. Its config is hashed with the stage's config
        values, not as files. ``None`` (or a module not found under ``root``): every
        ``.py``/``.yaml`` file below ``pipeline/``, ``stages/`` and ``conf/``.
    also
        More modules the stage imports by name (a config's ``module:`` key), followed like
        ``module``.

    Each file contributes its relative POSIX path and the hash of its bytes, so renaming a file
    changes the result as much as editing it does.
    """
    root = Path(root)
    closure = import_closure(root, module, also) if module else None
    if closure:
        files = sorted(closure)
    else:
        files = sorted(
            path.relative_to(root).as_posix()
            for folder in SOURCE_FOLDERS
            if (root / folder).is_dir()
            for path in (root / folder).rglob("*")
            if path.suffix in SOURCE_SUFFIXES and path.is_file()
        )
    digest = hashlib.sha256()
    for rel in files:
        digest.update(rel.encode() + b"\0" + sha256_file(root / rel, reuse=True).encode() + b"\n")
    return digest.hexdigest()


def module_file(root: Path, name: str) -> str | None:
    """Relative path of module ``name``'s source under ``root``, if it is one of ours."""
    if name.split(".")[0] not in PACKAGES:
        return None
    base = root.joinpath(*name.split("."))
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate.relative_to(root).as_posix()
    return None


def import_closure(root: str | os.PathLike[str], module: str, also: tuple[str, ...] = ()) -> set[str]:
    """Relative paths of ``module``'s file and of every project module it imports, transitively.

    Imports are read from the syntax tree (every ``import`` statement, wherever it is), so a
    lazy import inside a function counts as much as one at the top; so is every string constant
    that names a project module (``"pipeline.mpc"`` in a registry's list of modules it imports
    by name with ``importlib``). The packages' ``__init__`` files are included with their
    modules. A package's table of lazy exports (``_EXPORTS`` in ``pipeline/__init__.py``: public
    name -> defining module) is no import of its own: ``from pipeline import KoopmanModel``
    follows the one module that name loads from, and importing the package follows none of them.
    Empty when ``module`` is not a file under ``root``; ``also`` are followed too.
    """
    root = Path(root)
    seen: set[str] = set()
    if module_file(root, module) is None:
        return seen
    todo = [module, *also]
    while todo:
        name = todo.pop()
        rel = module_file(root, name)
        if rel is None:
            todo += _lazy_export(root, name)
            continue
        if rel in seen:
            continue
        seen.add(rel)
        parts = name.split(".")
        todo += [".".join(parts[:i]) for i in range(1, len(parts))]  # parent packages
        stat = (root / rel).stat()
        todo += _imported_names(str(root / rel), stat.st_mtime_ns, stat.st_size)
    return seen


def _lazy_export(root: Path, name: str) -> list[str]:
    """The module that ``name`` (``pipeline.KoopmanModel``, a name and not a module) loads from
    through its package's lazy-export table, as a one-element list; empty if none."""
    package, _, attr = name.rpartition(".")
    rel = module_file(root, package) if package else None
    if rel is None or not rel.endswith("__init__.py"):
        return []
    stat = (root / rel).stat()
    target = dict(_export_table(str(root / rel), stat.st_mtime_ns, stat.st_size)).get(attr)
    return [target] if target else []


def _export_nodes(tree: ast.AST) -> list[ast.Dict]:
    """The dict literals assigned to ``_EXPORTS`` (a package's lazy exports) in ``tree``."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.Assign, ast.AnnAssign)) and isinstance(node.value, ast.Dict):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            if any(isinstance(t, ast.Name) and t.id == "_EXPORTS" for t in targets):
                found.append(node.value)
    return found


@functools.lru_cache(maxsize=64)
def _export_table(path: str, mtime_ns: int, size: int) -> tuple[tuple[str, str], ...]:
    """``(public name, module)`` pairs of the ``_EXPORTS`` table of a package's ``__init__``."""
    with open(path, "rb") as fh:
        tree = ast.parse(fh.read(), filename=path)
    return tuple((k.value, v.value) for table in _export_nodes(tree) for k, v in zip(table.keys, table.values)
                 if isinstance(k, ast.Constant) and isinstance(v, ast.Constant)
                 and isinstance(k.value, str) and isinstance(v.value, str))


@functools.lru_cache(maxsize=512)
def _imported_names(path: str, mtime_ns: int, size: int) -> tuple[str, ...]:
    """Every name an ``import`` statement of the file mentions (cached while the file is unchanged:
    the stages of one run share most of their modules). The modules of a lazy-export table are
    left out (:func:`_lazy_export` follows them where a name is imported)."""
    names: list[str] = []
    with open(path, "rb") as fh:
        tree = ast.parse(fh.read(), filename=path)
    exported = {id(v) for table in _export_nodes(tree) for v in table.values}
    for node in ast.walk(tree):
        if id(node) in exported:
            continue
        if isinstance(node, ast.Import):
            names += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            # `from pipeline import plots` imports a module; `from x.y import name` a name.
            names += [node.module] + [f"{node.module}.{alias.name}" for alias in node.names]
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and _MODULE_NAME.match(node.value):
            names.append(node.value)  # imported by name (importlib.import_module)
    return tuple(names)


def named_modules(config: Any) -> tuple[str, ...]:
    """Every string in ``config`` (nested mappings and lists) that names a project module: the
    modules a registry imports because a config value says so (a controller's ``module:``)."""
    if isinstance(config, Mapping):
        return tuple(name for value in config.values() for name in named_modules(value))
    if isinstance(config, (list, tuple)):
        return tuple(name for value in config for name in named_modules(value))
    return (config,) if isinstance(config, str) and _MODULE_NAME.match(config) else ()


def _git(root: Path, *args: str) -> str | None:
    # GIT_OPTIONAL_LOCKS=0: `git status` must not take index.lock while others use the tree.
    env = {**os.environ, "GIT_OPTIONAL_LOCKS": "0"}
    try:
        done = subprocess.run(
            ["git", "-C", str(root), *args],
            capture_output=True,
            text=True,
            env=env,
            timeout=30,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def code_version(root: str | os.PathLike[str], module: str | None = None,
                 also: tuple[str, ...] = ()) -> dict[str, Any]:
    """Which code is running.

    Parameters
    ----------
    root
        Project root (the folder holding ``pipeline/``).
    module
        The stage module whose sources ``source_hash`` covers (:func:`source_hash`).
    also
        Modules the stage imports by name (:func:`named_modules` of its config).

    Returns
    -------
    dict
        ``commit`` (git HEAD, or ``None`` outside a git work tree / before the first commit),
        ``dirty`` (tracked files modified, or ``None`` outside git) and ``source_hash``
        (:func:`source_hash`, always present; it identifies the code when git cannot).
    """
    root = Path(root)
    commit = dirty = None
    if _git(root, "rev-parse", "--is-inside-work-tree") == "true":
        commit = _git(root, "rev-parse", "--verify", "-q", "HEAD")
        status = _git(root, "status", "--porcelain", "--untracked-files=no")
        dirty = None if status is None else bool(status)
    return {"commit": commit, "dirty": dirty, "source_hash": source_hash(root, module, also)}


def package_versions() -> dict[str, str | None]:
    """Installed versions of the packages that shape the results (``None`` if not installed),
    plus the Python version. Read from package metadata, so nothing heavy is imported."""
    versions: dict[str, str | None] = {"python": platform.python_version()}
    for name in TRACKED_PACKAGES:
        try:
            versions[name] = version(name)
        except PackageNotFoundError:
            versions[name] = None
    return versions


def relative_artifact_path(
    path: str | os.PathLike[str], artifacts_dir: str | os.PathLike[str]
) -> str:
    """``path`` as a POSIX path relative to ``artifacts_dir`` (relative paths are taken as
    relative to ``artifacts_dir`` already).

    Raises
    ------
    ArtifactError
        ``path`` lies outside ``artifacts_dir``.
    """
    base = Path(artifacts_dir).resolve()
    full = (base / path).resolve()
    try:
        return full.relative_to(base).as_posix()
    except ValueError:
        raise ArtifactError(path, f"input lies outside artifacts_dir {base}") from None


def build_provenance(
    stage: str,
    config: Mapping[str, Any],
    inputs: Mapping[str, str | os.PathLike[str]],
    artifacts_dir: str | os.PathLike[str],
    seed: int | None,
    root: str | os.PathLike[str],
    sources: Mapping[str, str | os.PathLike[str]] | None = None,
) -> dict[str, Any]:
    """The provenance record for an artifact a stage is about to write.

    Parameters
    ----------
    stage
        Producing stage, the module name below ``stages`` (``"simulate"``).
    config
        The stage's resolved config (plain JSON-able mapping).
    inputs
        Role name -> path of every artifact the stage read. Paths are absolute or relative to
        ``artifacts_dir``; the record stores them relative to it, with their SHA-256.
    artifacts_dir
        Root folder of the artifact tree.
    seed
        Random seed the stage used, ``None`` if it is deterministic without one.
    root
        Project root, for :func:`code_version` (whose source hash covers the modules that
        ``stages.<stage>`` runs).
    sources
        Files from outside the artifact tree the stage reads (a recorded flight): recorded as
        ``sources`` {path as given: sha256}, part of the :func:`fingerprint`.

    Returns
    -------
    dict
        ``schema_version``, ``stage``, ``config``, ``inputs`` ({relative path: sha256}),
        ``code`` ({commit, dirty, source_hash}), ``versions``, ``environment``
        (:func:`determinism_environment`), ``seed``; JSON-ready.

    Raises
    ------
    ConfigError
        A config value is NaN or inf (JSON cannot hold it), keyed by its dotted path in
        ``config``, which is the command-line key when ``config`` is keyed by config section.
    ArtifactError
        An input is missing, unreadable, or outside ``artifacts_dir``.
    """
    bad = _first_non_finite(config)
    if bad is not None:
        raise ConfigError(bad[0], f"must be finite, got {bad[1]}")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))):
        raise TypeError(f"seed must be an int or None, got {seed!r}")
    hashed: dict[str, str] = {}
    for name, path in inputs.items():
        full = Path(artifacts_dir) / path
        if not os.path.lexists(full):
            raise ArtifactError(full, f"input {name!r} missing")
        hashed[relative_artifact_path(path, artifacts_dir)] = sha256_file(full, reuse=True)
    extra = {} if sources is None else {"sources": {str(p): sha256_file(p) for p in sources.values()}}
    return {
        "schema_version": SCHEMA_VERSION,
        "stage": stage,
        # A JSON round trip turns tuples, NumPy scalars and Mapping types into plain JSON values,
        # so what is hashed equals what is read back.
        "config": json.loads(canonical_json(dict(config))),
        "inputs": dict(sorted(hashed.items())),
        "code": code_version(root, f"stages.{stage}", named_modules(config)),
        "versions": package_versions(),
        "environment": determinism_environment(),
        "seed": None if seed is None else int(seed),
        **extra,
    }


def _first_non_finite(value: Any, key: str = "") -> tuple[str, float] | None:
    """Dotted key and value of the first NaN/inf number in nested mappings and lists, else
    ``None``; list entries report the key of the list."""
    if isinstance(value, Mapping):
        for name in sorted(value, key=str):
            found = _first_non_finite(value[name], f"{key}.{name}" if key else str(name))
            if found is not None:
                return found
    elif isinstance(value, (list, tuple)):
        for item in value:
            found = _first_non_finite(item, key)
            if found is not None:
                return found
    elif isinstance(value, (float, np.floating)) and not math.isfinite(value):
        return key, float(value)
    return None


def check_provenance(record: object, path: str | os.PathLike[str]) -> dict[str, Any]:
    """Validate a provenance record read from (or about to be written to) ``path``.

    Returns
    -------
    dict
        ``record`` itself.

    Raises
    ------
    UnknownSchemaVersion
        ``schema_version`` is absent or not in :data:`KNOWN_SCHEMA_VERSIONS`.
    ArtifactError
        The record is not an object or lacks a field / has one of the wrong type.
    """
    if not isinstance(record, dict):
        raise ArtifactError(
            path, f"corrupt provenance: expected a JSON object, got {type(record).__name__}"
        )
    if "schema_version" not in record:
        raise UnknownSchemaVersion(path, "unknown schema version: none recorded")
    found = record["schema_version"]
    if isinstance(found, bool) or found not in KNOWN_SCHEMA_VERSIONS:
        known = ", ".join(str(v) for v in sorted(KNOWN_SCHEMA_VERSIONS))
        raise UnknownSchemaVersion(
            path, f"unknown schema version {found!r} (this code reads {known})"
        )
    for key, kind in _REQUIRED_KEYS.items():
        if key not in record:
            raise ArtifactError(path, f"corrupt provenance: no {key!r} field")
        if not isinstance(record[key], kind) or isinstance(record[key], bool):
            raise ArtifactError(
                path, f"corrupt provenance: {key!r} has type {type(record[key]).__name__}"
            )
    if not all(isinstance(v, str) for v in record["inputs"].values()):
        raise ArtifactError(path, "corrupt provenance: 'inputs' values must be sha256 strings")
    if not isinstance(record["code"].get("source_hash"), str):
        raise ArtifactError(path, "corrupt provenance: no code.source_hash")
    return record


def parse_provenance(text: str, path: str | os.PathLike[str]) -> dict[str, Any]:
    """Parse and :func:`check_provenance` the JSON text stored in artifact ``path``."""
    try:
        record = json.loads(text)
    except ValueError as exc:
        raise ArtifactError(path, f"corrupt provenance: invalid JSON ({exc})") from None
    return check_provenance(record, path)


def fingerprint(provenance: Mapping[str, Any]) -> str:
    """Hex SHA-256 of what decides whether a stage must rerun: schema version, stage, config,
    input hashes, source hash, seed, package versions (an upgraded numpy or torch may change
    the numbers) and the thread settings (another thread count sums in another order). Commit
    and dirty flag are left out, so committing unchanged sources does not invalidate the
    cache."""
    key = {
        "schema_version": provenance["schema_version"],
        "stage": provenance["stage"],
        "config": provenance["config"],
        "inputs": provenance["inputs"],
        "source_hash": provenance["code"]["source_hash"],
        "seed": provenance["seed"],
        "versions": provenance["versions"],
        "environment": provenance.get("environment"),
    }
    if "sources" in provenance:
        key["sources"] = provenance["sources"]
    return hashlib.sha256(canonical_json(key).encode()).hexdigest()


# --------------------------------------------------------------------------------------------
# Stage manifests
# --------------------------------------------------------------------------------------------

#: Largest manifest read (a manifest lists a few dozen outputs).
MANIFEST_MAX_BYTES = 1 << 20


def safe_relative_path(rel: object) -> bool:
    """Whether ``rel`` is a POSIX path that stays below the folder it is relative to."""
    if not isinstance(rel, str) or not rel or rel.startswith("/") or "\\" in rel or "\0" in rel:
        return False
    return all(part not in ("", ".", "..") for part in rel.split("/"))


def manifest_record(stage: str, fingerprint_hex: str, outputs: Mapping[str, str],
                    sources: Mapping[str, str] | None = None) -> dict[str, Any]:
    """The manifest of a finished stage: its fingerprint and the sha256 of each output (paths
    relative to ``artifacts_dir``), and of each project module its run loaded that its static
    import closure misses (``sources``, relative to the project root; left out when none)."""
    record = {"stage": stage, "fingerprint": fingerprint_hex, "outputs": dict(sorted(outputs.items()))}
    if sources:
        record["sources"] = dict(sorted(sources.items()))
    return record


def manifest_bytes(record: Mapping[str, Any]) -> bytes:
    """How a manifest is written (indented JSON, sorted keys, final newline)."""
    return (json.dumps(dict(record), indent=2, sort_keys=True) + "\n").encode()


def _is_hex_digest(value: object) -> bool:
    return isinstance(value, str) and len(value) == 64 and all(c in "0123456789abcdef" for c in value)


def check_manifest(record: object, path: str | os.PathLike[str]) -> dict[str, Any]:
    """Validate a manifest read from ``path``; returns it.

    Raises
    ------
    ArtifactError
        Not a JSON object, or ``stage`` / ``fingerprint`` / ``outputs`` missing or malformed
        (``outputs`` must map safe relative paths to sha256 hex digests).
    """
    if not isinstance(record, dict):
        raise ArtifactError(path, f"corrupt manifest: expected a JSON object, got {type(record).__name__}")
    if not isinstance(record.get("stage"), str) or not record["stage"]:
        raise ArtifactError(path, "corrupt manifest: no 'stage' string")
    if not _is_hex_digest(record.get("fingerprint")):
        raise ArtifactError(path, "corrupt manifest: 'fingerprint' is not a sha256 hex digest")
    outputs = record.get("outputs")
    if not isinstance(outputs, dict) or not outputs:
        raise ArtifactError(path, "corrupt manifest: 'outputs' is not a non-empty object")
    for rel, digest in outputs.items():
        if not safe_relative_path(rel):
            raise ArtifactError(path, f"corrupt manifest: output path {rel!r} leaves artifacts_dir")
        if not _is_hex_digest(digest):
            raise ArtifactError(path, f"corrupt manifest: output {rel!r} has no sha256 hex digest")
    sources = record.get("sources", {})
    if not isinstance(sources, dict) or not all(
            safe_relative_path(rel) and rel.endswith(".py") and _is_hex_digest(d) for rel, d in sources.items()):
        raise ArtifactError(path, "corrupt manifest: 'sources' is not an object of module paths and sha256 digests")
    return record


def read_manifest(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read and :func:`check_manifest` the manifest at ``path`` (a regular file, bounded size).

    Raises
    ------
    ArtifactError
        Missing, unreadable, not a regular file, too large, not JSON, or malformed.
    """
    data = read_regular(path, MANIFEST_MAX_BYTES)
    try:
        record = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise ArtifactError(path, f"corrupt manifest: invalid JSON ({' '.join(str(exc).split())})") from None
    return check_manifest(record, path)
