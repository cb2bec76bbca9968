"""What every stage entry point shares: config to pipeline objects, inputs, outputs, caching, errors.

A stage is a function ``body(run: StageRun) -> str`` (it returns its one-line summary). It reads
inputs through ``run.load_npz`` and writes every output through ``run``'s writers, which add
provenance and write atomically. After the body returns, the stage's manifest
(``{artifacts_dir}/{stage}/manifest.json``) records the fingerprint of what decided the outputs
(stage config, input hashes, source hash, schema version, seed) and each output's sha256. A
later run whose fingerprint matches and whose outputs still hash the same is skipped, which is
how ``make reproduce`` reruns only what changed.
"""

from __future__ import annotations

import io
import json
import os
import sys
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

import hydra
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from pipeline import artifacts, provenance
from pipeline.errors import ArtifactError, ConfigError, PipelineError
from pipeline.observables import Lifting
from stages.config import Config, register

register()

REPO_ROOT = Path(__file__).resolve().parent.parent

#: Stage -> (config sections it depends on, inputs as relative path -> producing stage).
STAGES: dict[str, tuple[tuple[str, ...], dict[str, str]]] = {
    "simulate": (("seed", "vehicle", "simulate"), {}),
    "lift": (("seed", "lift"), {"simulate/trajectories.npz": "simulate"}),
    "identify": (("identify",), {"lift/lifted.npz": "lift"}),
    # vehicle and simulate.dt: the true vehicle's hover closed loop in design/modes.md.
    "design": (("design", "vehicle", "simulate"), {"identify/model.npz": "identify"}),
    "evaluate": (
        ("seed", "vehicle", "evaluate", "controller"),
        {
            "simulate/trajectories.npz": "simulate",
            "lift/lifted.npz": "lift",
            "identify/model.npz": "identify",
            "design/lqr.npz": "design",
        },
    ),
    # Leave one family out (`make lofo`): its own experiment, not one of the five stages.
    "lofo": (("seed", "lift", "identify", "evaluate"), {"simulate/trajectories.npz": "simulate"}),
    # Where the motor limits bind (`make stress`): its own run, not one of the five stages either.
    "stress": (
        ("seed", "vehicle", "stress", "controller"),
        {"simulate/trajectories.npz": "simulate", "identify/model.npz": "identify", "design/lqr.npz": "design"},
    ),
}
STAGE_ORDER: tuple[str, ...] = tuple(s for s in STAGES if s not in ("lofo", "stress"))


@contextmanager
def config_section(prefix: str) -> Iterator[None]:
    """Re-raise a pipeline ``ConfigError`` on a field with the config group in front of its key."""
    try:
        yield
    except ConfigError as err:
        raise err.prefixed(prefix) from None


def section(cfg: DictConfig, key: str) -> dict[str, Any]:
    """A config section as plain Python containers (lists, dicts, scalars)."""
    return OmegaConf.to_container(OmegaConf.select(cfg, key), resolve=True)  # type: ignore[return-value]


@dataclass
class StageRun:
    """One execution of a stage: where its inputs are, and writers for its outputs."""

    stage: str
    cfg: DictConfig
    root: Path
    inputs: dict[str, Path]
    provenance: dict[str, Any]
    outputs: list[str] = field(default_factory=list)

    @property
    def progress(self) -> bool:
        """Whether to show progress bars: asked for, and stderr is a terminal."""
        return bool(self.cfg.progress) and sys.stderr.isatty()

    def path(self, rel: str) -> Path:
        return self.root / self.stage / rel

    def load_npz(self, rel: str, schema: dict[str, tuple] | None = None) -> tuple[dict, dict]:
        """Arrays and provenance of the input ``rel`` (relative to ``artifacts_dir``)."""
        producer = STAGES[self.stage][1][rel]
        return artifacts.load_npz(self.inputs[rel], schema=schema, producer=producer)

    def load_lifting(self, rel: str, arrays: dict) -> Lifting:
        """The lifting stored in the input ``rel`` (already loaded as ``arrays``)."""
        source = str(self.inputs[rel])
        lifting = Lifting.from_json(str(arrays["lifting"]), source=source)
        if not lifting.is_fitted:
            raise ArtifactError(source, "lifting: RBF centres missing (the lifting was never fitted)")
        return lifting

    def _record(self, rel: str, at_root: bool = False) -> Path:
        rel = rel if at_root else f"{self.stage}/{rel}"
        self.outputs.append(rel)
        return self.root / rel

    def save_npz(self, rel: str, arrays: dict[str, Any]) -> None:
        artifacts.save_npz(self._record(rel), arrays, self.provenance)

    def write_mcap(self, rel: str, channels: list, messages: Any, metadata: dict | None = None) -> None:
        artifacts.write_mcap(self._record(rel), channels, messages, metadata, provenance=self.provenance)

    def write_text(self, rel: str, text: str, at_root: bool = False) -> None:
        """Write ``text`` to ``{stage}/{rel}``, or to ``{artifacts_dir}/{rel}`` with ``at_root``."""
        with artifacts.atomic_write(self._record(rel, at_root)) as fh:
            fh.write(text.encode())

    def save_figure(self, fig: Any, rel_stem: str) -> None:
        """Write ``fig`` as ``{rel_stem}.png`` and ``.pdf`` (deterministic bytes)."""
        from pipeline import plots  # matplotlib only for the stages that draw


        self._record(rel_stem + ".png")
        self._record(rel_stem + ".pdf")
        plots.save_figure(fig, self.path(rel_stem))


def _check_writable(root: Path) -> None:
    """Fail before any work if ``root`` could not be written; creates nothing."""
    existing = root.absolute()
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise ConfigError("artifacts_dir", f"{existing} is not a folder")
    try:
        # A real probe: os.access says yes to root even on read-only mounts.
        with tempfile.TemporaryFile(dir=existing):
            pass
    except OSError as err:
        raise ConfigError("artifacts_dir", f"cannot write in {existing}: {err.strerror}") from None


def _manifest_path(root: Path, stage: str) -> Path:
    return root / stage / "manifest.json"


def _is_fresh(root: Path, stage: str, fingerprint: str) -> bool:
    path = _manifest_path(root, stage)
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError):
        return False
    if manifest.get("fingerprint") != fingerprint:
        return False
    for rel, digest in manifest.get("outputs", {}).items():
        out = root / rel
        if not out.is_file() or provenance.sha256_file(out) != digest:
            return False
    return True


def _check_not_stale(root: Path, input_specs: dict[str, str]) -> None:
    """Refuse inputs written from upstream files that have changed since (a failed rerun upstream).

    Without this a stage could combine, say, a new ``model.npz`` with a ``lqr.npz`` designed on
    the previous one.
    """
    digests: dict[str, str] = {}
    for rel, producer in input_specs.items():
        for upstream, digest in artifacts.read_provenance(root / rel).get("inputs", {}).items():
            path = root / upstream
            if upstream not in digests:
                digests[upstream] = provenance.sha256_file(path) if path.is_file() else ""
            if digests[upstream] != digest:
                change = "changed" if digests[upstream] else "disappeared"
                raise ArtifactError(root / rel, f"stale: {upstream} {change} since it was written; "
                                                f"rerun `python -m stages.{producer}` first")


def execute(stage: str, cfg: DictConfig, body: Callable[[StageRun], str]) -> None:
    """Run ``body`` for ``stage`` unless its outputs are already up to date."""
    keys, input_specs = STAGES[stage]
    root = Path(cfg.artifacts_dir)
    _check_writable(root)
    inputs: dict[str, Path] = {}
    for rel, producer in input_specs.items():
        path = root / rel
        if not path.is_file():
            raise ArtifactError(path, f"missing; run `python -m stages.{producer}` first")
        inputs[rel] = path
    _check_not_stale(root, input_specs)
    stage_cfg = {k: OmegaConf.to_container(cfg[k], resolve=True) if OmegaConf.is_config(cfg[k])
                 else cfg[k] for k in keys}
    prov = provenance.build_provenance(
        stage=stage, config=stage_cfg, inputs={rel: rel for rel in inputs}, artifacts_dir=root,
        seed=int(cfg.seed) if "seed" in keys else None, root=REPO_ROOT,
    )
    fp = provenance.fingerprint(prov)
    if not cfg.force and _is_fresh(root, stage, fp):
        print(f"{stage}: up to date ({root / stage})")
        return
    # The stage's folders, and the root for outputs written there (report.md).
    for folder in [root, root / stage, *(p for p in (root / stage).rglob("*") if p.is_dir())]:
        artifacts.cleanup_stale_temps(folder)
    run = StageRun(stage=stage, cfg=cfg, root=root, inputs=inputs, provenance=prov)
    start = time.perf_counter()
    summary = body(run)
    outputs = {rel: provenance.sha256_file(root / rel) for rel in sorted(run.outputs)}
    manifest = {"stage": stage, "fingerprint": fp, "outputs": outputs}
    with artifacts.atomic_write(_manifest_path(root, stage)) as fh:
        fh.write((json.dumps(manifest, indent=2, sort_keys=True) + "\n").encode())
    print(f"{stage}: {summary} in {time.perf_counter() - start:.1f} s -> {root / stage}/")


def guard(fn: Callable[[], None]) -> None:
    """Call ``fn``, turning a :class:`PipelineError` into one line on stderr and exit code 2.

    It must run inside the Hydra task function: Hydra prints a traceback for any exception that
    leaves it. ``HYDRA_FULL_ERROR=1`` keeps the traceback, as it does for Hydra's own errors.
    """
    try:
        fn()
    except PipelineError as err:
        if os.environ.get("HYDRA_FULL_ERROR") == "1":
            raise
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)


def check_schema(cfg: DictConfig) -> None:
    """Reject keys the schema does not know, including those added with ``+key=value``.

    Hydra lets ``+`` overrides past the structured config; merging into a fresh schema does not.
    """
    try:
        OmegaConf.merge(OmegaConf.structured(Config), OmegaConf.to_container(cfg, resolve=False))
    except OmegaConfBaseException as err:
        key = getattr(err, "full_key", None) or "config"
        raise ConfigError(key, str(err).splitlines()[0]) from None


def _one_line(hydra_message: str) -> str:
    """Hydra's multi-line composition error as one line (the key, what is wrong)."""
    keep = [
        line.strip() for line in hydra_message.splitlines()
        if line.strip() and not line.startswith((" ", "\t"))
        and "HYDRA_FULL_ERROR" not in line and not line.startswith("To append")
    ]
    return "; ".join(keep) or "invalid configuration"


def hydra_entry(stages: tuple[str, ...], bodies: dict[str, Callable[[StageRun], str]],
                configures: dict[str, Callable[[DictConfig], Any]]) -> Callable[[], None]:
    """A Hydra ``main`` that runs ``stages`` in order, each skipped when up to date.

    Every stage's ``configure(cfg)`` (its config checks that need no data) runs before the first
    stage does, so a bad value for a late stage fails at once, not after the early ones ran.

    Hydra reports a bad override or config file (unknown key, wrong type) over several lines; the
    returned function condenses that report into one line and exits with code 2, like every other
    configuration error. ``HYDRA_FULL_ERROR=1`` shows Hydra's own report.
    """
    real_stderr = sys.stderr
    captured = io.StringIO()

    @hydra.main(version_base=None, config_path=str(REPO_ROOT / "conf"), config_name="config")
    def _main(cfg: DictConfig) -> None:
        sys.stderr = real_stderr
        def run() -> None:
            check_schema(cfg)
            for name in stages:
                configures[name](cfg)
            for name in stages:
                execute(name, cfg, bodies[name])

        guard(run)

    def main() -> None:
        if os.environ.get("HYDRA_FULL_ERROR") == "1":
            _main()
            return
        sys.stderr = captured
        try:
            _main()
        except SystemExit as stop:
            if sys.stderr is captured and stop.code not in (0, None):
                sys.stderr = real_stderr
                print(f"error: {_one_line(captured.getvalue())}", file=sys.stderr)
                sys.exit(2)
            raise
        finally:
            if sys.stderr is captured:
                sys.stderr = real_stderr
                sys.stderr.write(captured.getvalue())

    return main
