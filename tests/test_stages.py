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
from pipeline.observables import Lifting, from_frame, to_frame
from pipeline.state import STATE_GROUPS

REPO = Path(__file__).resolve().parent.parent

#: Small enough for seconds, large enough that every stage has real work.
TINY = [
    "simulate.train.families=[helix,lemniscate]", "simulate.train.yaw_modes=[zero]",
    "simulate.train.n_per_case=2", "simulate.test.families=[helix,lemniscate]",
    "simulate.test.yaw_modes=[zero,tangent]", "simulate.test.n_per_case=1", "simulate.duration=4.0",
    "evaluate.horizons=[50,100]", "evaluate.windows_per_flight=3", "evaluate.max_horizon=120",
    "evaluate.closed_loop_duration=2.0", "evaluate.score_after=0.5", "evaluate.hover_recovery.n_trials=6",
    "evaluate.hover_recovery.duration=2.0", "evaluate.n_bootstrap=200", "evaluate.figure_flight=test/lemniscate/tangent/0",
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
    "design/figures/spectrum.pdf", "design/figures/spectrum_predictor.png", "design/modes.md", "evaluate/nrmse.csv", "evaluate/nrmse.md", "evaluate/nrmse.tex",
    "evaluate/windows.npz", "evaluate/closed_loop.csv", "evaluate/hover_recovery.csv",
    "evaluate/prediction.mcap", "evaluate/closed_loop.mcap", "report.md",
] + [f"evaluate/figures/{f}.{ext}" for f in ("nrmse_horizon", "prediction", "prediction_error", "closed_loop",
                                             "closed_loop_error", "flight_3d") for ext in ("png", "pdf")]


def test_every_artifact_exists_and_loads(tree: Path):
    for rel in EXPECTED:
        assert (tree / rel).is_file() and (tree / rel).stat().st_size > 0, rel
    sim = np.load(tree / "simulate/trajectories.npz")
    k, n1 = sim["x"].shape[:2]
    assert sim["x"].shape == (k, n1, 13) and sim["x_ref"].shape == (k, n1, 13)
    assert sim["u"].shape == (k, n1 - 1, 4) and sim["t"].shape == (n1,)
    assert list(sim["split"]) == ["train"] * 4 + ["test"] * 4
    assert list(sim["family"]) == ["helix", "helix", "lemniscate", "lemniscate"] * 2
    assert list(sim["yaw_mode"][4:]) == ["zero", "tangent"] * 2
    assert sim["labels"][5] == "test/helix/tangent/0"
    params = json.loads(str(sim["params"]))
    assert {"mass", "inertia", "arm_length", "c_tau", "gravity", "dt", "motor_thrust_max"} <= set(params)

    lifted = np.load(tree / "lift/lifted.npz")
    m, p = lifted["z"].shape
    # Only the training flights are lifted (evaluate lifts the states it predicts from itself).
    train = np.flatnonzero(sim["split"] == "train")
    assert m == train.size * (n1 - 1) and lifted["z_next"].shape == (m, p) and lifted["names"].shape == (p,)
    assert sorted(set(lifted["traj"])) == list(train) and set(lifted["split"]) == {"train"}
    assert lifted["C"].shape == (13, p)
    # x = C z reproduces the flights, snapshot by snapshot, in the frame of each pair's anchor.
    x_back = from_frame(lifted["z"] @ lifted["C"].T, sim["x"][lifted["traj"], lifted["anchor_step"]])
    np.testing.assert_allclose(x_back, sim["x"][lifted["traj"], lifted["step"]], atol=1e-12)

    model = np.load(tree / "identify/model.npz")
    # The predictor and the controllers' model each live on a subset of the lifted coordinates.
    pp = model["predictor_A"].shape[0]
    assert model["predictor_A"].shape == (pp, pp) and model["predictor_B"].shape == (pp, 4) and pp <= p
    assert set(model["predictor_names"]) <= set(lifted["names"]) and str(model["method"]) == "ls"
    s = model["bilinear"].size
    quad = 10 * int(model["bilinear_input_quadratic"])  # the thrusts' own products (i <= j)
    assert model["N"].shape == (pp, 4 * s + quad) and model["bilinear_columns"].shape == (s,)
    pc = model["A"].shape[0]
    assert model["B"].shape == (pc, 4) and set(model["names"]) <= set(lifted["names"])
    lqr = np.load(tree / "design/lqr.npz")
    assert np.max(np.abs(lqr["eig_closed"])) < 1.0
    assert lqr["K_lifted"].shape == (4, pc)


def test_nrmse_table_rows_and_columns(tree: Path):
    with (tree / "evaluate/nrmse.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0])[:4] == ["horizon", "group", "mean", "std"]
    assert {"ci_low", "ci_high", "rms_error", "signal_rms", "unit", "inflated", "n_flights"} <= set(rows[0])
    groups = list(STATE_GROUPS) + ["mean"]
    for h in (50, 100):
        assert [r["group"] for r in rows if int(r["horizon"]) == h] == groups
    for r in rows:
        assert float(r["ci_low"]) <= float(r["mean"]) <= float(r["ci_high"]), r
        assert int(r["n_flights"]) == 4 and int(r["n_windows"]) == 12
    paper = {r["group"]: float(r["paper_mean"]) for r in rows}
    assert paper["position"] == 3.2529 and paper["mean"] == 4.5895
    with (tree / "evaluate/nrmse_by_family.csv").open() as fh:
        fam = list(csv.DictReader(fh))
    assert {r["family"] for r in fam} == {"helix", "lemniscate"} and all(int(r["n_flights"]) == 2 for r in fam)
    with (tree / "evaluate/nrmse_by_yaw_mode.csv").open() as fh:
        assert {r["yaw_mode"] for r in csv.DictReader(fh)} == {"zero", "tangent"}
    report = (tree / "report.md").read_text()
    assert "Table II" in report and "evaluate/figures/prediction.png" in report and "Per heading mode" in report


def test_table_recomputed_from_windows_and_flights(tree: Path):
    """windows.npz + simulate/trajectories.npz + identify/model.npz give the same numbers as nrmse.csv."""
    windows = np.load(tree / "evaluate/windows.npz")
    sim = np.load(tree / "simulate/trajectories.npz")
    model = np.load(tree / "identify/model.npz")
    lifting = Lifting.from_json(str(model["predictor_lifting"]))
    assert lifting.frame == "heading"
    A, B, C, N = (model[k] for k in ("predictor_A", "predictor_B", "predictor_C", "N"))
    cols, z_star, u_star = model["bilinear_columns"], model["bilinear_z_offset"], model["u_hover"]
    # improved: (R, omega, R hat(omega) e3, R hat(omega)^2 e3) kron u about hover, and the thrust products
    assert cols.size == 18 and np.allclose(u_star, u_star[0])
    assert int(model["bilinear_input_quadratic"]) == 1 and N.shape[1] == 18 * 4 + 10
    x, u = sim["x"][windows["flights"]], sim["u"][windows["flights"]]
    with (tree / "evaluate/nrmse.csv").open() as fh:
        table = {(int(r["horizon"]), r["group"]): float(r["mean"]) for r in csv.DictReader(fh)}
    for h in np.unique(windows["horizon"]):
        sel = windows["horizon"] == h
        steps = windows["start"][sel][:, None] + np.arange(h + 1)
        x_win, u_win = x[windows["traj"][sel][:, None], steps], u[windows["traj"][sel][:, None], steps[:, :-1]]
        # Independently of predict_windows: lift in the segment's first state's frame, roll
        # z+ = A z + B u + N ((z_S - z_S*) kron (u - u*)), map back; every relift_steps steps start
        # again from the predicted state, quaternion normalised.
        k = int(windows["relift_steps"]) or int(h)
        assert k == 1  # improved's identify.relift_steps
        x0, parts = x_win[:, 0], []
        n_coords = cols.size
        for s in range(0, int(h), k):
            z = lifting(to_frame(x0, x0))
            seg = []
            for j in range(s, min(s + k, int(h))):
                du = u_win[:, j] - u_star
                prod = np.einsum("wi,wj->wij", z[:, cols] - z_star, du).reshape(len(z), n_coords * 4)
                # improved's identify.input_quadratic: the thrusts' own products, i <= j.
                prod = np.concatenate([prod] + [du[:, [a]] * du[:, a:] for a in range(4)], axis=1)
                z = z @ A.T + u_win[:, j] @ B.T + prod @ N.T
                seg.append(z @ C.T)
            parts.append(from_frame(np.stack(seg, axis=1), x0[:, None]))
            x0 = parts[-1][:, -1].copy()
            x0[:, 6:10] /= np.linalg.norm(x0[:, 6:10], axis=1, keepdims=True)
        x_pred = np.concatenate(parts, axis=1)
        for row in summarise(nrmse_by_group(x_pred, x_win[:, 1:])):
            assert row["mean"] == pytest.approx(table[(int(h), row["group"])], rel=1e-9)


def test_the_model_file_predicts_exactly_as_evaluate(tree: Path):
    """From a notebook, the saved model and flights alone (no config) give evaluate's predictions:
    its NRMSE table to 1e-12, and bit for bit what its prediction function returns."""
    from pipeline import Flights, KoopmanModel
    from pipeline.prediction import predict_windows

    model = KoopmanModel.load(tree / "identify/model.npz")
    flights = Flights.load(tree / "simulate/trajectories.npz", split="test")
    windows = np.load(tree / "evaluate/windows.npz")
    assert model.relift_steps == int(windows["relift_steps"]) == 1 and model.dt == 0.01
    with (tree / "evaluate/nrmse.csv").open() as fh:
        table = {(int(r["horizon"]), r["group"]): float(r["mean"]) for r in csv.DictReader(fh)}
    for h in np.unique(windows["horizon"]):
        sel = windows["horizon"] == h
        traj, start = windows["traj"][sel], windows["start"][sel]
        steps = start[:, None] + np.arange(int(h))
        x_pred = model.predict(flights.x[traj, start], flights.u[traj[:, None], steps])
        p = model.predictor
        np.testing.assert_array_equal(x_pred, predict_windows(p.A, p.B, p.C, p.lifting, flights.x, flights.u, traj,
                                                              start, int(h), model.relift_steps, model.bilinear)[0])
        for row in summarise(nrmse_by_group(x_pred, flights.x[traj[:, None], steps + 1])):
            assert row["mean"] == pytest.approx(table[(int(h), row["group"])], rel=1e-12, abs=0)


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
    from pipeline.recording import PLOT_NAMES, REFERENCE_PREFIX, plot_values, recorded_steps
    from pipeline.state import INPUT_NAMES

    sim = np.load(tree / "simulate/trajectories.npz")
    content = read_mcap(tree / "simulate/trajectories.mcap")
    assert content.provenance["stage"] == "simulate"
    assert "config" in content.metadata
    assert {ch.message_encoding for ch in content.channels} == {"protobuf"}
    # simulate.mcap_period = 0.03 s at dt = 0.01 s: every third state, and the last one.
    kept = recorded_steps(sim["x"].shape[1], 3)
    assert kept[1] == 3 and kept[-1] == sim["x"].shape[1] - 1
    # simulate.mcap_flights_per_case = 1: the first flight of each (split, family, heading).
    shown = [i for i, label in enumerate(sim["labels"]) if label.endswith("/0")]
    assert len(shown) == 6
    assert {c.split("/flight/")[1].rsplit("/", 1)[0] for c in content.messages if c.startswith("/flight/")} == {
        str(sim["labels"][i]) for i in shown}
    for i in shown:
        label = sim["labels"][i]
        states = content.messages[f"/flight/{label}/state"]
        times = np.array([t for t, _ in states]) / 1e9
        np.testing.assert_allclose(times, sim["t"][kept], atol=1e-9)
        # float32 in the file: equal to the npz's float64 rounded to float32.
        got = np.float32([[msg[n] for n in PLOT_NAMES] for _, msg in states])
        np.testing.assert_array_equal(got, np.float32(plot_values(sim["x"][i])[kept]))
        ref = np.float32([[msg[REFERENCE_PREFIX + n] for n in PLOT_NAMES] for _, msg in states])
        np.testing.assert_array_equal(ref, np.float32(plot_values(sim["x_ref"][i])[kept]))
        # Thrust k acts between states k and k+1: the last state has none.
        u = np.float32([[msg[n] for n in INPUT_NAMES] for _, msg in states[:-1]])
        np.testing.assert_array_equal(u, np.float32(sim["u"][i][kept[:-1]]))
        assert not set(INPUT_NAMES) & set(states[-1][1])
    # One /tf message per recorded step, with every flight's body frame.
    tf = content.messages["/tf"]
    assert len(tf) == len(kept)
    frames = {f["child_frame_id"]: f for f in tf[5][1]["transforms"]}
    assert set(frames) == {f"{sim['labels'][i]}/body" for i in shown}
    j, k = shown[1], kept[5]
    body = frames[f"{sim['labels'][j]}/body"]
    q = sim["x"][j, k, 6:10] / np.linalg.norm(sim["x"][j, k, 6:10])
    assert body["parent_frame_id"] == "world" and body["translation"]["x"] == sim["x"][j, k, 0]
    assert body["rotation"]["w"] == q[0] and body["timestamp"] == {"seconds": 0, "nanos": 150_000_000}
    # The scene: each vehicle locked to its body frame, each reference path in world.
    ((t0, update),) = content.messages["/scene"]
    entities = {e["id"]: e for e in update["entities"]}
    for i in shown:
        label = str(sim["labels"][i])
        assert entities[f"{label}/vehicle"]["frame_id"] == f"{label}/body"
        assert entities[f"{label}/vehicle"]["frame_locked"]
        points = entities[f"{label}/reference"]["lines"][0]["points"]
        assert points[-1] == dict(zip("xyz", sim["x_ref"][i, -1, 0:3].tolist()))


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


#: The Foxglove layouts (foxglove/) and the MCAP kind each is for.
LAYOUTS = {"flights.json": "simulate/trajectories.mcap", "closed_loop.json": "evaluate/closed_loop.mcap",
           "prediction.json": "evaluate/prediction.mcap"}


@pytest.mark.parametrize("layout_name", sorted(LAYOUTS))
def test_every_foxglove_panel_binds_on_the_mcap_kind_it_is_for(tree: Path, layout_name: str):
    import json

    from pipeline.artifacts import read_mcap

    content = read_mcap(tree / LAYOUTS[layout_name])
    layout = json.loads((REPO / "foxglove" / layout_name).read_text())
    panels = layout["configById"]

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(layout["layout"])) == sorted(panels)
    for key, cfg in panels.items():
        if key.startswith("Plot!"):
            assert cfg["paths"], key
            for path in cfg["paths"]:
                topic, field = path["value"].rsplit(".", 1)
                messages = content.messages.get(topic)
                assert messages, f"{layout_name} {key}: no topic {topic}"
                assert field in messages[0][1], f"{layout_name} {key}: {topic} has no field {field}"
        else:
            assert key.startswith("3D!"), key
            assert cfg["followTf"] == "world" and cfg["topics"]
            for topic in cfg["topics"]:
                assert content.messages.get(topic), f"{layout_name} {key}: no topic {topic}"
            entities = content.messages["/scene"][0][1]["entities"]
            frames = {f["child_frame_id"] for _, m in content.messages["/tf"] for f in m["transforms"]}
            # Every frame-locked marker rides a frame that /tf publishes.
            assert {e["frame_id"] for e in entities if e.get("frame_locked")} <= frames


def test_leave_one_family_out_stage(tree: Path):
    run_stage("lofo", tree)
    with (tree / "lofo/lofo.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert {r["left_out"] for r in rows} == {"helix", "lemniscate"}
    assert {int(r["horizon"]) for r in rows} == {50, 100}
    for r in rows:
        assert int(r["n_train_flights"]) == 2 and int(r["n_flights"]) == 2
        assert float(r["left_out_ci_low"]) <= float(r["left_out_mean"]) <= float(r["left_out_ci_high"])
