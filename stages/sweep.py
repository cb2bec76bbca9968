"""Hydra multirun for the stages: one ``artifacts_dir`` per job, checked before any job runs.

In a multirun (``python -m stages.reproduce -m identify.method=ls,tls seed=0,1,2``) every job's
``artifacts_dir`` defaults to ``${hydra.sweep.dir}/${hydra.sweep.subdir}``, that is
``artifacts/sweeps/<sweep_name>/<the job's swept overrides>`` (``conf/config.yaml``), e.g.
``artifacts/sweeps/improved/identify.method=ls,seed=0``. Before the sweeper launches anything,
:class:`SweepCallback`

- expands the sweep as the basic sweeper does and leaves the overrides every job shares out of
  the folder names (they are the same for all jobs; ``sweep.json`` records them),
- resolves every job's ``artifacts_dir`` and refuses, in one line, two jobs that would write to
  one folder (or one inside the other's),
- refuses a ``sweep_name`` that leaves ``artifacts/sweeps``, and a job folder name with a ``/`` in
  it (a value such as ``cache_dir=/x`` would nest folders); the runtime keys (``cache_dir``,
  ``lock``, ...) never name a folder,
- writes ``sweep.json`` into the sweep folder: the sweep's overrides and, per job, its overrides
  and folder (what ``python -m stages.summary`` reads). A second sweep into the same folder adds
  its jobs to the index when it sweeps the same keys over the same fixed overrides (more seeds,
  say); a different sweep is refused, naming ``sweep_name``, so no sweep's index or job folders
  are orphaned.

A job that fails prints its one line, naming the job, and records it in the sweep folder
(:data:`FAILED_DIR`); the other jobs still run. When the sweep ends, ``runs.json`` lists the
stage runs and the failed jobs, each is named, and the exit status is 2 if any failed.

Nothing goes to Hydra's timestamped ``multirun/`` folders: the sweep folder is the artifacts
tree's (``hydra.sweep.dir``) and Hydra writes no ``.hydra`` folder (``hydra.output_subdir: null``).
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
import traceback
from pathlib import Path
from typing import Any

from hydra.core.hydra_config import HydraConfig
from hydra.experimental.callback import Callback
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf, open_dict

from pipeline.errors import ArtifactError, ConfigError, PipelineError
from pipeline.files import read_regular
from pipeline.provenance import safe_relative_path
from stages.config import STAGES

#: File in the sweep folder that lists the jobs.
INDEX = "sweep.json"
#: File in the sweep folder with its stages' execution counts and wall time, written at its end.
RUNS = "runs.json"
#: The stage cache's event log in ``cache_dir`` (``stages._store.StageCache.log``).
EVENTS = "events.jsonl"
#: Name of a one-job sweep's folder when it has no overrides to be named after.
DEFAULT_JOB_DIR = "defaults"
#: Folder in the sweep folder recording why each failed job failed (a job's record is removed
#: when it next succeeds).
FAILED_DIR = ".failed"
#: Largest sweep.json / runs.json / job error read.
INDEX_MAX_BYTES = 16 << 20
#: Config keys that decide how a job runs, never what it computes (``stages._runner.RUNTIME_KEYS``,
#: which imports the heavy stages): never part of a job folder's name.
RUNTIME_KEYS: tuple[str, ...] = (
    "artifacts_dir", "sweep_name", "force", "progress", "cache", "cache_dir", "lock", "lock_timeout",
    "memory_budget_gib",
)
_EXCLUDE_KEY = "hydra.job.config.override_dirname.exclude_keys"


def job_artifacts_dir(default: str) -> str:
    """``artifacts_dir`` of the running job: ``default`` outside a multirun, else the job's folder.

    Registered as the OmegaConf resolver ``job_artifacts_dir`` (``conf/config.yaml``).
    """
    if not HydraConfig.initialized():
        return default
    hydra_cfg = HydraConfig.get()
    if hydra_cfg.mode != RunMode.MULTIRUN:
        return default
    return (Path(hydra_cfg.sweep.dir) / (hydra_cfg.sweep.subdir or DEFAULT_JOB_DIR)).as_posix()


def must_set(key: str) -> Any:
    """The resolver ``must_set``: a launcher preset's value the user has to give (``${must_set:partition}``).

    OmegaConf's ``???`` would not do: merged over the launcher plugin's defaults it leaves them.
    """
    raise ConfigError(f"hydra.launcher.{key}", "must be set for this launcher (README \"Sweeps\")")


def read_json(path: Path, what: str = "unreadable or corrupt") -> Any:
    """A JSON file of the sweep folder, read with a size bound.

    Raises
    ------
    ArtifactError
        Missing (``"missing"``), too large, not a regular file, or not JSON.
    """
    data = read_regular(path, INDEX_MAX_BYTES)
    try:
        return json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as err:
        raise ArtifactError(path, f"{what}: {' '.join(str(err).split())}") from None


def job_label() -> str:
    """``job #N (what it sweeps)`` of the running multirun job (its folder's name)."""
    job = HydraConfig.get().job
    return f"job #{job.num} ({job.override_dirname or DEFAULT_JOB_DIR})"


def _error_file(sweep_dir: Path, root: Path) -> Path:
    """Where the failure of the job whose folder is ``root`` is recorded: in the sweep folder
    (which the sweep wrote, while a job's own folder may be what failed), by a digest of the
    job folder's absolute path."""
    key = hashlib.sha256(os.path.abspath(root).encode()).hexdigest()[:32]
    return sweep_dir / FAILED_DIR / f"{key}.json"


def clear_job_error(sweep_dir: Path, root: Path) -> None:
    """Forget an earlier failure of the job whose folder is ``root``."""
    _error_file(sweep_dir, root).unlink(missing_ok=True)


def record_job_error(sweep_dir: Path, root: Path, code: int, error: str) -> None:
    """Record that the job whose folder is ``root`` failed with exit status ``code`` and the
    line ``error`` (best effort: the job's own line on stderr says it anyway)."""
    from pipeline import artifacts

    record = {"job": job_label(), "artifacts_dir": os.path.abspath(root), "code": code, "error": error}
    try:
        with artifacts.atomic_write(_error_file(sweep_dir, root)) as fh:
            fh.write((json.dumps(record) + "\n").encode())
    except PipelineError:
        pass


def job_error(sweep_dir: Path, root: Path) -> dict[str, Any] | None:
    """The failure recorded for the job whose folder is ``root`` (:func:`record_job_error`)."""
    path = _error_file(sweep_dir, root)
    if not path.exists():
        return None
    try:
        record = read_json(path)
    except ArtifactError as err:
        return {"code": 1, "error": str(err)}
    return record if isinstance(record, dict) else {"code": 1, "error": "unreadable job error record"}


def register_resolvers() -> None:
    """Register :func:`job_artifacts_dir` and :func:`must_set` (every process that resolves a config needs them)."""
    OmegaConf.register_new_resolver("job_artifacts_dir", job_artifacts_dir, replace=True)
    OmegaConf.register_new_resolver("must_set", must_set, replace=True)


def expand(config: DictConfig) -> tuple[list[list[str]], list[str], list[str]]:
    """The jobs of the sweep ``config`` describes, as the basic sweeper will launch them.

    Returns
    -------
    jobs
        Each job's overrides (``["identify.method=ls", "seed=0"]``), in launch order.
    swept
        Keys given a sweep of values (``key_or_group``, as Hydra's ``exclude_keys`` names them).
    shared
        Keys given one value, the same in every job.
    """
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.override_parser.overrides_parser import OverridesParser

    params = config.hydra.sweeper.get("params")
    lines = [f"{k}={v}" for k, v in (params or {}).items()]  # as BasicSweeper._parse_config
    lines += list(OmegaConf.to_container(config.hydra.overrides.task, resolve=False))
    parser = OverridesParser.create(config_loader=GlobalHydra.instance().config_loader())
    overrides = parser.parse_overrides(lines)
    final = {o.get_key_element(): o for o in overrides}  # a later override of a key wins, as there
    swept = [o.key_or_group for o in final.values() if o.is_sweep_override()]
    shared = [o.key_or_group for o in final.values() if not o.is_sweep_override()]
    [jobs] = BasicSweeper.split_arguments(overrides, max_batch_size=None)
    return jobs, swept, shared


def _resolve_dirs(config: DictConfig, jobs: list[list[str]]) -> list[Path]:
    """Each job's ``artifacts_dir``, resolved in the job's own config as its launcher will."""
    from hydra.core.global_hydra import GlobalHydra

    loader = GlobalHydra.instance().config_loader()
    state = HydraConfig.instance()
    saved = state.cfg
    dirs = []
    try:
        for num, overrides in enumerate(jobs):
            job = loader.load_sweep_config(config, list(overrides))
            with open_dict(job):
                job.hydra.job.num = num
                job.hydra.job.id = str(num)
            state.set_config(job)
            try:
                dirs.append(Path(str(job.artifacts_dir)))
            except Exception as err:  # an interpolation that cannot be resolved
                raise ConfigError("artifacts_dir", f"job #{num} ({' '.join(overrides)}): "
                                                   f"{str(err).splitlines()[0]}") from None
    finally:
        state.cfg = saved
    return dirs


def count_runs(log: Path, offset: int, dirs: list[Path]) -> dict[str, Any]:
    """Per stage, how often this sweep's jobs executed, restored from the cache or found up to date.

    Reads the stage cache's event log (one JSON line per stage run, ``stages._store``) from byte
    ``offset`` (its size when the sweep started), keeping the events of the jobs' folders
    ``dirs``. A restore saved what executing that fingerprint took (its latest execution in the
    whole log).

    Returns
    -------
    dict
        ``stages``: {stage: {executed, restored, up_to_date, executed_s, saved_s}};
        ``executed_s``, ``saved_s`` (s of stage time) and ``saved_share`` = saved / (executed + saved).
    """
    folders = {os.path.abspath(d) for d in dirs}
    took: dict[str, float] = {}
    mine = []
    with log.open("rb") as fh:
        for n, line in enumerate(fh):
            try:
                event = json.loads(line)
            except ValueError:
                continue  # a line torn by a killed writer
            if event.get("outcome") == "executed":
                took[event["fingerprint"]] = float(event["seconds"])
            if fh.tell() > offset and os.path.abspath(str(event.get("artifacts_dir"))) in folders:
                mine.append(event)
    stages: dict[str, dict[str, Any]] = {}
    for event in mine:
        row = stages.setdefault(event["stage"], {"executed": 0, "restored": 0, "up_to_date": 0,
                                                 "executed_s": 0.0, "saved_s": 0.0})
        row[event["outcome"]] = row.get(event["outcome"], 0) + 1
        if event["outcome"] == "executed":
            row["executed_s"] += float(event["seconds"])
        elif event["outcome"] == "restored":
            row["saved_s"] += took.get(event["fingerprint"], 0.0)
    executed = sum(r["executed_s"] for r in stages.values())
    saved = sum(r["saved_s"] for r in stages.values())
    for row in stages.values():
        row["executed_s"], row["saved_s"] = round(row["executed_s"], 2), round(row["saved_s"], 2)
    return {"stages": stages, "executed_s": round(executed, 2), "saved_s": round(saved, 2),
            "saved_share": round(saved / (executed + saved), 4) if executed + saved > 0 else 0.0}


def describe_runs(runs: dict[str, Any]) -> list[str]:
    """``runs.json`` as lines: per stage its counts, the stage time the cache saved, then each
    failed job."""
    failed = [f"{f['job']} failed: {f['error']}" for f in runs.get("failed", [])]
    if not runs.get("cache"):
        return ["stage cache off (cache=false): every job ran every stage", *failed]
    lines = [f"{stage}: executed {r['executed']}, restored from cache {r['restored']}, up to date {r['up_to_date']}"
             for stage, r in runs["stages"].items()]
    total = runs["executed_s"] + runs["saved_s"]
    lines.append(f"the cache saved {runs['saved_s']:.1f} s of {total:.1f} s of stage time "
                 f"({100 * runs['saved_share']:.0f} %)")
    return lines + failed


def check_launcher(config: DictConfig) -> None:
    """Refuse a launcher preset with a key still to be set (:func:`must_set`: the SLURM partition, time, memory).

    Raises
    ------
    ConfigError
        On the first such key, ``hydra.launcher.<key>``.
    """
    unset = [key for key, value in OmegaConf.to_container(config.hydra.launcher, resolve=False).items()
             if isinstance(value, str) and value.replace(" ", "").startswith("${must_set:")]
    if unset:
        also = f" (so must {', '.join(f'hydra.launcher.{k}' for k in unset[1:])})" if unset[1:] else ""
        raise ConfigError(f"hydra.launcher.{unset[0]}", f"must be set for this launcher{also}; README \"Sweeps\"")


def check_distinct(jobs: list[list[str]], dirs: list[Path]) -> None:
    """Refuse two jobs whose folders are the same, or one inside the other.

    Raises
    ------
    ConfigError
        On ``artifacts_dir``, naming both jobs and the folder.
    """
    seen = sorted((d.resolve(), num) for num, d in enumerate(dirs))
    for (a, i), (b, j) in zip(seen, seen[1:]):
        if a == b or b.is_relative_to(a):
            where = f"both write to {dirs[i]}" if a == b else f"#{j} writes inside #{i}'s {dirs[i]}"
            raise ConfigError(
                "artifacts_dir",
                f"jobs #{i} ({' '.join(jobs[i])}) and #{j} ({' '.join(jobs[j])}) {where}; leave "
                f"artifacts_dir unset in a sweep (each job gets its own folder) or make it differ per job")


def check_inputs(task: str, dirs: list[Path]) -> None:
    """Refuse a sweep of one stage whose jobs' folders lack that stage's inputs.

    Raises
    ------
    ArtifactError
        Naming the first missing input and how many jobs lack it.
    """
    if task not in STAGES:
        return  # reproduce: every stage runs in every job
    for rel in STAGES[task][1]:
        lacking = [d for d in dirs if not (d / rel).is_file()]
        if lacking:
            raise ArtifactError(
                lacking[0] / rel, f"missing in {len(lacking)} of {len(dirs)} jobs' folders; a sweep "
                f"of `{task}` alone has no inputs there: sweep `python -m stages.reproduce` instead "
                "(its unchanged upstream stages are shared through the stage cache)")


def _exclude(config: DictConfig, shared: list[str]) -> None:
    """Leave the runtime keys and the keys every job shares (``shared``) out of
    ``hydra.job.override_dirname`` in each job.

    Jobs are composed from the master config's Hydra overrides plus their own, so one more
    Hydra override reaches every job, whatever launcher runs it.
    """
    keys = list(config.hydra.job.config.override_dirname.exclude_keys)
    keys += [k for k in [*RUNTIME_KEYS, *shared] if k not in keys]
    with open_dict(config):
        config.hydra.job.config.override_dirname.exclude_keys = keys
        hydra_overrides = [o for o in config.hydra.overrides.hydra if not o.startswith(_EXCLUDE_KEY + "=")]
        config.hydra.overrides.hydra = hydra_overrides + [
            f"{_EXCLUDE_KEY}=[{','.join(repr(k) for k in keys)}]"]


def _index(sweep_dir: Path, jobs: list[list[str]], dirs: list[Path], swept: list[str],
           config: DictConfig) -> dict[str, Any]:
    def rel(d: Path) -> str:
        full = d.resolve()
        return full.relative_to(sweep_dir.resolve()).as_posix() if full.is_relative_to(sweep_dir.resolve()) \
            else str(full)

    return {
        "task": str(config.hydra.job.name),
        "overrides": list(OmegaConf.to_container(config.hydra.overrides.task, resolve=False)),
        "swept": swept,
        "jobs": [{"num": num, "overrides": list(ov), "artifacts_dir": rel(d),
                  "swept": [o for o in ov if o.split("=", 1)[0].lstrip("+~") in swept]}
                 for num, (ov, d) in enumerate(zip(jobs, dirs))],
    }


def check_sweep_dir(config: DictConfig) -> Path:
    """The sweep folder, refusing a ``sweep_name`` that would leave ``artifacts/sweeps``.

    Raises
    ------
    ConfigError
        On ``sweep_name``: absolute, empty, or with ``..`` / ``.`` parts.
    """
    name = str(config.sweep_name)
    if not safe_relative_path(name):
        raise ConfigError("sweep_name", f"must be a folder name inside artifacts/sweeps/ (no '..', not "
                                        f"absolute), got {name!r}; hydra.sweep.dir moves the whole sweep")
    return Path(str(config.hydra.sweep.dir))


def check_names(jobs: list[list[str]], dirs: list[Path], sweep_dir: Path) -> None:
    """Refuse a job folder that is not one folder right below the sweep folder when it is named
    after its overrides (a value with ``/`` in it would nest folders, or reach past the name
    length limit).

    Raises
    ------
    ConfigError
        On the first offending override.
    """
    for num, (overrides, folder) in enumerate(zip(jobs, dirs)):
        try:
            rel = folder.absolute().relative_to(sweep_dir.absolute())
        except ValueError:
            continue  # artifacts_dir set per job by the user
        if len(rel.parts) != 1 or len(os.fsencode(rel.as_posix())) > 255:
            bad = next((o for o in overrides if "/" in o), rel.as_posix()[:40])
            raise ConfigError(bad.split("=", 1)[0], f"job #{num}'s folder would be {rel.as_posix()[:60]!r}: "
                              f"a swept value with '/' (or a name over 255 bytes) cannot name one folder; "
                              f"set artifacts_dir per job or sweep other values")


def _fixed(index: dict[str, Any]) -> list[str]:
    """The overrides every job of a recorded sweep shares (its swept keys and runtime keys aside)."""
    swept = {k.lstrip("+~") for k in index.get("swept", [])}
    return sorted(o for o in index.get("overrides", [])
                  if o.split("=", 1)[0].lstrip("+~") not in swept | set(RUNTIME_KEYS))


def merge_index(sweep_dir: Path, index: dict[str, Any], sweep_name: str) -> dict[str, Any]:
    """``index`` merged with the sweep already recorded in ``sweep_dir``, if there is one.

    Raises
    ------
    ConfigError
        On ``sweep_name``: the folder holds a sweep over other keys or other fixed overrides.
    """
    path = sweep_dir / INDEX
    if not path.exists():
        return index
    try:
        old = read_json(path)
        old_jobs = {j["artifacts_dir"]: j for j in old["jobs"]}
        same = sorted(old["swept"]) == sorted(index["swept"]) and _fixed(old) == _fixed(index)
    except (ArtifactError, KeyError, TypeError):
        return index  # an unreadable index is replaced, as before a first sweep
    if not same:
        raise ConfigError("sweep_name", f"{sweep_dir} already holds another sweep (of "
                                        f"{', '.join(old['swept']) or 'nothing'} with {' '.join(_fixed(old)) or 'no fixed overrides'}; "
                                        f"{INDEX}); name this one sweep_name=<another> or remove that folder")
    jobs = {**old_jobs, **{j["artifacts_dir"]: j for j in index["jobs"]}}
    merged = dict(index, jobs=[dict(job, num=num) for num, job in enumerate(jobs.values())])
    return merged


class SweepCallback(Callback):
    """Checks a sweep before it runs and records its jobs (see the module docstring); when it has
    run, counts its stages' executions and cache restores and names the failed jobs
    (``runs.json``, :func:`count_runs`)."""

    sweep_dir: Path | None = None

    def _watch(self, config: DictConfig, sweep_dir: Path, jobs: list[list[str]], dirs: list[Path],
               swept: list[str]) -> None:
        """Remember what on_multirun_end needs: the jobs and their folders, where the cache log
        ends now."""
        self.sweep_dir, self.dirs, self.start = sweep_dir, [d.absolute() for d in dirs], time.time()
        self.jobs, self.swept = jobs, {k.lstrip("+~") for k in swept}
        self.log = Path(str(config.cache_dir)) / EVENTS if config.cache else None
        self.offset = self.log.stat().st_size if self.log is not None and self.log.is_file() else 0

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        from pipeline import artifacts

        if self.sweep_dir is None:
            return
        wall = time.time() - self.start
        failed = []
        for num, (overrides, folder) in enumerate(zip(self.jobs, self.dirs)):
            record = job_error(self.sweep_dir, folder)
            if record is not None:
                own = [o for o in overrides if o.split("=", 1)[0].lstrip("+~") in self.swept]
                failed.append({"job": f"job #{num} ({','.join(own) or DEFAULT_JOB_DIR})",
                               "artifacts_dir": str(folder), "code": record.get("code", 1),
                               "error": str(record.get("error", ""))})
        runs = {"wall_s": round(wall, 1), "jobs": len(self.dirs), "cache": self.log is not None,
                **(count_runs(self.log, self.offset, self.dirs) if self.log is not None else {}),
                "failed": failed}
        with artifacts.atomic_write(self.sweep_dir / RUNS) as fh:
            fh.write((json.dumps(runs, indent=2) + "\n").encode())
        done = len(self.dirs) - len(failed)
        print(f"sweep: {done} of {len(self.dirs)} jobs finished in {wall:.1f} s wall -> {self.sweep_dir}/")
        for line in describe_runs(runs):
            print(f"sweep: {line}")
        if failed:
            stderr = getattr(sys.stderr, "real", sys.stderr)
            print(f"error: {len(failed)} of {len(self.dirs)} jobs failed: "
                  f"{'; '.join(f['job'] for f in failed)} (each job's error above; {self.sweep_dir / RUNS})",
                  file=stderr)
            sys.exit(2)

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        from pipeline import artifacts

        # While Hydra runs, the entry point holds stderr to condense Hydra's reports into one line
        # (stages._runner.hydra_entry); ours are one line already.
        stderr = getattr(sys.stderr, "real", sys.stderr)
        try:
            check_launcher(config)
            if not str(config.hydra.sweeper._target_).endswith(".BasicSweeper"):
                return  # other sweepers choose their jobs as they go: nothing to check up front
            sweep_dir = check_sweep_dir(config)
            jobs, swept, shared = expand(config)
            _exclude(config, shared if len(jobs) > 1 else [])
            dirs = _resolve_dirs(config, jobs)
            if len(jobs) == 1:
                try:
                    check_names(jobs, dirs, sweep_dir)
                except ConfigError:
                    # One job is named after its overrides only where they make one folder name.
                    _exclude(config, shared)
                    dirs = _resolve_dirs(config, jobs)
            check_names(jobs, dirs, sweep_dir)
            check_distinct(jobs, dirs)
            check_inputs(str(config.hydra.job.name), dirs)
            index = merge_index(sweep_dir, _index(sweep_dir, jobs, dirs, swept, config), str(config.sweep_name))
            with artifacts.atomic_write(sweep_dir / INDEX) as fh:
                fh.write((json.dumps(index, indent=2) + "\n").encode())
            self._watch(config, sweep_dir, jobs, dirs, swept)
        except PipelineError as err:
            print(f"error: {err}", file=stderr)
            sys.exit(2)
        except Exception:
            # Hydra turns a callback's exception into a warning and goes on; a sweep must not
            # start unchecked.
            traceback.print_exc(file=stderr)
            sys.exit(1)
        print(f"sweep: {len(jobs)} jobs -> {sweep_dir}/ ({', '.join(swept) or 'no swept keys'})")
