"""``evaluate``: open-loop NRMSE (Table II), NRMSE against horizon, closed-loop comparison, report.

Reads every upstream artifact, runs :func:`pipeline.evaluation.evaluate` on the held-out flights
with the configured controllers, and writes ``evaluate/`` (tables overall, per family and per
heading mode, ``windows.npz``, figures, ``prediction.mcap``, ``closed_loop.mcap``) and
``report.md`` at the root of ``artifacts_dir``.
"""

from __future__ import annotations

import json

import numpy as np
from omegaconf import DictConfig, OmegaConf

from pipeline import plots, recording, tables
from pipeline.controller_registry import ControllerContext, check_controllers, controller_builders
from pipeline.errors import ConfigError
from pipeline.evaluation import EvaluationResult, EvaluationSettings, Flights, evaluate
from pipeline.metrics import MEAN_ROW
from pipeline.model import KoopmanModel
from pipeline.simulation import DivergenceLimits
from pipeline.trajectories import Reference
from stages._runner import RUNTIME_KEYS, StageRun, config_section, hydra_entry, section
from stages._settings import vehicle_params

#: Plot styles of the paper's comparison figure (reference red, PID blue, Koopman black).
STYLES = {
    "reference": {"color": "tab:red", "linestyle": "--"},
    "pid": {"color": "tab:blue"},
    "koopman_lqr": {"color": "black"},
    "local_lqr": {"color": "tab:green", "linestyle": "-."},
    "koopman_mpc": {"color": "tab:purple", "linestyle": ":"},
}
NRMSE_COLUMNS = ["horizon", "group", "mean", "std", "ci_low", "ci_high", "paper_mean", "paper_std",
                 "rms_error", "signal_rms", "unit", "inflated", "n_flights", "n_windows"]
CLOSED_LOOP_COLUMNS = ["controller", "group", "rms_mean", "ci_low", "ci_high", "rms_max", "unit", "n_flights",
                       "n_diverged"]
HOVER_COLUMNS = ["controller", "n_trials", "n_success", "success_rate", "n_diverged",
                 "median_final_position_error", "max_final_position_error"]


def _prediction_mcap(run: StageRun, t: np.ndarray, x_pred: np.ndarray, x_true: np.ndarray,
                     traj: np.ndarray, start: np.ndarray, labels: np.ndarray) -> None:
    windows = recording.prediction_windows(t, x_true, x_pred, start, [str(labels[i]) for i in traj])
    run.write_mcap("prediction.mcap", windows.channels, windows.messages)


def _closed_loop_mcap(run: StageRun, t: np.ndarray, flown: dict, notes: dict, x_ref: np.ndarray,
                      labels: list[str]) -> None:
    """Reference, and each controller's states and motor commands, per held-out flight."""
    flights = recording.closed_loop(t, x_ref, labels, flown, notes)
    run.write_mcap("closed_loop.mcap", flights.channels, flights.messages)


def _write_mcaps(run: StageRun, result: EvaluationResult, flights: Flights, cfg: dict) -> None:
    """``prediction.mcap`` (the first windows of the figure's horizon) and ``closed_loop.mcap``
    (the flights of :func:`_mcap_subset`, every controller)."""
    x_pred, x_true, p_traj, p_start = result.predictions[min(result.predictions)]
    n_mcap = min(5, x_pred.shape[0])
    _prediction_mcap(run, flights.t, x_pred[:n_mcap], x_true[:n_mcap], p_traj, p_start, np.array(flights.labels))
    keep = _mcap_subset(np.array(flights.family), int(cfg["mcap_flights"]))
    reference, partial = result.closed_loop_reference, result.partial
    _closed_loop_mcap(run, reference.t, {name: [f[i] for i in keep] for name, f in partial.items()},
                      {name: [n[i] for i in keep] for name, n in result.notes.items()},
                      reference.x[keep], [flights.labels[i] for i in keep])


def _closed_loop_figures(run: StageRun, result: EvaluationResult, label: str) -> None:
    """The first held-out flight flown by every controller: the state grid and the 3D path (a
    diverged flight drawn up to its divergence, and said so in the legend)."""
    reference, partial = result.closed_loop_reference, result.partial
    shown = [(plots.diverged_label(name, result.notes[name][0], reference.t, len(partial[name][0][0])),
              partial[name][0][0], STYLES.get(name, {})) for name in partial]
    run.save_figure(plots.plot_state_grid(reference.t, [("reference", reference.x[0], STYLES["reference"])] + shown,
                                          title=f"closed loop, held-out flight {label}"), "figures/closed_loop")
    run.save_figure(plots.plot_flight_3d([("reference", reference.x[0, :, 0:3], STYLES["reference"])]
                                         + [(n, xs[:, 0:3], s) for n, xs, s in shown],
                                         title=f"held-out flight {label}"), "figures/flight_3d")


def _report(run: StageRun, result: EvaluationResult, design: dict, model: dict) -> str:
    prov = run.provenance
    figures = ["nrmse_horizon", "prediction", "closed_loop", "flight_3d"]
    inflated = [f"{scope} {r[scope]}: {r['group']} (H={r['horizon']})" for scope, rows in result.scoped_rows.items()
                for r in rows if r["inflated"] and r["group"] != MEAN_ROW]
    lines = [
        f"# koopman-quad report: experiment `{run.cfg.experiment}`", "",
        f"Code: commit `{prov['code'].get('commit')}` (dirty: {prov['code'].get('dirty')}), "
        f"sources `{prov['code']['source_hash'][:12]}`; seed {run.cfg.seed}.", "",
        f"Model: method `{model['method']}`, p = {model['A'].shape[0]}, spectral radius of A "
        f"{design['spectral_radius_open']:.6f}, of A - BK {design['spectral_radius_closed']:.6f} "
        f"(DARE residual {design['dare_residual']:.2e}); open-loop prediction by "
        f"p = {model['predictor_A'].shape[0]} with {np.asarray(model['bilinear']).size} bilinear coordinates "
        f"(README, \"Bilinear input terms\").", "",
        "## Open-loop prediction NRMSE (%) on held-out flights (paper Table II beside ours)", "",
        f"Mean ± std over windows, 95 % bootstrap CI of the mean (flights resampled), absolute RMS error "
        f"and RMS of the true signal in the group's unit; `inflated` marks rows whose true signal is "
        f"below `evaluate.small_signal` (a small denominator inflates the NRMSE).", "",
        tables.to_markdown(result.nrmse_rows, NRMSE_COLUMNS),
        "### Per family", "", tables.to_markdown(result.scoped_rows["family"], ["family"] + NRMSE_COLUMNS),
        "### Per heading mode", "", tables.to_markdown(result.scoped_rows["yaw_mode"], ["yaw_mode"] + NRMSE_COLUMNS),
        "### Per family and heading mode", "", tables.to_markdown(result.scoped_rows["case"], ["case"] + NRMSE_COLUMNS),
        "Rows inflated by a small denominator: " + ("; ".join(inflated) if inflated else "none") + ".", "",
        "## Closed-loop tracking RMS error per state group (m, m/s, rad, rad/s)", "",
        tables.to_markdown(result.closed_loop_rows, CLOSED_LOOP_COLUMNS),
        "### Per family", "",
        tables.to_markdown(result.closed_loop_scoped_rows["family"], ["family"] + CLOSED_LOOP_COLUMNS),
        "### Per heading mode", "",
        tables.to_markdown(result.closed_loop_scoped_rows["yaw_mode"], ["yaw_mode"] + CLOSED_LOOP_COLUMNS),
        "## Hover recovery from random offsets (random heading)", "",
        tables.to_markdown(result.hover_rows, HOVER_COLUMNS),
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
        for key in ("windows_per_flight", "max_horizon", "n_bootstrap", "mcap_flights"):
            if cfg[key] < (0 if key == "mcap_flights" else 1):
                raise ConfigError(key, f"must be >= {0 if key == 'mcap_flights' else 1}, got {cfg[key]}")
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
        # Bootstrap level and group names; the flights' length is checked once they are read.
        EvaluationSettings.from_config(cfg).validate(10**12, 1e-6)
    check_controllers(section(run_cfg, "controller"), vehicle_params(run_cfg))
    with config_section("divergence"):
        DivergenceLimits.from_config(section(run_cfg, "divergence"))


def _recording(builders: dict) -> tuple[dict, dict[str, list]]:
    """The builders, each also keeping every controller it builds (to read their stats after)."""
    built: dict[str, list] = {name: [] for name in builders}

    def keep(name: str, build):
        def make():
            built[name].append(build())
            return built[name][-1]
        return make

    return {name: keep(name, build) for name, build in builders.items()}, built


def _mcap_subset(family: np.ndarray, n: int) -> list[int]:
    """Up to ``n`` flight indices: the first of each family, then the next of each, in order."""
    order = sorted(range(len(family)), key=lambda i: (int(np.sum(family[:i] == family[i])), i))
    return sorted(order[:n])


def body(run: StageRun) -> str:
    configure(run.cfg)
    cfg = section(run.cfg, "evaluate")
    params = vehicle_params(run.cfg)
    traj_data, _ = run.load_npz("simulate/trajectories.npz")
    run.load_npz("lift/lifted.npz")  # validated: windows.npz refers to it
    model, _ = run.load_npz("identify/model.npz")
    design, _ = run.load_npz("design/lqr.npz")
    koopman = KoopmanModel.from_arrays(model, str(run.inputs["identify/model.npz"]))
    lifting = koopman.control.lifting
    dt = float(json.loads(str(traj_data["params"]))["dt"])
    labels = traj_data["labels"]
    n_flights = labels.shape[0]
    # Files written before the envelope's families carry no family / heading columns.
    family = traj_data.get("family", np.full(n_flights, "helix"))
    yaw_mode = traj_data.get("yaw_mode", np.full(n_flights, "zero"))
    with config_section("evaluate"):
        sel = np.flatnonzero(traj_data["split"] == cfg["split"])
        if sel.size == 0:
            raise ConfigError("split", f"no {cfg['split']} flights in simulate/trajectories.npz")
        flights = Flights(
            t=traj_data["t"], x=traj_data["x"][sel], u=traj_data["u"][sel],
            reference=Reference(traj_data["t"], *(traj_data[k][sel] for k in ("x_ref", "acc_ref", "jerk_ref", "u_ref"))),
            labels=[str(s) for s in labels[sel]], family=[str(s) for s in family[sel]],
            yaw_mode=[str(s) for s in yaw_mode[sel]],
        )
        builders, built = _recording(controller_builders(section(run.cfg, "controller"),
                                                         ControllerContext(params, dt, lifting, model, design)))
        pred = koopman.predictor
        result = evaluate(pred.A, pred.B, pred.C, pred.lifting, flights, params, dt,
                          EvaluationSettings.from_config(cfg, koopman.relift_steps), builders, int(run.cfg.seed), run.progress,
                          koopman.bilinear, DivergenceLimits.from_config(section(run.cfg, "divergence")))

    if cfg["mcap"]:
        # Encoding the recordings is pure Python: a child process writes them while this one
        # writes the tables and figures.
        run.write_aside(["prediction.mcap", "closed_loop.mcap"], lambda: _write_mcaps(run, result, flights, cfg))
    if cfg["figures"]:
        # And another draws the closed-loop figures while this one draws the open-loop ones.
        plots.preload()
        run.write_aside([f"figures/{name}.{ext}" for name in ("closed_loop", "flight_3d") for ext in ("png", "pdf")],
                        lambda: _closed_loop_figures(run, result, flights.labels[0]))
    run.write_text("nrmse.csv", tables.to_csv(result.nrmse_rows, NRMSE_COLUMNS))
    run.write_text("nrmse.md", tables.to_markdown(result.nrmse_rows, NRMSE_COLUMNS))
    run.write_text("nrmse.tex", tables.to_latex(
        result.nrmse_rows, NRMSE_COLUMNS, caption="Average NRMSE (%) of open-loop predictions, ours and the paper's"))
    for scope, rows in result.scoped_rows.items():
        run.write_text(f"nrmse_by_{scope}.csv", tables.to_csv(rows, [scope] + NRMSE_COLUMNS))
        run.write_text(f"nrmse_by_{scope}.md", tables.to_markdown(rows, [scope] + NRMSE_COLUMNS))
    run.save_npz("windows.npz", {**result.windows, "split": cfg["split"], "flights": sel,
                                 "relift_steps": np.int64(koopman.relift_steps or 0)})

    curve = result.curve
    # Sweeps switch the figures off (evaluate.figures): drawing them is most of this stage's time.
    save_figure = run.save_figure if cfg["figures"] else lambda fig, rel_stem: None
    save_figure(plots.plot_nrmse_horizon(
        result.curve_steps, {g: (np.nanmean(c, axis=0), np.nanstd(c, axis=0)) for g, c in curve.items()}, dt,
        marks=tuple(int(h) for h in cfg["horizons"]), paper_mean=tables.PAPER_NRMSE[MEAN_ROW][0]),
        "figures/nrmse_horizon")
    run.save_npz("nrmse_horizon.npz", {"steps": result.curve_steps,
                                       **{f"{g}_mean": np.nanmean(c, axis=0) for g, c in curve.items()}})

    h_fig = min(result.predictions)
    x_pred, x_true, p_traj, p_start = result.predictions[h_fig]
    t = flights.t
    t_win = t[p_start[0] + 1: p_start[0] + 1 + h_fig]
    save_figure(plots.plot_state_grid(t_win, [
        ("true", x_true[0], STYLES["reference"]), ("Koopman prediction", x_pred[0], STYLES["koopman_lqr"])],
        title=f"{h_fig}-step open-loop prediction, flight {flights.labels[p_traj[0]]}"), "figures/prediction")

    notes = {name: dict(zip(flights.labels, n)) for name, n in result.notes.items()}
    run.write_text("closed_loop.csv", tables.to_csv(result.closed_loop_rows, CLOSED_LOOP_COLUMNS))
    run.write_text("closed_loop.md", tables.to_markdown(result.closed_loop_rows, CLOSED_LOOP_COLUMNS))
    for scope, rows in result.closed_loop_scoped_rows.items():
        run.write_text(f"closed_loop_by_{scope}.csv", tables.to_csv(rows, [scope] + CLOSED_LOOP_COLUMNS))
    run.write_text("closed_loop_notes.json", json.dumps(
        {name: {k: v for k, v in n.items() if v} for name, n in notes.items()}, indent=2, sort_keys=True) + "\n")
    # The MPC's solve counts and fallbacks (no times): closed loop, then hover recovery.
    run.write_text("controller_stats.json", json.dumps(
        {name: [c.stats.to_dict() for c in made if hasattr(c, "stats")] for name, made in built.items()
         if any(hasattr(c, "stats") for c in made)}, indent=2, sort_keys=True) + "\n")
    run.write_text("hover_recovery.csv", tables.to_csv(result.hover_rows, HOVER_COLUMNS))
    run.write_text("hover_recovery.md", tables.to_markdown(result.hover_rows, HOVER_COLUMNS))
    run.write_text("report.md", _report(run, result, design, model), at_root=True)

    mean_h = next(r["mean"] for r in result.nrmse_rows if r["group"] == MEAN_ROW)
    diverged = sum(r["n_diverged"] for r in result.closed_loop_rows if r["group"] == "position")
    return (f"{len(result.windows['traj'])} windows on {sel.size} flights, mean NRMSE {mean_h:.3f} % at "
            f"H={cfg['horizons'][0]}; closed loop {len(result.partial)} controllers x {sel.size} flights, {diverged} diverged")


main = hydra_entry(("evaluate",), {"evaluate": body}, {"evaluate": configure})

if __name__ == "__main__":
    main()
