"""End to end: the five stages on tiny flights into a temporary ``artifacts_dir``."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline.metrics import nrmse_by_group, summarise
from pipeline.observables import Lifting
from pipeline.prediction import predict
from pipeline.state import STATE_GROUPS

REPO = Path(__file__).resolve().parent.parent

#: Small enough for seconds, large enough that every stage has real work.
TINY = [
    "simulate.n_trajectories=3", "simulate.n_test_trajectories=2", "simulate.duration=4.0",
    "evaluate.horizons=[50,100]", "evaluate.n_windows=12", "evaluate.max_horizon=120",
    "evaluate.closed_loop_duration=2.0", "evaluate.score_after=0.5", "evaluate.hover_recovery.n_trials=6",
    "evaluate.hover_recovery.duration=2.0", "identify.method=ls",
]


def run_stage(module: str, root: Path, *overrides: str, check: bool = True) -> subprocess.CompletedProcess:
    """``python -m stages.<module>`` into ``root`` with the tiny config plus ``overrides``."""
    env = dict(os.environ, PYTHONHASHSEED="0")
    env.pop("HYDRA_FULL_ERROR", None)
    proc = subprocess.run(
        [sys.executable, "-m", f"stages.{module}", f"artifacts_dir={root}", *TINY, *overrides],
        cwd=REPO, capture_output=True, text=True, env=env, timeout=300,
    )
    if check and proc.returncode != 0:
        raise AssertionError(f"stages.{module} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return proc


@pytest.fixture(scope="module")
def tree(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("artifacts")
    run_stage("reproduce", root)
    return root


EXPECTED = [
    "simulate/trajectories.npz", "simulate/trajectories.mcap", "lift/lifted.npz",
    "identify/model.npz", "design/lqr.npz", "design/figures/spectrum.png",
    "design/figures/spectrum.pdf", "evaluate/nrmse.csv", "evaluate/nrmse.md", "evaluate/nrmse.tex",
    "evaluate/windows.npz", "evaluate/closed_loop.csv", "evaluate/hover_recovery.csv",
    "evaluate/prediction.mcap", "evaluate/closed_loop.mcap", "report.md",
] + [f"evaluate/figures/{f}.{ext}" for f in ("nrmse_horizon", "prediction", "closed_loop", "flight_3d")
     for ext in ("png", "pdf")]


def test_every_artifact_exists_and_loads(tree: Path):
    for rel in EXPECTED:
        assert (tree / rel).is_file() and (tree / rel).stat().st_size > 0, rel
    sim = np.load(tree / "simulate/trajectories.npz")
    k, n1 = sim["x"].shape[:2]
    assert sim["x"].shape == (k, n1, 13) and sim["x_ref"].shape == (k, n1, 13)
    assert sim["u"].shape == (k, n1 - 1, 4) and sim["t"].shape == (n1,)
    assert list(sim["split"]) == ["train"] * 3 + ["test"] * 2
    params = json.loads(str(sim["params"]))
    assert {"mass", "inertia", "arm_length", "c_tau", "gravity", "dt", "motor_thrust_max"} <= set(params)

    lifted = np.load(tree / "lift/lifted.npz")
    m, p = lifted["z"].shape
    assert m == k * (n1 - 1) and lifted["z_next"].shape == (m, p) and lifted["names"].shape == (p,)
    assert lifted["C"].shape == (13, p)
    # x = C z reproduces the flights, snapshot by snapshot.
    x_back = lifted["z"] @ lifted["C"].T
    np.testing.assert_allclose(x_back, sim["x"][lifted["traj"], lifted["step"]], atol=1e-12)

    model = np.load(tree / "identify/model.npz")
    assert model["A"].shape == (p, p) and model["B"].shape == (p, 4) and str(model["method"]) == "ls"
    lqr = np.load(tree / "design/lqr.npz")
    assert np.max(np.abs(lqr["eig_closed"])) < 1.0
    assert lqr["K_lifted"].shape == (4, p)


def test_nrmse_table_rows_and_columns(tree: Path):
    with (tree / "evaluate/nrmse.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["group", "mean", "std", "horizon", "paper_mean", "paper_std"]
    groups = list(STATE_GROUPS) + ["mean"]
    for h in (50, 100):
        assert [r["group"] for r in rows if int(r["horizon"]) == h] == groups
    paper = {r["group"]: float(r["paper_mean"]) for r in rows}
    assert paper["position"] == 3.2529 and paper["mean"] == 4.5895
    report = (tree / "report.md").read_text()
    assert "Table II" in report and "evaluate/figures/prediction.png" in report


def test_table_recomputed_from_windows_and_lifted_snapshots(tree: Path):
    """windows.npz + lift/lifted.npz + identify/model.npz give the same numbers as nrmse.csv."""
    windows = np.load(tree / "evaluate/windows.npz")
    lifted = np.load(tree / "lift/lifted.npz")
    model = np.load(tree / "identify/model.npz")
    lifting = Lifting.from_json(str(model["lifting"]))
    index = {(int(t), int(s)): i for i, (t, s) in enumerate(zip(lifted["traj"], lifted["step"]))}
    x_of = lambda rows: lifted["z"][rows] @ lifted["C"].T  # noqa: E731
    with (tree / "evaluate/nrmse.csv").open() as fh:
        table = {(int(r["horizon"]), r["group"]): float(r["mean"]) for r in csv.DictReader(fh)}
    for h in np.unique(windows["horizon"]):
        sel = windows["horizon"] == h
        rows = np.array([[index[(t, s + k)] for k in range(h)]
                         for t, s in zip(windows["traj"][sel], windows["start"][sel])])
        x0 = x_of(rows[:, 0])
        x_true = lifted["z_next"][rows] @ lifted["C"].T
        x_pred = predict(model["A"], model["B"], model["C"], lifting(x0), lifted["u"][rows])
        for row in summarise(nrmse_by_group(x_pred, x_true)):
            assert row["mean"] == pytest.approx(table[(int(h), row["group"])], rel=1e-9)


def _statuses(stdout: str) -> dict[str, str]:
    return {line.split(":")[0]: ("cached" if "up to date" in line else "ran")
            for line in stdout.splitlines() if line.split(":")[0] in
            ("simulate", "lift", "identify", "design", "evaluate")}


def test_rerun_is_cached_and_an_override_reruns_only_downstream(tree: Path):
    again = run_stage("reproduce", tree)
    assert set(_statuses(again.stdout).values()) == {"cached"}
    changed = run_stage("reproduce", tree, "identify.rtol=1e-9")
    assert _statuses(changed.stdout) == {"simulate": "cached", "lift": "cached", "identify": "ran",
                                         "design": "ran", "evaluate": "ran"}
    back = run_stage("reproduce", tree)  # the default again: identify and downstream rerun
    assert _statuses(back.stdout)["lift"] == "cached" and _statuses(back.stdout)["identify"] == "ran"


def test_missing_upstream_names_the_stage_to_run(tmp_path: Path):
    proc = run_stage("identify", tmp_path, check=False)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0
    assert "lift/lifted.npz" in proc.stderr and "python -m stages.lift" in proc.stderr
    assert not any(tmp_path.rglob("*.npz"))


def test_flight_mcap_reads_back_equal_to_the_npz(tree: Path):
    from pipeline.artifacts import read_mcap
    from pipeline.state import INPUT_NAMES, STATE_NAMES

    sim = np.load(tree / "simulate/trajectories.npz")
    content = read_mcap(tree / "simulate/trajectories.mcap")
    assert content.provenance["stage"] == "simulate"
    assert "config" in content.metadata
    for i, label in enumerate(sim["labels"]):
        states = content.messages[f"/flight/{label}/state"]
        times = np.array([t for t, _ in states]) / 1e9
        np.testing.assert_allclose(times, sim["t"], atol=1e-9)
        x = np.array([[msg[n] for n in STATE_NAMES] for _, msg in states])
        np.testing.assert_array_equal(x, sim["x"][i])  # JSON round-trips float64 exactly
        u = np.array([[msg[n] for n in INPUT_NAMES] for _, msg in content.messages[f"/flight/{label}/thrust"]])
        np.testing.assert_array_equal(u, sim["u"][i])
        ref = np.array([[msg[n] for n in STATE_NAMES] for _, msg in content.messages[f"/flight/{label}/reference"]])
        np.testing.assert_array_equal(ref, sim["x_ref"][i])
        pose = content.messages[f"/flight/{label}/pose"][5][1]["pose"]
        assert pose["position"]["x"] == sim["x"][i, 5, 0] and pose["orientation"]["w"] == sim["x"][i, 5, 6]
    assert len(content.messages["/tf"]) == sim["x"].shape[0] * sim["x"].shape[1]


def test_cfg_job_prints_the_resolved_config(tmp_path: Path):
    proc = subprocess.run([sys.executable, "-m", "stages.identify", "identify.method=l1", "--cfg", "job", "--resolve"],
                          cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "method: l1" in proc.stdout and "artifacts_dir: artifacts/improved" in proc.stdout


def test_a_stage_refuses_inputs_whose_upstream_changed(tree: Path, tmp_path: Path):
    """A new model with the previous design (e.g. design failed after identify reran) is refused."""
    import shutil

    root = tmp_path / "copy"
    shutil.copytree(tree, root)
    run_stage("identify", root, "identify.method=dmdc")
    before = (root / "evaluate/nrmse.csv").read_bytes()
    proc = run_stage("evaluate", root, "identify.method=dmdc", check=False)
    assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0
    assert "design/lqr.npz: stale: identify/model.npz changed" in proc.stderr
    assert "python -m stages.design" in proc.stderr
    assert (root / "evaluate/nrmse.csv").read_bytes() == before
