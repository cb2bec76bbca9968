"""Hydra multirun: one folder per job, collisions refused up front, nothing in Hydra's folders,
the joblib and submitit launchers, upstream stages shared through the cache, the sweep summary."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from test_stages import REPO, TINY

#: Tiny flights and the lightest evaluate: the sweep machinery is under test, not the numbers.
LIGHT = [o for o in TINY if not o.startswith("identify.")] + [
    "evaluate.figures=false", "evaluate.mcap=false", "simulate.mcap=false",
    "controller=[koopman_lqr]", "progress=false"]


def sweep(cwd: Path, module: str, *overrides: str, check: bool = True) -> subprocess.CompletedProcess:
    """``python -m stages.<module> -m ...`` run from ``cwd`` (a fresh folder: nothing else in it)."""
    env = dict(os.environ, PYTHONHASHSEED="0", OMP_NUM_THREADS="1", PYTHONPATH=str(REPO))
    env.pop("HYDRA_FULL_ERROR", None)
    env.pop("KOOPMAN_QUAD_CACHE", None)
    proc = subprocess.run([sys.executable, "-m", f"stages.{module}", "-m", *overrides], cwd=cwd,
                          capture_output=True, text=True, env=env, timeout=600)
    if check and proc.returncode != 0:
        raise AssertionError(f"sweep failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return proc


def tree(root: Path) -> set[str]:
    return {p.relative_to(root).as_posix() for p in root.rglob("*")}


def test_each_job_gets_its_own_folder_named_by_what_it_sweeps_and_nothing_else_is_written(tmp_path: Path):
    proc = sweep(tmp_path, "simulate", *LIGHT, "seed=0,1")
    # Only the artifacts tree (no multirun/, outputs/, .hydra), and in it only the sweep and the cache.
    assert sorted(os.listdir(tmp_path)) == ["artifacts"]
    assert sorted(os.listdir(tmp_path / "artifacts")) == [".cache", "sweeps"]
    sweep_dir = tmp_path / "artifacts" / "sweeps" / "improved"
    # The overrides every job shares (the tiny config) are not in the folder names.
    assert sorted(os.listdir(sweep_dir)) == ["multirun.yaml", "runs.json", "seed=0", "seed=1", "sweep.json"]
    flights = [np.load(sweep_dir / f"seed={s}" / "simulate/trajectories.npz")["x"] for s in (0, 1)]
    assert not np.array_equal(flights[0], flights[1])  # each job wrote its own seed's flights
    index = json.loads((sweep_dir / "sweep.json").read_text())
    assert index["swept"] == ["seed"] and [j["artifacts_dir"] for j in index["jobs"]] == ["seed=0", "seed=1"]
    assert "sweep: 2 jobs" in proc.stdout


@pytest.mark.parametrize("artifacts_dir", ["{tmp}/one", "{tmp}/one/${{seed}}/..", "{tmp}/by_method/${{identify.method}}"])
def test_jobs_that_would_share_a_folder_are_refused_before_anything_runs(tmp_path: Path, artifacts_dir: str):
    work = tmp_path / "work"
    work.mkdir()
    target = artifacts_dir.format(tmp=tmp_path)
    proc = sweep(work, "simulate", *LIGHT, f"artifacts_dir={target}", "seed=0,1", check=False)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: artifacts_dir: jobs #0") and "#1" in lines[0], proc.stderr
    assert os.listdir(work) == [] and sorted(os.listdir(tmp_path)) == ["work"]  # nothing made anywhere


def test_a_folder_inside_another_jobs_folder_is_refused(tmp_path: Path):
    proc = sweep(tmp_path, "simulate", *LIGHT, f"artifacts_dir={tmp_path}/a,{tmp_path}/a/b", check=False)
    assert proc.returncode == 2 and "writes inside" in proc.stderr and not (tmp_path / "a").exists()


def test_one_stage_alone_has_no_inputs_in_new_folders_and_says_what_to_run(tmp_path: Path):
    proc = sweep(tmp_path, "identify", *LIGHT, "identify=ls,tls", check=False)
    assert proc.returncode == 2
    assert "lift/lifted.npz: missing in 2 of 2 jobs' folders" in proc.stderr and "stages.reproduce" in proc.stderr
    assert os.listdir(tmp_path) == []


def test_the_slurm_preset_refuses_to_start_without_partition_time_and_memory(tmp_path: Path):
    proc = sweep(tmp_path, "simulate", *LIGHT, "seed=0,1", "hydra/launcher=slurm", check=False)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    for key in ("partition", "timeout_min", "mem_gb"):
        assert f"hydra.launcher.{key}" in proc.stderr
    assert os.listdir(tmp_path) == []


def _count(runs: dict, stage: str) -> tuple[int, int]:
    row = runs["stages"][stage]
    return row["executed"], row["restored"]


@pytest.fixture(scope="module")
def methods_sweep(tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    """A sweep over identify.method through joblib with 2 workers."""
    cwd = tmp_path_factory.mktemp("methods")
    proc = sweep(cwd, "reproduce", *LIGHT, "identify=ls,tls,l1", "hydra/launcher=local",
                 "hydra.launcher.n_jobs=2")
    return cwd / "artifacts" / "sweeps" / "improved", proc


def test_a_sweep_over_identify_runs_simulate_and_lift_once_through_joblib(methods_sweep):
    sweep_dir, proc = methods_sweep
    runs = json.loads((sweep_dir / "runs.json").read_text())
    assert _count(runs, "simulate") == (1, 2) and _count(runs, "lift") == (1, 2)
    assert _count(runs, "identify") == (3, 0) and _count(runs, "evaluate") == (3, 0)
    assert "sweep: simulate: executed 1, restored from cache 2" in proc.stdout
    assert proc.stdout.count("simulate: restored from cache") == 2
    # Restored, not recomputed: the same bytes in every job (copies of the cache entry).
    digests = {(sweep_dir / f"identify={m}" / "lift/lifted.npz").read_bytes() for m in ("ls", "tls", "l1")}
    assert len(digests) == 1


def test_no_job_overwrites_another(methods_sweep):
    sweep_dir, _ = methods_sweep
    for method in ("ls", "tls", "l1"):
        model = np.load(sweep_dir / f"identify={method}" / "identify/model.npz")
        assert str(model["method"]) == method
        manifest = json.loads((sweep_dir / f"identify={method}" / "evaluate/manifest.json").read_text())
        assert manifest["stage"] == "evaluate"


def test_the_summary_puts_each_jobs_overrides_beside_its_own_results(methods_sweep):
    sweep_dir, _ = methods_sweep
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.run([sys.executable, "-m", "stages.summary", str(sweep_dir), "--against", "identify",
                           "--metric", "nrmse_mean_h50", "--metric", "pbh_min_margin", "--log", "pbh_min_margin"],
                          capture_output=True, text=True, env=env, cwd=REPO, timeout=120)
    assert proc.returncode == 0, proc.stderr
    with (sweep_dir / "summary.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["identify"] for r in rows] == ["ls", "tls", "l1"]
    for r in rows:
        job = sweep_dir / f"identify={r['identify']}"
        with (job / "evaluate/nrmse.csv").open() as fh:
            table = {(x["group"], int(x["horizon"])): float(x["mean"]) for x in csv.DictReader(fh)}
        assert float(r["nrmse_position_h100"]) == table[("position", 100)]
        assert float(r["nrmse_mean_h50"]) == table[("mean", 50)]
        report = json.loads(str(np.load(job / "design/lqr.npz")["report"]))
        # No marginal or unstable mode (the l1 fit can be strictly stable): nothing to control, inf.
        assert float(r["pbh_min_margin"]) == min((m["controllability_margin"] for m in report["marginal_modes"]),
                                                 default=float("inf"))
        assert 0.0 <= float(r["hover_success_koopman_lqr"]) <= 1.0
    for name in ("nrmse_mean_h50_vs_identify", "pbh_min_margin_vs_identify"):
        assert (sweep_dir / "figures" / f"{name}.png").stat().st_size > 0
    text = (sweep_dir / "summary.md").read_text()
    assert "`nrmse_mean_h50` against `identify`" in text and "## Jobs" in text


def test_the_summary_refuses_a_column_that_is_not_there_in_one_line(methods_sweep):
    sweep_dir, _ = methods_sweep
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.run([sys.executable, "-m", "stages.summary", str(sweep_dir), "--metric", "nrmse_typo"],
                          capture_output=True, text=True, env=env, cwd=REPO, timeout=120)
    assert proc.returncode == 2 and proc.stderr.startswith("error: --metric: no column 'nrmse_typo'")
    assert len(proc.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_submitit_local_executor_runs_the_jobs_in_their_own_processes(tmp_path: Path):
    sweep(tmp_path, "simulate", *LIGHT, "seed=0,1", "hydra/launcher=local_submitit")
    sweep_dir = tmp_path / "artifacts" / "sweeps" / "improved"
    for s in (0, 1):
        assert (sweep_dir / f"seed={s}" / "simulate/manifest.json").is_file()
    assert (sweep_dir / ".submitit").is_dir()  # submitit's logs stay inside the sweep folder
    assert sorted(os.listdir(tmp_path)) == ["artifacts"]


@pytest.mark.slow
def test_the_54_job_noise_sweep_simulates_and_lifts_once_per_noise_level_and_seed(tmp_path: Path):
    """The study's shape (3 methods x 6 noise levels x 3 seeds) on tiny flights, through joblib."""
    proc = sweep(tmp_path, "reproduce", *LIGHT, "identify=ls,tls,l1",
                 "simulate.measurement_noise.level=0,1,2,4,8,16", "seed=0,1,2", "hydra/launcher=local",
                 "evaluate.hover_recovery.n_trials=2")
    runs = json.loads((tmp_path / "artifacts/sweeps/improved/runs.json").read_text())
    assert runs["jobs"] == 54
    assert _count(runs, "simulate") == (18, 36) and _count(runs, "lift") == (18, 36)
    assert _count(runs, "identify") == (54, 0)
    assert "sweep: simulate: executed 18, restored from cache 36" in proc.stdout


def test_group_stats_run_over_the_keys_left_out_and_count_what_is_not_finite():
    from pipeline.sweeps import group_stats, override_values

    rows = [{**override_values([f"identify={m}", f"level={lv}", f"seed={s}"]),
             "nrmse": v} for (m, lv, s), v in {
        ("ls", 0, 0): 1.0, ("ls", 0, 1): 3.0, ("ls", 2, 0): 5.0, ("ls", 2, 1): float("nan"),
        ("tls", 0, 0): 2.0, ("tls", 0, 1): 2.0, ("tls", 2, 0): 7.0, ("tls", 2, 1): 9.0}.items()]
    assert rows[0] == {"identify": "ls", "level": 0, "seed": 0, "nrmse": 1.0}
    stats = group_stats(rows, "nrmse", "level", ["identify"])
    got = {(s["identify"], s["level"]): s for s in stats}
    assert [(s["identify"], s["level"]) for s in stats] == [("ls", 0), ("ls", 2), ("tls", 0), ("tls", 2)]
    assert got[("ls", 0)]["mean"] == 2.0 and got[("ls", 0)]["std"] == pytest.approx(np.std([1, 3], ddof=1))
    assert got[("ls", 2)]["n"] == 1 and got[("ls", 2)]["n_nonfinite"] == 1 and np.isnan(got[("ls", 2)]["std"])
    assert (got[("tls", 2)]["min"], got[("tls", 2)]["max"]) == (7.0, 9.0)
    from pipeline.errors import ConfigError

    with pytest.raises(ConfigError, match="--by: no column 'method'"):
        group_stats(rows, "nrmse", "level", ["method"])


def test_a_sweep_name_that_leaves_the_sweeps_folder_is_refused(tmp_path: Path):
    proc = sweep(tmp_path, "simulate", *LIGHT, "sweep_name=../../../x", "seed=0,1", check=False)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert proc.stderr.strip().splitlines()[-1].startswith("error: sweep_name: must be a folder name inside")
    assert not any(tmp_path.parent.glob("x")) and not (tmp_path / "artifacts").exists()


def test_a_one_job_sweep_with_an_absolute_cache_dir_makes_one_folder(tmp_path: Path):
    cache = tmp_path / "somewhere" / "cache"
    sweep(tmp_path, "simulate", *LIGHT, f"cache_dir={cache}")
    sweep_dir = tmp_path / "artifacts" / "sweeps" / "improved"
    jobs = [p for p in sweep_dir.iterdir() if p.is_dir()]
    assert [p.name for p in jobs] == ["defaults"], jobs
    assert (jobs[0] / "simulate" / "trajectories.npz").is_file()


@pytest.mark.parametrize("launcher", [[], ["hydra/launcher=local", "hydra.launcher.n_jobs=2"]])
def test_a_failing_job_is_named_and_the_others_still_run(tmp_path: Path, launcher: list[str]):
    proc = sweep(tmp_path, "simulate", *LIGHT, "simulate.pd.position_zeta=-1,0.9,-2", *launcher, check=False)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr
    sweep_dir = tmp_path / "artifacts" / "sweeps" / "improved"
    assert (sweep_dir / "simulate.pd.position_zeta=0.9" / "simulate" / "trajectories.npz").is_file()
    runs = json.loads((sweep_dir / "runs.json").read_text())
    assert [f["job"] for f in runs["failed"]] == ["job #0 (simulate.pd.position_zeta=-1)",
                                                  "job #2 (simulate.pd.position_zeta=-2)"]
    assert all("simulate.pd.position_zeta" in f["error"] for f in runs["failed"])
    assert "error: job #0 (simulate.pd.position_zeta=-1): simulate.pd.position_zeta" in proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("error: 2 of 3 jobs failed: job #0") and "job #2" in last, last
    assert "sweep: 1 of 3 jobs finished" in proc.stdout


def test_a_second_sweep_adds_its_jobs_or_is_refused(tmp_path: Path):
    sweep(tmp_path, "simulate", *LIGHT, "seed=0,1")
    sweep(tmp_path, "simulate", *LIGHT, "seed=1,2")
    sweep_dir = tmp_path / "artifacts" / "sweeps" / "improved"
    index = json.loads((sweep_dir / "sweep.json").read_text())
    assert [j["artifacts_dir"] for j in index["jobs"]] == ["seed=0", "seed=1", "seed=2"]
    proc = sweep(tmp_path, "simulate", *LIGHT, "simulate.duration=2.0,3.0", check=False)
    assert proc.returncode == 2 and "error: sweep_name: " in proc.stderr and "another sweep" in proc.stderr
    assert json.loads((sweep_dir / "sweep.json").read_text()) == index
    assert not (sweep_dir / "simulate.duration=2.0").exists()


def test_the_summary_of_a_sweep_with_a_failed_job_names_it(methods_sweep, tmp_path: Path):
    sweep_dir = Path(shutil.copytree(methods_sweep[0], tmp_path / "sweep"))
    (sweep_dir / "identify=tls" / "evaluate" / "nrmse.csv").unlink()
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.run([sys.executable, "-m", "stages.summary", str(sweep_dir), "--against", "identify"],
                          capture_output=True, text=True, env=env, cwd=REPO, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "summary: 2 jobs (1 failed" in proc.stdout
    with (sweep_dir / "summary.csv").open() as fh:
        assert [r["identify"] for r in csv.DictReader(fh)] == ["ls", "l1"]
    text = (sweep_dir / "summary.md").read_text()
    assert "## Failed jobs" in text and "identify=tls" in text.split("## Failed jobs")[1].split("##")[0]
