"""What every stage entry point shares: config to pipeline objects, inputs, outputs, caching, errors.

A stage is a function ``body(run: StageRun) -> str`` (it returns its one-line summary). It reads
inputs through ``run.load_npz`` (checked against :mod:`pipeline.schemas`) and writes every
output through ``run``'s writers, which add provenance and write into a staging area.
:func:`execute` runs a stage as a transaction (``stages._store``): under a lock per stage
folder, it skips a stage whose manifest (``{artifacts_dir}/{stage}/manifest.json``: the
fingerprint of what decided the outputs, and each output's sha256) is fresh, restores one whose
fingerprint is in the stage cache, or runs the body, and swaps the outputs and the manifest in
together. :class:`StageTask` is the picklable Hydra task function; :func:`hydra_entry` builds
a stage's ``main``, with every user error as one line (exit 2) and Ctrl-C as one line (130).
"""

from __future__ import annotations

import contextlib
import importlib
import io
import math
import os
import signal
import sys
import tempfile
import time
import traceback
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Callable, Iterator

import hydra
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

import numpy as np

from pipeline import artifacts, provenance, resources, schemas
from pipeline.errors import ArtifactError, ConfigError, PipelineError, ResourceError
from pipeline.observables import Lifting
from pipeline.schemas import Dims
from stages._store import TREE_LOCK, FolderLock, StageCache, Staging, lock_path
from stages import sweep
from stages.config import FOLDERS, IMPORTED, STAGE_ORDER, STAGES, Config, register

register()
sweep.register_resolvers()  # the multirun default of artifacts_dir

REPO_ROOT = Path(__file__).resolve().parent.parent
#: Longest file name and path the runner writes (Linux limits; checked before anything is made).
NAME_MAX = 255
PATH_MAX = 4096



@contextmanager
def config_section(prefix: str) -> Iterator[None]:
    """Re-raise a pipeline ``ConfigError`` on a field with the config group in front of its key."""
    try:
        yield
    except ConfigError as err:
        raise err.prefixed(prefix) from None


def section(cfg: DictConfig, key: str) -> dict[str, Any]:
    """A config section as plain Python containers (lists, dicts, scalars); ``{}`` for an emptied one
    (``controller=[]`` leaves no node at all)."""
    node = OmegaConf.select(cfg, key)
    return {} if node is None else OmegaConf.to_container(node, resolve=True)  # type: ignore[return-value]


@dataclass
class StageRun:
    """One execution of a stage: where its inputs are, and writers for its outputs.

    Outputs go to the staging area (``staging``, laid out like ``artifacts_dir``) and are
    swapped into ``root`` together with the manifest once the body has returned.
    """

    stage: str
    cfg: DictConfig
    root: Path
    inputs: dict[str, Path]
    provenance: dict[str, Any]
    outputs: list[str] = field(default_factory=list)
    #: The stage folder written (:data:`FOLDERS`); empty: the stage's own.
    folder: str = ""
    staging: Path | None = None
    dims: Dims = field(default_factory=Dims)
    _figure_bar: Any = field(default=None, repr=False)
    #: Children writing outputs beside the body (:meth:`write_aside`): pid -> read end of a pipe.
    _aside: dict[int, int] = field(default_factory=dict, repr=False)
    _quiet: bool = field(default=False, repr=False)

    @property
    def progress(self) -> bool:
        """Whether to show progress bars: asked for, stderr is a terminal, and this is not a
        quiet child of :meth:`write_aside` (whose bars would overwrite the body's)."""
        return bool(self.cfg.progress) and sys.stderr.isatty() and not self._quiet

    @property
    def _base(self) -> Path:
        return self.staging if self.staging is not None else self.root

    def path(self, rel: str) -> Path:
        """Where the output ``{stage}/{rel}`` is written while the stage runs (its staging area)."""
        return self._base / (self.folder or self.stage) / rel

    def load_npz(self, rel: str, schema: dict[str, Any] | None = None) -> tuple[dict, dict]:
        """Arrays and provenance of the input ``rel`` (relative to ``artifacts_dir``), checked
        against its schema in :mod:`pipeline.schemas` (and ``schema``, if given); named
        dimensions must agree across the inputs of one run."""
        producer = STAGES[self.stage][1][rel]
        full = {**(schema or {}), **(schemas.schema_for(rel) or {})}
        writers = tuple(stage for stage, folder in FOLDERS.items() if folder == producer)
        return artifacts.load_npz(self.inputs[rel], schema=full, producer=producer, writers=writers,
                                  dims=self.dims)

    def load_lifting(self, rel: str, arrays: dict) -> Lifting:
        """The lifting stored in the input ``rel`` (already loaded as ``arrays``)."""
        source = str(self.inputs[rel])
        lifting = Lifting.from_json(str(arrays["lifting"]), source=source)
        if not lifting.is_fitted:
            raise ArtifactError(source, "lifting: RBF centres missing (the lifting was never fitted)")
        if "names" in arrays and np.shape(arrays["names"]) != (lifting.dim,):
            raise ArtifactError(source, f"lifting has {lifting.dim} coordinates but 'names' has "
                                        f"shape {np.shape(arrays['names'])}")
        return lifting

    def _record(self, rel: str, at_root: bool = False) -> Path:
        rel = rel if at_root else f"{self.folder or self.stage}/{rel}"
        if not provenance.safe_relative_path(rel) or (at_root and "/" in rel):
            raise ValueError(f"output path {rel!r} must stay inside the stage's folder")
        if rel not in self.outputs:
            self.outputs.append(rel)
        return self._base / rel

    def save_npz(self, rel: str, arrays: dict[str, Any]) -> None:
        artifacts.save_npz(self._record(rel), arrays, self.provenance)

    def write_mcap(self, rel: str, channels: list, messages: Any, metadata: dict | None = None) -> None:
        artifacts.write_mcap(self._record(rel), channels, messages, metadata, provenance=self.provenance,
                             progress=self.progress)

    def write_bytes(self, rel: str, data: bytes) -> None:
        """Write ``data`` to ``{stage}/{rel}`` (a file in a format of its own, e.g. a ROS 2 bag)."""
        with artifacts.atomic_write(self._record(rel)) as fh:
            fh.write(data)

    def write_text(self, rel: str, text: str, at_root: bool = False) -> None:
        """Write ``text`` to ``{stage}/{rel}``, or to ``{artifacts_dir}/{rel}`` with ``at_root``."""
        with artifacts.atomic_write(self._record(rel, at_root)) as fh:
            fh.write(text.encode())

    def save_figure(self, fig: Any, rel_stem: str) -> None:
        """Write ``fig`` as ``{rel_stem}.png`` and ``.pdf`` (deterministic bytes), counted on the
        stage's figures progress bar (a figure takes up to a second or so, a stage's several)."""
        from pipeline import figure_files

        self._record(rel_stem + ".png")
        self._record(rel_stem + ".pdf")
        if self._figure_bar is None:
            from tqdm import tqdm

            self._figure_bar = tqdm(desc=f"{self.stage}: save figures", unit=" files", leave=False,
                                    disable=not self.progress)
        self._figure_bar.set_postfix_str(Path(rel_stem).name, refresh=False)
        figure_files.save_figure(fig, self.path(rel_stem))
        self._figure_bar.update(2)

    def write_aside(self, rels: list[str], write: Callable[[], None], progress: bool = False) -> None:
        """Call ``write()`` in a forked child process while the body goes on with other work.

        ``write`` writes exactly the outputs ``rels`` (relative to the stage's folder) through this
        run's writers, from data the body already holds; encoding and compressing a recording is
        pure Python, so a second process is the way to use a second core for it. The child's
        bytes are the ones the body would have written itself. The runner waits for every child
        once the body has returned (:meth:`join_aside`); a child's failure fails the stage, a
        :class:`PipelineError` with its one line. Modules ``write`` needs must be imported
        before (a child must not import: another thread may hold the import lock). The child
        shows progress bars only with ``progress`` (the body must show none meanwhile: the bars
        would overwrite each other).
        """
        for rel in rels:
            self._record(rel)
        read_fd, write_fd = os.pipe()
        for stream in (sys.stdout, sys.stderr):
            stream.flush()
        pid = os.fork()
        if pid == 0:  # the child: never returns
            status = 1
            try:
                os.close(read_fd)
                self._quiet, self._aside = not progress, {}
                write()
                status = 0
            except BaseException as exc:  # noqa: BLE001 - reported to the parent, which raises
                kind = "pipeline" if isinstance(exc, PipelineError) else "bug"
                text = str(exc) if kind == "pipeline" else traceback.format_exc()
                with contextlib.suppress(OSError):
                    os.write(write_fd, f"{kind}\n{text}".encode())
            finally:
                os._exit(status)
        os.close(write_fd)
        self._aside[pid] = read_fd

    def join_aside(self) -> None:
        """Wait for the children of :meth:`write_aside`; raise the first one's failure."""
        failure = None
        while self._aside:
            pid, read_fd = self._aside.popitem()
            with os.fdopen(read_fd, "rb") as fh:
                report = fh.read().decode(errors="replace")
            _, status = os.waitpid(pid, 0)
            code = os.waitstatus_to_exitcode(status)
            if code != 0 and failure is None:
                kind, _, text = report.partition("\n")
                if kind == "pipeline":
                    failure = PipelineError(text)
                else:
                    failure = RuntimeError(f"stage {self.stage}: a child writing its outputs "
                                           f"ended with status {code}\n{text}")
        if failure is not None:
            raise failure

    def close(self) -> None:
        """End the stage's progress bars; stop children still writing (the body failed)."""
        if self._figure_bar is not None:
            self._figure_bar.close()
            self._figure_bar = None
        for pid, read_fd in self._aside.items():
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)
            with contextlib.suppress(ChildProcessError):
                os.waitpid(pid, 0)
            os.close(read_fd)
        self._aside = {}


#: Top-level config keys that decide how a stage runs, never what it computes: left out of every
#: fingerprint, of the report's config dump and of a sweep job's folder name, so outputs do not
#: depend on them.
RUNTIME_KEYS: tuple[str, ...] = sweep.RUNTIME_KEYS
#: Stage config entry meaning "every top-level key but the runtime ones" (evaluate's report
#: shows the whole config, so all of it decides evaluate's outputs).
ALL_KEYS = "*"


def say(line: str) -> None:
    """Print one line to stdout; a reader that went away (``| head``) is not a failure, any
    other failed write (a full device) is an :class:`ArtifactError` naming stdout."""
    try:
        print(line, flush=True)
    except BrokenPipeError:
        _stdout_to_devnull()
    except OSError as exc:
        _stdout_to_devnull()
        raise ArtifactError("stdout", f"cannot write: {provenance.os_error_reason(exc)}") from None


def _stdout_to_devnull() -> None:
    # Point the stdout fd at /dev/null so the flush at interpreter exit cannot fail again.
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):
        pass


class _PipeSafeStdout(io.TextIOBase):
    """stdout that turns a closed pipe into silence instead of an exception (``| head``), and a
    failed write (``> /dev/full``) into a one-line :class:`ArtifactError`."""

    def __init__(self, stream: IO[str]) -> None:
        self.stream = stream
        self.closed_pipe = False

    def write(self, text: str) -> int:
        if not self.closed_pipe:
            try:
                self.stream.write(text)
            except OSError as exc:
                self._failed(exc)
        return len(text)

    def flush(self) -> None:
        if not self.closed_pipe:
            try:
                self.stream.flush()
            except OSError as exc:
                self._failed(exc)

    def _failed(self, exc: OSError) -> None:
        """A reader that went away is silence; any other failure (a full device) is one line."""
        self.closed_pipe = True
        _stdout_to_devnull()
        if not isinstance(exc, BrokenPipeError):
            raise ArtifactError("stdout", f"cannot write: {provenance.os_error_reason(exc)}") from None

    @property
    def encoding(self) -> str:  # type: ignore[override]
        return self.stream.encoding

    @property
    def errors(self) -> str | None:  # type: ignore[override]
        return self.stream.errors

    def isatty(self) -> bool:
        return self.stream.isatty()

    def fileno(self) -> int:
        return self.stream.fileno()


def _check_name_lengths(key: str, folder: Path) -> None:
    """Refuse a path whose parts or total length the file system cannot hold (ENAMETOOLONG)."""
    full = folder.absolute()
    for part in full.parts:
        if len(os.fsencode(part)) > NAME_MAX:
            raise ConfigError(key, f"folder name {part[:24]!r}... is {len(os.fsencode(part))} bytes, "
                                   f"over the file system's limit of {NAME_MAX}")
    # Room for the longest name written below it (.staging/evaluate/evaluate/figures/...).
    if len(os.fsencode(str(full))) + 160 > PATH_MAX:
        raise ConfigError(key, f"path is {len(os.fsencode(str(full)))} bytes, too long for the "
                               f"file system's limit of {PATH_MAX} with the files written below it")


def _check_writable(root: Path, key: str = "artifacts_dir") -> None:
    """Fail before any work if ``root`` could not be written; creates nothing."""
    _check_name_lengths(key, root)
    existing = root.absolute()
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise ConfigError(key, f"{existing} is not a folder")
    try:
        # A real probe: os.access says yes to root even on read-only mounts.
        with tempfile.TemporaryFile(dir=existing):
            pass
    except OSError as err:
        raise ConfigError(key, f"cannot write in {existing}: {err.strerror}") from None


def rerun_hint(producer: str, root: Path) -> str:
    """The command that rebuilds ``producer``'s outputs in ``root``."""
    return f"`python -m stages.{producer} artifacts_dir={root}`"


def _check_apart(root: Path, cache_dir: Path) -> None:
    """Refuse a cache inside a folder a run replaces (a stage folder, the staging area, the
    tree itself), and a tree inside one of the cache's: one would remove or overwrite the other."""
    tree, cache = Path(os.path.abspath(root)), Path(os.path.abspath(cache_dir))

    def within(inner: Path, outer: Path) -> bool:
        return inner == outer or (inner.is_relative_to(outer)
                                  and inner.relative_to(outer).parts[0] in (*STAGES, ".staging", ".locks"))

    if within(cache, tree):
        raise ConfigError("cache_dir", f"{cache} lies inside artifacts_dir {tree}, in a folder a run replaces; "
                                       f"put it beside (the default is artifacts/.cache)")
    if within(tree, cache):
        raise ConfigError("artifacts_dir", f"{tree} lies inside a folder of cache_dir {cache}; put it beside")


def _manifest_path(root: Path, stage: str) -> Path:
    return root / stage / "manifest.json"


def _is_fresh(root: Path, folder: str, fingerprint: str, stage: str) -> bool:
    try:
        manifest = provenance.read_manifest(_manifest_path(root, folder))
    except ArtifactError:
        return False
    if manifest["fingerprint"] != fingerprint or manifest["stage"] != stage:
        return False
    if not sources_unchanged(manifest):
        return False
    for rel, digest in manifest["outputs"].items():
        try:
            if provenance.sha256_file(root / rel, reuse=True) != digest:
                return False
        except ArtifactError:
            return False
    # A file in the stage folder that the manifest does not list makes it incomplete.
    listed = set(manifest["outputs"]) | {f"{folder}/manifest.json"}
    return all(p.relative_to(root).as_posix() in listed
               for p in (root / folder).rglob("*") if not p.is_dir())


def _check_not_imported(root: Path, folder: str, stage: str) -> None:
    """Refuse to replace data another stage brought in from outside (:data:`IMPORTED`)."""
    try:
        writer = provenance.read_manifest(_manifest_path(root, folder))["stage"]
    except ArtifactError:
        return
    if writer != stage and writer in IMPORTED:
        raise ArtifactError(root / folder, f"holds flights brought in by `python -m stages.{writer}`; "
                                           f"`{stage}` would overwrite them: rerun with force=true to do so")


def sources_unchanged(manifest: dict[str, Any]) -> bool:
    """Whether the project modules the stage's body loaded beyond its static import closure
    (``sources`` of its manifest: imported in a way no source shows) still hash as they did."""
    for rel, digest in manifest.get("sources", {}).items():
        try:
            if provenance.sha256_file(REPO_ROOT / rel, reuse=True) != digest:
                return False
        except ArtifactError:
            return False
    return True


def _loaded_beyond(before: set[str], closure: set[str]) -> dict[str, str]:
    """Project modules imported since ``before`` whose files are not in ``closure``, with their
    sha256."""
    found = {}
    for name in set(sys.modules) - before:
        rel = provenance.module_file(REPO_ROOT, name)
        if rel is not None and rel not in closure:
            found[rel] = provenance.sha256_file(REPO_ROOT / rel, reuse=True)
    return dict(sorted(found.items()))


def _check_not_stale(root: Path, input_specs: dict[str, str]) -> None:
    """Refuse inputs written from upstream files that have changed since (a failed rerun upstream).

    Without this a stage could combine, say, a new ``model.npz`` with a ``lqr.npz`` designed on
    the previous one.
    """
    digests: dict[str, str] = {}
    for rel, producer in input_specs.items():
        for upstream, digest in artifacts.read_provenance(root / rel).get("inputs", {}).items():
            if not provenance.safe_relative_path(upstream):
                raise ArtifactError(root / rel, f"corrupt provenance: input path {upstream!r} "
                                                f"leaves artifacts_dir")
            path = root / upstream
            if upstream not in digests:
                digests[upstream] = provenance.sha256_file(path, reuse=True) if path.is_file() else ""
            if digests[upstream] != digest:
                change = "changed" if digests[upstream] else "disappeared"
                raise ArtifactError(root / rel, f"stale: {upstream} {change} since it was written; "
                                                f"rerun {rerun_hint(producer, root)} first")


def stage_config(cfg: DictConfig, keys: tuple[str, ...]) -> dict[str, Any]:
    """The config sections ``keys`` of ``cfg`` (``ALL_KEYS``: every non-runtime key), resolved."""
    if ALL_KEYS in keys:
        keys = tuple(k for k in cfg if k not in RUNTIME_KEYS)
    return {k: OmegaConf.to_container(cfg[k], resolve=True) if OmegaConf.is_config(cfg[k])
            else cfg[k] for k in keys}


@dataclass(frozen=True)
class RunSettings:
    """The runtime keys of a config (see :data:`RUNTIME_KEYS`), checked."""

    cache: bool
    cache_dir: Path
    wait: bool
    lock_timeout: float
    memory_budget_gib: float

    @classmethod
    def of(cls, cfg: DictConfig) -> "RunSettings":
        if cfg.lock not in LOCK_MODES:
            raise ConfigError("lock", f"must be one of {', '.join(LOCK_MODES)}, got {cfg.lock!r}")
        timeout = float(cfg.lock_timeout)
        if not (math.isfinite(timeout) and timeout >= 0):
            raise ConfigError("lock_timeout", f"must be a finite number of seconds >= 0, got {cfg.lock_timeout}")
        budget = float(cfg.memory_budget_gib)
        if not (math.isfinite(budget) and budget > 0):
            raise ConfigError("memory_budget_gib", f"must be a finite number > 0, got {cfg.memory_budget_gib}")
        if not str(cfg.artifacts_dir).strip():
            raise ConfigError("artifacts_dir", "must not be empty")
        if cfg.cache and not str(cfg.cache_dir).strip():
            raise ConfigError("cache_dir", "must not be empty (or set cache=false)")
        return cls(bool(cfg.cache), Path(str(cfg.cache_dir)), cfg.lock == "wait", timeout, budget)


LOCK_MODES: tuple[str, ...] = ("wait", "fail")


def _log(cache: StageCache | None, stage: str, outcome: str, fp: str, root: Path, seconds: float) -> None:
    if cache is not None:
        cache.log({"stage": stage, "outcome": outcome, "fingerprint": fp,
                   "artifacts_dir": str(root.absolute()), "seconds": round(seconds, 3),
                   "pid": os.getpid()})


@contextmanager
def _locked(root: Path, stage: str, producers: list[str], settings: RunSettings) -> Iterator[None]:
    """Hold ``stage``'s folder lock exclusively and its inputs' shared, taken in pipeline order."""
    wanted = sorted({*producers, stage}, key=list(STAGES).index)
    held: list[FolderLock] = []
    try:
        for name in wanted:
            lock = FolderLock(lock_path(root, name), str(root / name), shared=name != stage)
            lock.acquire(settings.wait, settings.lock_timeout, say)
            held.append(lock)
        yield
    finally:
        for lock in reversed(held):
            lock.release()


@contextmanager
def hold_tree(root: Path, settings: RunSettings) -> Iterator[None]:
    """Hold ``root`` (an ``artifacts_dir``) exclusively for one run, from reading its first
    input to writing its stamp: a second run into the same folder, whatever its config, waits
    for it (``lock=wait``, up to ``lock_timeout``) or is refused in one line (``lock=fail``), so
    no run's outputs, report or stamp can mix with another's."""
    lock = FolderLock(lock_path(root, TREE_LOCK), str(root))
    lock.acquire(settings.wait, settings.lock_timeout, say)
    try:
        yield
    finally:
        lock.release()


def _finish_interrupted(root: Path, names: list[str], settings: RunSettings) -> None:
    """Roll forward any committed but unfinished swap of the stages ``names`` (waiting for
    their locks: they are about to be read), and clean up every other stage's leftovers of a
    killed run whose folder no live run holds."""
    for name in STAGES:
        staging = Staging(root, name)
        if not (Staging.interrupted(root, name) or staging.dir.exists()):
            continue
        needed = name in names and Staging.interrupted(root, name)
        lock = FolderLock(lock_path(root, name), str(root / name))
        try:
            lock.acquire(needed and settings.wait, settings.lock_timeout if needed else 0, say)
        except ArtifactError:
            if needed:
                raise
            continue  # a live run is staging it
        try:
            done = staging.recover()
        finally:
            lock.release()
        if done:
            say(f"{name}: {done} ({root / name})")


def execute(stage: str, cfg: DictConfig, body: Callable[[StageRun], str]) -> None:
    """Run ``body`` for ``stage`` as a transaction, unless its outputs are already up to date.

    Under the stage folder's lock: a fresh manifest means nothing to do; a cache entry with the
    same fingerprint is restored; otherwise the body writes into a staging area. Either way the
    outputs and the manifest are swapped in together (``stages._store``), and a newly computed
    result is published to the cache.
    """
    keys, input_specs = STAGES[stage]
    folder = FOLDERS.get(stage, stage)
    settings = RunSettings.of(cfg)
    root = Path(cfg.artifacts_dir)
    _check_writable(root)
    for rel, producer in input_specs.items():
        if not os.path.lexists(root / rel) and not Staging.interrupted(root, producer):
            raise ArtifactError(root / rel, f"missing; run {rerun_hint(producer, root)} first")
    producers = sorted(set(input_specs.values()), key=list(STAGES).index)
    _finish_interrupted(root, producers, settings)
    # The cache keys entries by stage and keeps their manifest in the stage's own folder.
    cache = StageCache(settings.cache_dir) if settings.cache and folder == stage else None
    start = time.perf_counter()
    with _locked(root, folder, producers, settings):
        staging = Staging(root, folder)
        recovered = staging.recover()
        if recovered:
            say(f"{stage}: {recovered} ({root / folder})")
        artifacts.cleanup_stale_temps(root)
        inputs: dict[str, Path] = {}
        for rel, producer in input_specs.items():
            if Staging.interrupted(root, producer):
                raise ArtifactError(root / producer, f"its last run was killed while swapping in "
                                                     f"its outputs; rerun {rerun_hint(producer, root)}")
            path = root / rel
            if not os.path.lexists(path):
                raise ArtifactError(path, f"missing; run {rerun_hint(producer, root)} first")
            inputs[rel] = path  # anything but a regular file is refused when it is hashed
        _check_not_stale(root, input_specs)
        sources = getattr(body, "sources", None)
        prov = provenance.build_provenance(
            stage=stage, config=stage_config(cfg, keys), inputs={rel: rel for rel in inputs},
            artifacts_dir=root, seed=int(cfg.seed) if "seed" in keys or ALL_KEYS in keys else None,
            root=REPO_ROOT, sources=sources(cfg) if sources is not None else None,
        )
        fp = provenance.fingerprint(prov)
        if not cfg.force and _is_fresh(root, folder, fp, stage):
            say(f"{stage}: up to date ({root / folder})")
            _log(cache, stage, "up_to_date", fp, root, time.perf_counter() - start)
            return
        if not cfg.force:
            _check_not_imported(root, folder, stage)
        cache_lock = cache.lock(stage, fp) if cache is not None else None
        try:
            if cache_lock is not None:
                # Always waits: another job computing this very fingerprint is the point of it.
                try:
                    cache_lock.acquire(True, settings.lock_timeout, say)
                except ArtifactError as err:
                    # Slower than duplicated work: compute it here too (publishing is atomic).
                    say(f"{stage}: {err}; computing it here as well")
                    cache_lock = None
            start = time.perf_counter()  # the stage's own time, after any wait for locks
            staging.start()
            try:
                manifest = cache.lookup(stage, fp) if cache is not None and not cfg.force else None
                if manifest is not None and sources_unchanged(manifest) \
                        and cache.restore(stage, manifest, staging.dir):
                    outcome = f"restored from cache (fingerprint {fp[:12]})"
                else:
                    staging.start()
                    outcome = _compute(stage, cfg, body, root, inputs, prov, fp, staging, cache, folder)
                staging.commit([rel for rel in manifest_outputs(staging, folder) if "/" not in rel])
            finally:
                staging.discard()
        finally:
            if cache_lock is not None:
                cache_lock.release()
    seconds = time.perf_counter() - start
    restored = outcome.startswith("restored")
    _log(cache, stage, "restored" if restored else "executed", fp, root, seconds)
    say(f"{stage}: {outcome} -> {root / folder}/" if restored
        else f"{stage}: {outcome} in {seconds:.1f} s -> {root / folder}/")


def manifest_outputs(staging: Staging, stage: str) -> list[str]:
    """The outputs listed in the staged manifest."""
    return list(provenance.read_manifest(staging.dir / stage / "manifest.json")["outputs"])


def _compute(stage: str, cfg: DictConfig, body: Callable[[StageRun], str], root: Path,
             inputs: dict[str, Path], prov: dict[str, Any], fp: str, staging: Staging,
             cache: StageCache | None, folder: str) -> str:
    """Run the body into ``staging``, write the manifest there and publish to the cache."""
    run = StageRun(stage=stage, cfg=cfg, root=root, inputs=inputs, provenance=prov,
                   staging=staging.dir, folder=folder)
    loaded = set(sys.modules)
    try:
        summary = body(run)
        run.join_aside()
    finally:
        run.close()
    sources = _loaded_beyond(loaded, provenance.import_closure(
        REPO_ROOT, f"stages.{stage}", provenance.named_modules(prov["config"])))
    if not run.outputs:
        raise RuntimeError(f"stage {stage} wrote no outputs")
    manifest_rel = f"{folder}/manifest.json"
    unlisted = sorted(set(staging.files()) - set(run.outputs))
    if unlisted:
        # Written around StageRun's writers: it would be neither in the manifest nor atomic.
        raise RuntimeError(f"stage {stage} wrote {unlisted[0]} without StageRun's writers")
    outputs = {rel: provenance.sha256_file(staging.dir / rel) for rel in sorted(run.outputs)}
    with artifacts.atomic_write(staging.dir / manifest_rel) as fh:
        fh.write(provenance.manifest_bytes(provenance.manifest_record(stage, fp, outputs, sources)))
    if cache is not None:
        try:
            cache.publish(stage, fp, staging.dir, [*outputs, manifest_rel])
        except OSError as exc:
            say(f"{stage}: warning: not stored in the cache {cache.folder}: "
                f"{provenance.os_error_reason(exc)}")
        except ArtifactError as exc:
            say(f"{stage}: warning: not stored in the cache: {exc}")
    return summary


#: The one line :func:`guard` printed last (a sweep records it for the job that failed).
_last_error_line = ""


def guard(fn: Callable[[], None], label: str = "") -> None:
    """Call ``fn``, turning a :class:`PipelineError` into one line on stderr and exit code 2, and
    Ctrl-C (or SIGTERM, :func:`terminate_as_interrupt`) into one line and exit code 130 (143).
    ``label`` goes before the error (a sweep's job names itself).

    It must run inside the Hydra task function: Hydra prints a traceback for any exception that
    leaves it. ``HYDRA_FULL_ERROR=1`` keeps the traceback, as it does for Hydra's own errors.
    Outputs are staged and swapped in only when a stage has finished, so an interrupted stage
    leaves its previous outputs as they were.
    """
    global _last_error_line
    try:
        fn()
    except PipelineError as err:
        if os.environ.get("HYDRA_FULL_ERROR") == "1":
            raise
        _last_error_line = str(err)
        print(f"error: {label}{err}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt as stop:
        if os.environ.get("HYDRA_FULL_ERROR") == "1":
            raise
        what = "terminated" if isinstance(stop, Terminated) else "interrupted"
        print(f"{what}: the stage that was running left its previous outputs as they were",
              file=sys.stderr)
        sys.exit(143 if isinstance(stop, Terminated) else 130)


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised wherever the process is, so that it unwinds like Ctrl-C: the running
    stage's staged outputs are removed and the previous ones stay."""


def terminate_as_interrupt(signum: int, frame: object) -> None:
    """SIGTERM handler: raise :class:`Terminated`."""
    raise Terminated()


def check_schema(cfg: DictConfig) -> None:
    """Reject keys the schema does not know, including those added with ``+key=value``.

    Hydra lets ``+`` overrides past the structured config; merging into a fresh schema does not.
    """
    try:
        OmegaConf.merge(OmegaConf.structured(Config), OmegaConf.to_container(cfg, resolve=False))
    except OmegaConfBaseException as err:
        key = getattr(err, "full_key", None) or "config"
        raise ConfigError(key, str(err).splitlines()[0]) from None


def _first_unresolvable(node: Any, prefix: str = "") -> str | None:
    """Dotted key of the first value of ``node`` whose interpolation fails, else ``None``."""
    for key in node.keys() if OmegaConf.is_dict(node) else range(len(node)):
        dotted = f"{prefix}.{key}" if prefix else str(key)
        try:
            value = node[key]
        except OmegaConfBaseException:
            return dotted
        if OmegaConf.is_config(value):
            found = _first_unresolvable(value, dotted)
            if found is not None:
                return found
    return None


def resolve_interpolations(cfg: DictConfig) -> None:
    """Resolve every ``${...}`` of ``cfg`` in place, a failure as a one-line ConfigError on the
    key that holds it."""
    try:
        OmegaConf.resolve(cfg)
    except OmegaConfBaseException as err:
        key = _first_unresolvable(cfg) or getattr(err, "full_key", None) or "config"
        raise ConfigError(key, " ".join(str(err).split("\n")[0].split())) from None


def check_config(cfg: DictConfig, stages: tuple[str, ...]) -> RunSettings:
    """Everything about ``cfg`` that can be checked before any stage's own ``configure``:
    interpolations, unknown keys, the runtime keys, the seed, writable folders and the
    memory the stages would need."""
    resolve_interpolations(cfg)
    check_schema(cfg)
    settings = RunSettings.of(cfg)
    if cfg.seed < 0:
        raise ConfigError("seed", f"must be >= 0 (numpy seeds are non-negative), got {cfg.seed}")
    _check_writable(Path(cfg.artifacts_dir))
    if settings.cache:
        _check_writable(settings.cache_dir, "cache_dir")
        _check_apart(Path(cfg.artifacts_dir), settings.cache_dir)
    check_memory(cfg, stages, settings.memory_budget_gib)
    return settings


def check_memory(cfg: DictConfig, stages: tuple[str, ...], budget_gib: float) -> None:
    """Refuse, naming the keys, a config whose estimated peak memory exceeds ``budget_gib``."""
    plain = OmegaConf.to_container(cfg, resolve=True)
    for name in stages:
        estimate = resources.estimate(name, plain)  # type: ignore[arg-type]
        if estimate is not None and estimate.bytes > budget_gib * 2**30:
            raise ResourceError(
                f"{name} would need about {resources.format_bytes(estimate.bytes)} of memory "
                f"({estimate.why}), over memory_budget_gib={budget_gib:g}; lower "
                f"{', '.join(estimate.keys)} or raise memory_budget_gib")


#: What to do when a launcher of the ``sweep`` extra is missing.
SWEEP_EXTRA_HINT = ("the parallel launchers (hydra/launcher=local, local_submitit, slurm) are the optional "
                    "`sweep` extra: .venv/bin/pip install -c requirements.lock -r requirements-sweep.lock "
                    "(`make studies` installs it); without it, leave hydra/launcher out (one job at a time)")


def _one_line(hydra_message: str, argv: list[str] | None = None) -> str:
    """Hydra's multi-line composition error (or the traceback it prints for ``--cfg job
    --resolve``) as one line: the key, what is wrong."""
    keep = []
    for line in hydra_message.splitlines():
        if not line.strip() or line.startswith((" ", "\t", "Traceback")) or "HYDRA_FULL_ERROR" in line \
                or line.startswith("To append"):
            continue
        # `omegaconf.errors.InterpolationKeyError: Interpolation key 'x' not found` -> its message.
        head, sep, rest = line.partition(": ")
        keep.append(rest if sep and "." in head and " " not in head and head.endswith("Error") else line.strip())
    keep = [line for line in keep if not line.startswith(("Available options", "Config search path"))]
    text = "; ".join(keep) or "invalid configuration"
    if "hydra/launcher" in text or "hydra_plugins.hydra_" in text:
        text += f"; {SWEEP_EXTRA_HINT}"
    # An interpolation that failed: name the override that holds it.
    for arg in argv or ():
        key, _, value = arg.partition("=")
        if "${" in value and any(f"'{ref}'" in text for ref in _references(value)):
            return f"{key.lstrip('+~')}: {text}"
    return text


def _references(value: str) -> list[str]:
    """The keys ``${key}`` / ``${resolver:...}`` that ``value`` refers to."""
    refs, at = [], value.find("${")
    while at >= 0:
        end = value.find("}", at)
        refs.append(value[at + 2:end if end >= 0 else None].split(":")[0].strip())
        at = value.find("${", at + 2)
    return refs


def _module_name(fn: Callable[..., Any]) -> str:
    """The importable name of ``fn``'s module (``python -m stages.x`` runs it as ``__main__``)."""
    name = fn.__module__
    if name == "__main__":
        spec = getattr(sys.modules["__main__"], "__spec__", None)
        if spec is None:
            raise TypeError(f"{fn.__qualname__} must live in an importable module")
        name = spec.name
    return name


def _resolve(module: str, qualname: str) -> Callable[..., Any]:
    main_module = sys.modules.get("__main__")
    spec = getattr(main_module, "__spec__", None)
    # In the launching process the entry module runs as __main__; use it rather than import twice.
    found = main_module if spec is not None and spec.name == module else importlib.import_module(module)
    for part in qualname.split("."):
        found = getattr(found, part)
    return found  # type: ignore[return-value]


class _CapturedStderr(io.StringIO):
    """Hydra's stderr while it composes the config; ``real`` is the stream to give back."""

    def __init__(self, real: IO[str]) -> None:
        super().__init__()
        self.real = real


class StageTask:
    """The Hydra task function: runs stages in order, each skipped when up to date.

    It holds only names (stage names, and module and qualified name of each stage's ``body`` and
    ``configure``), so it pickles: Hydra launchers that run jobs in other processes (joblib,
    submitit) send it there and resolve the functions by import.
    """

    def __init__(self, stages: tuple[str, ...], bodies: dict[str, Callable[[StageRun], str]],
                 configures: dict[str, Callable[[DictConfig], Any]], entry: str,
                 finish: Callable[[DictConfig], None] | None = None) -> None:
        self.stages = tuple(stages)
        self.refs = {name: ((_module_name(bodies[name]), bodies[name].__qualname__),
                            (_module_name(configures[name]), configures[name].__qualname__))
                     for name in self.stages}
        self.finish = None if finish is None else (_module_name(finish), finish.__qualname__)
        # Hydra names the job after the task function's module (`simulate`, `reproduce`).
        self.__module__ = entry

    def __call__(self, cfg: DictConfig) -> None:
        if isinstance(sys.stderr, _CapturedStderr):
            sys.stderr = sys.stderr.real
        if _in_multirun():
            _run_job(lambda: self.run(cfg), cfg)
        else:
            guard(lambda: self.run(cfg))

    def run(self, cfg: DictConfig) -> None:
        """Check the config, every stage's ``configure``, then, holding the ``artifacts_dir``,
        execute the stages in order and call ``finish`` (the stamp of a no-op rerun)."""
        bodies = {name: _resolve(*self.refs[name][0]) for name in self.stages}
        configures = {name: _resolve(*self.refs[name][1]) for name in self.stages}
        settings = check_config(cfg, self.stages)
        for name in self.stages:
            configures[name](cfg)
        with hold_tree(Path(cfg.artifacts_dir), settings):
            for name in self.stages:
                execute(name, cfg, bodies[name])
            if self.finish is not None:
                _resolve(*self.finish)(cfg)


def _in_multirun() -> bool:
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    return HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN


def _run_job(fn: Callable[[], None], cfg: DictConfig) -> None:
    """Run one job of a sweep: a failure is reported (one line naming the job) and recorded in
    the sweep folder (``stages.sweep.record_job_error``) instead of ending the sweep, so that
    every other job still runs; the sweep names the failed jobs at its end and exits non-zero."""
    from hydra.core.hydra_config import HydraConfig

    root, sweep_dir = Path(str(cfg.artifacts_dir)), Path(str(HydraConfig.get().sweep.dir))
    sweep.clear_job_error(sweep_dir, root)
    try:
        guard(fn, f"{sweep.job_label()}: ")
    except SystemExit as stop:
        if stop.code in (0, None):
            return
        if stop.code in (130, 143):
            raise
        sweep.record_job_error(sweep_dir, root, int(stop.code) if isinstance(stop.code, int) else 1,
                               _last_error_line)
    except Exception as exc:  # noqa: BLE001 - a bug in one job: the others still run
        traceback.print_exc()
        sweep.record_job_error(sweep_dir, root, 1, f"{type(exc).__name__}: {' '.join(str(exc).split())}")


def hydra_entry(stages: tuple[str, ...], bodies: dict[str, Callable[[StageRun], str]],
                configures: dict[str, Callable[[DictConfig], Any]],
                finish: Callable[[DictConfig], None] | None = None) -> Callable[[], None]:
    """A Hydra ``main`` that runs ``stages`` in order, each skipped when up to date.

    Every stage's ``configure(cfg)`` (its config checks that need no data) runs before the first
    stage does, so a bad value for a late stage fails at once, not after the early ones ran.
    ``bodies``, ``configures`` and ``finish`` (called after the last stage, still holding the
    ``artifacts_dir``) must be module-level functions (the task function that Hydra runs,
    :class:`StageTask`, refers to them by name so that it pickles).

    Hydra reports a bad override or config file (unknown key, wrong type) over several lines; the
    returned function condenses that report into one line and exits with code 2, like every other
    configuration error. ``HYDRA_FULL_ERROR=1`` shows Hydra's own report.
    """
    task = StageTask(stages, bodies, configures, _caller_module(), finish)
    _main = hydra.main(version_base=None, config_path=str(REPO_ROOT / "conf"),
                       config_name="config")(task)

    def main() -> None:
        # From here on Ctrl-C raises KeyboardInterrupt, so staged outputs are cleaned up on the
        # way out (stages/__init__.py ended the process at once while it was importing).
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, terminate_as_interrupt)
        if "--help" in sys.argv[1:] or "-h" in sys.argv[1:]:
            # Each entry point has its own help text (conf/hydra/help/<stage>.yaml), else the
            # pipeline's.
            name = stages[0] if len(stages) == 1 else "reproduce"
            if not (REPO_ROOT / "conf" / "hydra" / "help" / f"{name}.yaml").is_file():
                name = "reproduce"
            sys.argv.insert(1, f"hydra/help={name}")
        if os.environ.get("HYDRA_FULL_ERROR") == "1":
            _main()
            return
        if not isinstance(sys.stdout, _PipeSafeStdout):
            sys.stdout = _PipeSafeStdout(sys.stdout)
        real_stderr = sys.stderr
        captured = sys.stderr = _CapturedStderr(real_stderr)
        try:
            _main()
        except KeyboardInterrupt as stop:
            # Ctrl-C while Hydra composed the config: nothing was started.
            sys.stderr = real_stderr
            terminated = isinstance(stop, Terminated)
            print(f"{'terminated' if terminated else 'interrupted'}: nothing was written", file=sys.stderr)
            sys.exit(143 if terminated else 130)
        except SystemExit as stop:
            # Nothing captured: a job of a sweep run elsewhere (joblib) already said what failed.
            if sys.stderr is captured and stop.code not in (0, None) and captured.getvalue().strip():
                sys.stderr = real_stderr
                print(f"error: {_one_line(captured.getvalue(), sys.argv[1:])}", file=sys.stderr)
                sys.exit(2)
            raise
        finally:
            if sys.stderr is captured:
                sys.stderr = real_stderr
                sys.stderr.write(captured.getvalue())

    main.task = task  # type: ignore[attr-defined]
    return main


def _caller_module() -> str:
    """Module name of the code that called :func:`hydra_entry` (for Hydra's job name)."""
    frame = sys._getframe(2)
    name = frame.f_globals.get("__name__", "__main__")
    if name == "__main__":
        spec = frame.f_globals.get("__spec__")
        name = spec.name if spec is not None else name
    return name
