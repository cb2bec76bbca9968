"""``evaluate``: open-loop NRMSE (Table II), NRMSE against horizon, closed-loop comparison, report.

Reads every upstream artifact; writes ``evaluate/`` (tables, ``windows.npz``, figures,
``prediction.mcap``, ``closed_loop.mcap``) and ``report.md`` at the root of ``artifacts_dir``.
"""

from __future__ import annotations

import json

import numpy as np
from omegaconf import DictConfig, OmegaConf

from pipeline import artifacts, plots, tables
from pipeline.controller_registry import ControllerContext, check_controllers, controller_builders
from pipeline.dynamics import hover_state
from pipeline.errors import ConfigError
from pipeline.evaluation import hover_recovery, tracking_errors
from pipeline.lqr_control import perturb, sample_offsets
from pipeline.metrics import MEAN_ROW, nrmse_by_group, nrmse_by_horizon, summarise
from pipeline.prediction import predict_windows, sample_window_set, sample_windows
from pipeline.simulation import simulate_each
from pipeline.state import INPUT_NAMES, STATE_NAMES
from pipeline.trajectories import Reference
from stages._runner import StageRun, config_section, hydra_entry, section
from stages.design import DESIGN_SCHEMA, MODEL_SCHEMA
from stages.identify import LIFTED_SCHEMA
from stages.lift import TRAJECTORIES_SCHEMA
from stages.simulate import vehicle_params

#: Plot styles of the paper's comparison figure (reference red, PID blue, Koopman black).
STYLES = {
    "reference": {"color": "tab:red", "linestyle": "--"},
    "pid": {"color": "tab:blue"},
    "koopman_lqr": {"color": "black"},
    "local_lqr": {"color": "tab:green", "linestyle": "-."},
    "koopman_mpc": {"color": "tab:purple", "linestyle": ":"},
}
# Window starts use their own stream of the run's seed.
_WINDOW_STREAM = 5


def _offsets(rng: np.random.Generator, n: int, bounds: dict) -> np.ndarray:
    return sample_offsets(rng, n, bounds["position"], bounds["velocity"],
                          np.radians(bounds["attitude_deg"]), bounds["angular_velocity"])


def _prediction_mcap(run: StageRun, t: np.ndarray, x_pred: np.ndarray, x_true: np.ndarray,
                     traj: np.ndarray, start: np.ndarray, labels: np.ndarray) -> None:
    fields = artifacts.number_fields_schema("state", STATE_NAMES)
    pose = artifacts.pose_in_frame_schema()
    channels, messages = [], []
    for w in range(x_pred.shape[0]):
        base = f"/window/{w}"
        meta = {"flight": str(labels[traj[w]]), "start_step": str(int(start[w]))}
        for kind in ("true", "predicted"):
            channels += [artifacts.McapChannel(f"{base}/{kind}", "koopman_quad.State", fields, meta),
                         artifacts.McapChannel(f"{base}/{kind}_pose", artifacts.POSE_IN_FRAME_SCHEMA_NAME, pose, meta)]
        times = artifacts.seconds_to_ns(t[start[w] + 1: start[w] + 1 + x_pred.shape[1]])
        for k, tk in enumerate(times.tolist()):
            for kind, xs in (("true", x_true[w, k]), ("predicted", x_pred[w, k])):
                q = xs[6:10] / np.linalg.norm(xs[6:10])
                messages.append((f"{base}/{kind}", tk, dict(zip(STATE_NAMES, xs.tolist()))))
                messages.append((f"{base}/{kind}_pose", tk, artifacts.pose_in_frame_message(tk, xs[0:3], q)))
    run.write_mcap("prediction.mcap", channels, messages)


def _closed_loop_mcap(run: StageRun, t: np.ndarray, flown: dict, x_ref: np.ndarray, labels: list[str]) -> None:
    """Reference, and each controller's states and motor commands, per held-out flight."""
    fields = artifacts.number_fields_schema("state", STATE_NAMES)
    thrust = artifacts.number_fields_schema("motor_thrusts", INPUT_NAMES)
    pose = artifacts.pose_in_frame_schema()
    channels, messages = [], []
    t_ns = artifacts.seconds_to_ns(t).tolist()
    for i, label in enumerate(labels):
        series = {"reference": (x_ref[i], None),
                  **{c: xu[i] for c, xu in flown.items() if xu[i] is not None}}
        for name, (xs, us) in series.items():
            base = f"/closed_loop/{label}/{name}"
            channels += [artifacts.McapChannel(f"{base}/state", "koopman_quad.State", fields),
                         artifacts.McapChannel(f"{base}/pose", artifacts.POSE_IN_FRAME_SCHEMA_NAME, pose)]
            if us is not None:
                channels.append(artifacts.McapChannel(f"{base}/thrust", "koopman_quad.MotorThrusts", thrust))
            for k, tk in enumerate(t_ns):
                messages.append((f"{base}/state", tk, dict(zip(STATE_NAMES, xs[k].tolist()))))
                messages.append((f"{base}/pose", tk, artifacts.pose_in_frame_message(tk, xs[k, 0:3], xs[k, 6:10])))
                if us is not None and k < len(us):
                    messages.append((f"{base}/thrust", tk, dict(zip(INPUT_NAMES, us[k].tolist()))))
    run.write_mcap("closed_loop.mcap", channels, messages)


def _report(run: StageRun, nrmse_rows: list[dict], cl_rows: list[dict], hover_rows: list[dict],
            design: dict, model: dict) -> str:
    prov = run.provenance
    cols = ["horizon", "group", "mean", "std", "paper_mean", "paper_std"]
    cl_cols = ["controller", "group", "rms_mean", "rms_max", "n_flights", "n_diverged"]
    figures = ["nrmse_horizon", "prediction", "closed_loop", "flight_3d"]
    lines = [
        f"# koopman-quad report: experiment `{run.cfg.experiment}`", "",
        f"Code: commit `{prov['code'].get('commit')}` (dirty: {prov['code'].get('dirty')}), "
        f"sources `{prov['code']['source_hash'][:12]}`; seed {run.cfg.seed}.", "",
        f"Model: method `{model['method']}`, p = {model['A'].shape[0]}, spectral radius of A "
        f"{design['spectral_radius_open']:.6f}, of A - BK {design['spectral_radius_closed']:.6f} "
        f"(DARE residual {design['dare_residual']:.2e}).", "",
        "## Open-loop prediction NRMSE (%) on held-out flights (paper Table II beside ours)", "",
        tables.to_markdown(nrmse_rows, cols),
        "## Closed-loop tracking RMS error per state group (m, m/s, rad, rad/s)", "",
        tables.to_markdown(cl_rows, cl_cols),
        "## Hover recovery from random offsets", "",
        tables.to_markdown(hover_rows, ["controller", "n_trials", "n_success", "success_rate", "n_diverged",
                                        "median_final_position_error"]),
        "## Figures", "",
        "![spectrum](design/figures/spectrum.png)", "",
        *[f"![{f}](evaluate/figures/{f}.png)\n" for f in figures],
        "## Config", "", "```json", json.dumps(
            {k: v for k, v in section(run.cfg, "").items() if k not in ("force", "progress", "artifacts_dir")},
            indent=2, sort_keys=True), "```", "",
    ]
    return "\n".join(lines)


def configure(run_cfg: DictConfig) -> None:
    """Check the evaluate values that need no data (the rest is checked against the flights)."""
    cfg = section(run_cfg, "evaluate")
    with config_section("evaluate"):
        if cfg["split"] not in ("train", "test"):
            raise ConfigError("split", f"must be train or test, got {cfg['split']!r}")
        for key in ("n_windows", "max_horizon"):
            if cfg[key] < 1:
                raise ConfigError(key, f"must be >= 1, got {cfg[key]}")
        if not cfg["horizons"] or min(cfg["horizons"]) < 1:
            raise ConfigError("horizons", f"must be a non-empty list of steps >= 1, got {cfg['horizons']}")
        if not cfg["closed_loop_duration"] > 0:
            raise ConfigError("closed_loop_duration", f"must be > 0, got {cfg['closed_loop_duration']}")
        hover = cfg["hover_recovery"]
        if hover["n_trials"] < 1:
            raise ConfigError("hover_recovery.n_trials", f"must be >= 1, got {hover['n_trials']}")
        if not hover["duration"] > 0:
            raise ConfigError("hover_recovery.duration", f"must be > 0, got {hover['duration']}")
        for name in ("closed_loop_offset", "hover_recovery.offset"):
            bounds = OmegaConf.select(run_cfg.evaluate, name)
            for key, value in bounds.items():
                if not value >= 0:
                    raise ConfigError(f"{name}.{key}", f"must be >= 0, got {value}")
    check_controllers(section(run_cfg, "controller"), vehicle_params(run_cfg))


def body(run: StageRun) -> str:
    configure(run.cfg)
    cfg = section(run.cfg, "evaluate")
    params = vehicle_params(run.cfg)
    traj_data, _ = run.load_npz("simulate/trajectories.npz", TRAJECTORIES_SCHEMA)
    run.load_npz("lift/lifted.npz", LIFTED_SCHEMA)  # validated: windows.npz refers to it
    model, _ = run.load_npz("identify/model.npz", MODEL_SCHEMA)
    design, _ = run.load_npz("design/lqr.npz", DESIGN_SCHEMA)
    lifting = run.load_lifting("identify/model.npz", model)
    sim_params = json.loads(str(traj_data["params"]))
    dt = float(sim_params["dt"])
    t, x, u = traj_data["t"], traj_data["x"], traj_data["u"]
    labels = traj_data["labels"]
    n_steps = u.shape[1]

    with config_section("evaluate"):
        flights = np.flatnonzero(traj_data["split"] == cfg["split"])
        if flights.size == 0:
            raise ConfigError("split", f"no {cfg['split']} flights in simulate/trajectories.npz")
        rng = np.random.default_rng([int(run.cfg.seed), _WINDOW_STREAM])
        w_traj, w_start, w_horizon = sample_window_set(rng, flights, n_steps, cfg["horizons"], cfg["n_windows"])
        max_h = int(cfg["max_horizon"])
        if not 1 <= max_h <= n_steps:
            raise ConfigError("max_horizon", f"must be in [1, {n_steps}], got {max_h}")
        c_traj, c_start = sample_windows(rng, flights, n_steps, max_h, cfg["n_windows"])
        n_cl = int(round(cfg["closed_loop_duration"] / dt))
        if not 1 <= n_cl <= n_steps:
            raise ConfigError("closed_loop_duration", f"must be in (0, {n_steps * dt:g}] s, "
                              f"got {cfg['closed_loop_duration']}")
        score_start = int(round(cfg["score_after"] / dt))
        if not 0 <= score_start < n_cl:
            raise ConfigError("score_after", f"must be in [0, {cfg['closed_loop_duration']}) s, "
                              f"got {cfg['score_after']}")
        hover = cfg["hover_recovery"]
        hover_steps = int(round(hover["duration"] / dt))
        if hover_steps < 1:
            raise ConfigError("hover_recovery.duration", f"must be >= dt = {dt:g} s, got {hover['duration']}")

    # Table II: NRMSE per group at each horizon.
    nrmse_rows, predictions = [], {}
    for h in cfg["horizons"]:
        sel = w_horizon == h
        x_pred, x_true = predict_windows(model["A"], model["B"], model["C"], lifting, x, u,
                                         w_traj[sel], w_start[sel], int(h))
        predictions[int(h)] = (x_pred, x_true, w_traj[sel], w_start[sel])
        for row in summarise(nrmse_by_group(x_pred, x_true)):
            paper_mean, paper_std = tables.PAPER_NRMSE[row["group"]]
            nrmse_rows.append({"group": row["group"], "mean": row["mean"], "std": row["std"],
                               "horizon": int(h), "paper_mean": paper_mean, "paper_std": paper_std})
    nrmse_cols = ["group", "mean", "std", "horizon", "paper_mean", "paper_std"]
    run.write_text("nrmse.csv", tables.to_csv(nrmse_rows, nrmse_cols))
    run.write_text("nrmse.md", tables.to_markdown(nrmse_rows, nrmse_cols))
    run.write_text("nrmse.tex", tables.to_latex(
        nrmse_rows, nrmse_cols, caption="Average NRMSE (%) of open-loop predictions, ours and the paper's"))
    run.save_npz("windows.npz", {"traj": w_traj, "start": w_start, "horizon": w_horizon,
                                 "split": cfg["split"]})

    # How far is the model useful: NRMSE against horizon.
    x_pred, x_true = predict_windows(model["A"], model["B"], model["C"], lifting, x, u, c_traj, c_start, max_h)
    curve = nrmse_by_horizon(x_pred, x_true)
    steps = np.arange(1, max_h + 1)
    run.save_figure(plots.plot_nrmse_horizon(
        steps, {g: (np.nanmean(c, axis=0), np.nanstd(c, axis=0)) for g, c in curve.items()}, dt,
        marks=tuple(int(h) for h in cfg["horizons"]), paper_mean=tables.PAPER_NRMSE[MEAN_ROW][0]),
        "figures/nrmse_horizon")
    run.save_npz("nrmse_horizon.npz", {"steps": steps, **{f"{g}_mean": np.nanmean(c, axis=0)
                                                           for g, c in curve.items()}})

    h_fig = max(predictions)
    x_pred, x_true, p_traj, p_start = predictions[h_fig]
    t_win = t[p_start[0] + 1: p_start[0] + 1 + h_fig]
    run.save_figure(plots.plot_state_grid(t_win, [
        ("true", x_true[0], STYLES["reference"]), ("Koopman prediction", x_pred[0], STYLES["koopman_lqr"])],
        title=f"{h_fig}-step open-loop prediction, flight {labels[p_traj[0]]}"), "figures/prediction")
    n_mcap = min(5, x_pred.shape[0])
    _prediction_mcap(run, t, x_pred[:n_mcap], x_true[:n_mcap], p_traj, p_start, labels)

    # Closed loop on the held-out references.
    reference = Reference(t[: n_cl + 1], *(traj_data[k][flights, : n_cl + 1]
                                           for k in ("x_ref", "acc_ref", "jerk_ref", "u_ref")))
    builders = controller_builders(section(run.cfg, "controller"),
                                   ControllerContext(params, dt, lifting, model, design))
    cl_labels = [str(labels[i]) for i in flights]
    x0 = perturb(reference.x[:, 0], _offsets(rng, len(flights), cfg["closed_loop_offset"]))
    flown, notes, cl_rows = {}, {}, []
    for name in builders:
        controller = builders[name]()
        flown[name], notes[name] = simulate_each(params, controller, reference, dt, x0=x0,
                                                 labels=cl_labels, progress=run.progress)
        if hasattr(controller, "stats"):  # the MPC's solve counts and fallbacks (no times)
            notes[f"{name}/stats"] = controller.stats.to_dict()
        n_diverged = sum(xu is None for xu in flown[name])
        for group, err in tracking_errors(flown[name], reference, score_start).items():
            cl_rows.append({"controller": name, "group": group, **err,
                            "n_flights": len(cl_labels), "n_diverged": n_diverged})
    cl_cols = ["controller", "group", "rms_mean", "rms_max", "n_flights", "n_diverged"]
    run.write_text("closed_loop.csv", tables.to_csv(cl_rows, cl_cols))
    run.write_text("closed_loop.md", tables.to_markdown(cl_rows, cl_cols))
    run.write_text("closed_loop_notes.json", json.dumps(notes, indent=2, sort_keys=True) + "\n")
    hover_rows = hover_recovery(
        params, {n: build() for n, build in builders.items()},
        perturb(hover_state(), _offsets(rng, hover["n_trials"], hover["offset"])),
        hover_steps, dt, hover["success_position"], np.radians(hover["success_attitude_deg"]), run.progress)
    hover_cols = ["controller", "n_trials", "n_success", "success_rate", "n_diverged",
                  "median_final_position_error", "max_final_position_error"]
    run.write_text("hover_recovery.csv", tables.to_csv(hover_rows, hover_cols))
    run.write_text("hover_recovery.md", tables.to_markdown(hover_rows, hover_cols))
    shown = [(name, flown[name][0][0], STYLES.get(name, {})) for name in builders if flown[name][0] is not None]
    run.save_figure(plots.plot_state_grid(reference.t, [("reference", reference.x[0], STYLES["reference"])] + shown,
                                          title=f"closed loop, held-out flight {cl_labels[0]}"),
                    "figures/closed_loop")
    run.save_figure(plots.plot_flight_3d([("reference", reference.x[0, :, 0:3], STYLES["reference"])]
                                         + [(n, xs[:, 0:3], s) for n, xs, s in shown],
                                         title=f"held-out flight {cl_labels[0]}"), "figures/flight_3d")
    _closed_loop_mcap(run, reference.t, flown, reference.x, cl_labels)
    run.write_text("report.md", _report(run, nrmse_rows, cl_rows, hover_rows, design, model), at_root=True)

    mean_150 = next(r["mean"] for r in nrmse_rows if r["group"] == MEAN_ROW)
    diverged = sum(r["n_diverged"] for r in cl_rows if r["group"] == "position")
    return (f"{len(w_traj)} windows, mean NRMSE {mean_150:.3f} % at H={cfg['horizons'][0]}; "
            f"closed loop {len(builders)} controllers x {len(cl_labels)} flights, {diverged} diverged")


main = hydra_entry(("evaluate",), {"evaluate": body}, {"evaluate": configure})

if __name__ == "__main__":
    main()
