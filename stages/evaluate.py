"""``evaluate``: open-loop NRMSE (Table II), NRMSE against horizon, closed-loop comparison, report.

Reads every upstream artifact; writes ``evaluate/`` (tables, ``windows.npz``, figures,
``prediction.mcap``, ``closed_loop.mcap``) and ``report.md`` at the root of ``artifacts_dir``.
"""

from __future__ import annotations

import json

import numpy as np
from omegaconf import DictConfig, OmegaConf

from pipeline import plots, recording, tables
from pipeline.controllers import CascadedPID
from pipeline.dynamics import hover_state
from pipeline.errors import ConfigError
from pipeline.evaluation import hover_recovery, tracking_errors
from pipeline.lqr_control import KoopmanLQR, LocalLQR, perturb, sample_offsets
from pipeline.metrics import MEAN_ROW, nrmse_by_group, nrmse_by_horizon, summarise
from pipeline.prediction import predict_windows, sample_window_set, sample_windows
from pipeline.simulation import simulate_each
from pipeline.trajectories import Reference
from stages._runner import RUNTIME_KEYS, StageRun, config_section, hydra_entry, section
from stages.design import MODEL_SCHEMA
from stages.identify import LIFTED_SCHEMA
from stages.lift import TRAJECTORIES_SCHEMA
from stages.simulate import vehicle_params

CONTROLLERS: tuple[str, ...] = ("koopman_lqr", "local_lqr", "pid")
#: Plot styles of the paper's comparison figure (reference red, PID blue, Koopman black).
STYLES = {
    "reference": {"color": "tab:red", "linestyle": "--"},
    "pid": {"color": "tab:blue"},
    "koopman_lqr": {"color": "black"},
    "local_lqr": {"color": "tab:green", "linestyle": "-."},
}
# Window starts use their own stream of the run's seed.
_WINDOW_STREAM = 5


def _offsets(rng: np.random.Generator, n: int, bounds: dict) -> np.ndarray:
    return sample_offsets(rng, n, bounds["position"], bounds["velocity"],
                          np.radians(bounds["attitude_deg"]), bounds["angular_velocity"])


def _prediction_mcap(run: StageRun, t: np.ndarray, x_pred: np.ndarray, x_true: np.ndarray,
                     traj: np.ndarray, start: np.ndarray, labels: np.ndarray) -> None:
    windows = recording.prediction_windows(t, x_true, x_pred, start, [str(labels[i]) for i in traj])
    run.write_mcap("prediction.mcap", windows.channels, windows.messages)


def _closed_loop_mcap(run: StageRun, t: np.ndarray, flown: dict, notes: dict, x_ref: np.ndarray,
                      labels: list[str]) -> None:
    """Reference, and each controller's states and motor commands, per held-out flight."""
    flights = recording.closed_loop(t, x_ref, labels, flown, notes)
    run.write_mcap("closed_loop.mcap", flights.channels, flights.messages)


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
            {k: v for k, v in section(run.cfg, "").items() if k not in RUNTIME_KEYS},
            indent=2, sort_keys=True), "```", "",
    ]
    return "\n".join(lines)


def configure(run_cfg: DictConfig) -> None:
    """Check the evaluate values that need no data (the rest is checked against the flights)."""
    cfg = section(run_cfg, "evaluate")
    with config_section("evaluate"):
        if cfg["split"] not in ("train", "test"):
            raise ConfigError("split", f"must be train or test, got {cfg['split']!r}")
        unknown = sorted(set(cfg["controllers"]) - set(CONTROLLERS))
        if unknown:
            raise ConfigError("controllers", f"unknown {unknown}; valid: {', '.join(CONTROLLERS)}")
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
        with config_section("pid"):
            # The control period is the flights' dt, known once they are read; any positive value
            # checks the gains.
            CascadedPID(vehicle_params(run_cfg), 1.0, **cfg["pid"]).validate()


def body(run: StageRun) -> str:
    configure(run.cfg)
    cfg = section(run.cfg, "evaluate")
    params = vehicle_params(run.cfg)
    traj_data, _ = run.load_npz("simulate/trajectories.npz", TRAJECTORIES_SCHEMA)
    run.load_npz("lift/lifted.npz", LIFTED_SCHEMA)  # validated: windows.npz refers to it
    model, _ = run.load_npz("identify/model.npz", MODEL_SCHEMA)
    design, _ = run.load_npz("design/lqr.npz", {"K_lifted": (4, "p"), "Q_physical": (12, 12), "R": (4, 4)})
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
        hover = cfg["hover_recovery"]
        hover_steps = int(round(hover["duration"] / dt))
        if hover_steps < 1:
            raise ConfigError("hover_recovery.duration", f"must be >= dt = {dt:g} s, got {hover['duration']}")
        pid = CascadedPID(params, dt, **cfg["pid"])
        with config_section("pid"):
            pid.validate()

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
    # Sweeps switch the figures off (evaluate.figures): drawing them is most of this stage's time.
    save_figure = run.save_figure if cfg["figures"] else lambda fig, rel_stem: None
    save_figure(plots.plot_nrmse_horizon(
        steps, {g: (np.nanmean(c, axis=0), np.nanstd(c, axis=0)) for g, c in curve.items()}, dt,
        marks=tuple(int(h) for h in cfg["horizons"]), paper_mean=tables.PAPER_NRMSE[MEAN_ROW][0]),
        "figures/nrmse_horizon")
    run.save_npz("nrmse_horizon.npz", {"steps": steps, **{f"{g}_mean": np.nanmean(c, axis=0)
                                                           for g, c in curve.items()}})

    h_fig = max(predictions)
    x_pred, x_true, p_traj, p_start = predictions[h_fig]
    t_win = t[p_start[0] + 1: p_start[0] + 1 + h_fig]
    save_figure(plots.plot_state_grid(t_win, [
        ("true", x_true[0], STYLES["reference"]), ("Koopman prediction", x_pred[0], STYLES["koopman_lqr"])],
        title=f"{h_fig}-step open-loop prediction, flight {labels[p_traj[0]]}"), "figures/prediction")
    n_mcap = min(5, x_pred.shape[0])
    if cfg["mcap"]:
        _prediction_mcap(run, t, x_pred[:n_mcap], x_true[:n_mcap], p_traj, p_start, labels)

    # Closed loop on the held-out references.
    reference = Reference(t[: n_cl + 1], *(traj_data[k][flights, : n_cl + 1]
                                           for k in ("x_ref", "acc_ref", "jerk_ref", "u_ref")))
    builders = {
        "koopman_lqr": lambda: KoopmanLQR(params, lifting, design["K_lifted"]),
        "local_lqr": lambda: LocalLQR(params, dt, design["Q_physical"], design["R"]),
        "pid": lambda: pid,
    }
    cl_labels = [str(labels[i]) for i in flights]
    x0 = perturb(reference.x[:, 0], _offsets(rng, len(flights), cfg["closed_loop_offset"]))
    flown, partial, notes, cl_rows = {}, {}, {}, []
    for name in cfg["controllers"]:
        partial[name], notes[name] = simulate_each(params, builders[name](), reference, dt, x0=x0,
                                                   labels=cl_labels, progress=run.progress, partial=True)
        flown[name] = [None if note else xu for xu, note in zip(partial[name], notes[name])]
        n_diverged = sum(xu is None for xu in flown[name])
        for group, err in tracking_errors(flown[name], reference).items():
            cl_rows.append({"controller": name, "group": group, **err,
                            "n_flights": len(cl_labels), "n_diverged": n_diverged})
    cl_cols = ["controller", "group", "rms_mean", "rms_max", "n_flights", "n_diverged"]
    run.write_text("closed_loop.csv", tables.to_csv(cl_rows, cl_cols))
    run.write_text("closed_loop.md", tables.to_markdown(cl_rows, cl_cols))
    run.write_text("closed_loop_notes.json", json.dumps(notes, indent=2, sort_keys=True) + "\n")
    hover_rows = hover_recovery(
        params, {n: builders[n]() for n in cfg["controllers"]},
        perturb(hover_state(), _offsets(rng, hover["n_trials"], hover["offset"])),
        hover_steps, dt, hover["success_position"], np.radians(hover["success_attitude_deg"]), run.progress)
    hover_cols = ["controller", "n_trials", "n_success", "success_rate", "n_diverged",
                  "median_final_position_error", "max_final_position_error"]
    run.write_text("hover_recovery.csv", tables.to_csv(hover_rows, hover_cols))
    run.write_text("hover_recovery.md", tables.to_markdown(hover_rows, hover_cols))
    shown = [(plots.diverged_label(name, notes[name][0], reference.t, len(partial[name][0][0])),
              partial[name][0][0], STYLES[name]) for name in cfg["controllers"]]
    save_figure(plots.plot_state_grid(reference.t, [("reference", reference.x[0], STYLES["reference"])] + shown,
                                          title=f"closed loop, held-out flight {cl_labels[0]}"),
                    "figures/closed_loop")
    save_figure(plots.plot_flight_3d([("reference", reference.x[0, :, 0:3], STYLES["reference"])]
                                         + [(n, xs[:, 0:3], s) for n, xs, s in shown],
                                         title=f"held-out flight {cl_labels[0]}"), "figures/flight_3d")
    if cfg["mcap"]:
        _closed_loop_mcap(run, reference.t, partial, notes, reference.x, cl_labels)
    run.write_text("report.md", _report(run, nrmse_rows, cl_rows, hover_rows, design, model), at_root=True)

    mean_150 = next(r["mean"] for r in nrmse_rows if r["group"] == MEAN_ROW)
    diverged = sum(r["n_diverged"] for r in cl_rows if r["group"] == "position")
    return (f"{len(w_traj)} windows, mean NRMSE {mean_150:.3f} % at H={cfg['horizons'][0]}; "
            f"closed loop {len(cfg['controllers'])} controllers x {len(cl_labels)} flights, {diverged} diverged")


main = hydra_entry(("evaluate",), {"evaluate": body}, {"evaluate": configure})

if __name__ == "__main__":
    main()
