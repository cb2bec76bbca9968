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
from pipeline.estimation import EstimatorContext, check_estimators, with_estimators
from pipeline.evaluation import EvaluationResult, EvaluationSettings, Flights, Offsets, evaluate, finite_windows
from pipeline.metrics import MEAN_ROW, error_by_group
from pipeline.model import KoopmanModel
from pipeline.simulation import DivergenceLimits
from pipeline.world import World
from pipeline.world_scenarios import ScenarioSettings, disturbances, wind_levels
from pipeline.trajectories import Reference, flight_cases
from pipeline.vehicle import vehicle_from_record
from stages._runner import RUNTIME_KEYS, StageRun, config_section, hydra_entry, section
from stages._settings import vehicle_params, world_of

#: Plot styles of the paper's comparison figure (reference red, PID blue, Koopman black).
STYLES = {
    "reference": {"color": "tab:red", "linestyle": "--"},
    "pid": {"color": "tab:blue"},
    "koopman_lqr": {"color": "black"},
    "local_lqr": {"color": "tab:green", "linestyle": "-."},
    "koopman_mpc": {"color": "tab:purple", "linestyle": ":"},
}
NRMSE_COLUMNS = ["horizon", "group", "mean", "std", "ci_low", "ci_high", "median", "blown_up", "paper_mean", "paper_std",
                 "rms_error", "signal_rms", "unit", "inflated", "n_flights", "n_windows"]
CLOSED_LOOP_COLUMNS = ["controller", "group", "rms_mean", "ci_low", "ci_high", "rms_max", "unit", "n_flights",
                       "n_diverged"]
#: The evaluate stage's figures (evaluate/figures/<name>.{png,pdf}), in the report's order.
FIGURES = ["nrmse_horizon", "prediction", "prediction_error", "closed_loop", "closed_loop_error", "flight_3d"]
HOVER_COLUMNS = ["controller", "n_trials", "n_success", "success_rate", "n_diverged",
                 "median_final_position_error", "max_final_position_error"]
WIND_COLUMNS = ["controller", "wind_force", "wind_speed", "n_trials", "n_diverged", "position_rms",
                "position_rms_ci_low", "position_rms_ci_high", "steady_offset", "steady_offset_ci_low",
                "steady_offset_ci_high", "steady_offset_max"]
DISTURBANCE_COLUMNS = ["controller", "event", "n_trials", "n_diverged", "n_recovered", "max_error_after",
                       "max_error_after_ci_low", "max_error_after_ci_high", "recovery_time"]


def _prediction_mcap(run: StageRun, t: np.ndarray, x_pred: np.ndarray, x_true: np.ndarray,
                     traj: np.ndarray, start: np.ndarray, labels: np.ndarray) -> None:
    every = recording.record_every(run.cfg.evaluate.mcap_period, float(t[1] - t[0]))
    windows = recording.prediction_windows(t, x_true, x_pred, start, [str(labels[i]) for i in traj], every=every)
    run.write_mcap("prediction.mcap", windows.channels, windows.messages)


def _closed_loop_mcap(run: StageRun, t: np.ndarray, flown: dict, notes: dict, x_ref: np.ndarray,
                      labels: list[str]) -> None:
    """Reference, and each controller's states and motor commands, per held-out flight."""
    every = recording.record_every(run.cfg.evaluate.mcap_period, float(t[1] - t[0]))
    flights = recording.closed_loop(t, x_ref, labels, flown, notes, every=every)
    run.write_mcap("closed_loop.mcap", flights.channels, flights.messages)


def _write_mcaps(run: StageRun, result: EvaluationResult, flights: Flights, cfg: dict) -> None:
    """``prediction.mcap`` (the first windows of the figure's horizon) and ``closed_loop.mcap``
    (the flights of :func:`_mcap_subset`, every controller)."""
    x_pred, x_true, p_traj, p_start = result.predictions[min(result.predictions)]
    # MCAP holds finite numbers only: blown-up windows (scored +inf) are left out of the recording.
    shown = finite_windows(x_pred)[:5]
    _prediction_mcap(run, flights.t, x_pred[shown], x_true[shown], p_traj[shown], p_start[shown],
                     np.array(flights.labels))
    keep = _mcap_subset(np.array(flights.family), int(cfg["mcap_flights"]))
    reference, partial = result.closed_loop_reference, result.partial
    _closed_loop_mcap(run, reference.t, {name: [f[i] for i in keep] for name, f in partial.items()},
                      {name: [n[i] for i in keep] for name, n in result.notes.items()},
                      reference.x[keep], [flights.labels[i] for i in keep])


def _closed_loop_figures(run: StageRun, result: EvaluationResult, k: int, label: str) -> None:
    """Held-out flight ``k`` flown by every controller (the state grid and the 3D path; a diverged
    flight drawn up to its divergence, and said so in the legend), and every controller's
    tracking error against time over all held-out flights, on log axes."""
    reference, partial = result.closed_loop_reference, result.partial
    shown = [(plots.diverged_label(name, result.notes[name][k], reference.t, len(partial[name][k][0])),
              partial[name][k][0], STYLES.get(name, {})) for name in partial]
    run.save_figure(plots.plot_state_grid(
        reference.t, [("reference", reference.x[k], STYLES["reference"])] + shown,
        title=f"closed loop, held-out flight {label} (the paper's Fig. 3: reference red, PID blue, Koopman black)"),
        "figures/closed_loop")
    run.save_figure(plots.plot_flight_3d([("reference", reference.x[k, :, 0:3], STYLES["reference"])]
                                         + [(n, xs[:, 0:3], s) for n, xs, s in shown],
                                         title=f"held-out flight {label} (the paper's Fig. 3, in 3D)"), "figures/flight_3d")
    n_steps = reference.x.shape[1]
    errors = []
    for name, per_flight in partial.items():
        padded = {g: np.full((len(per_flight), n_steps), np.nan) for g in plots.GROUP_UNITS}
        for i, (xs, _) in enumerate(per_flight):
            for g, e in error_by_group(xs, reference.x[i, : len(xs)]).items():
                padded[g][i, : len(xs)] = e
        errors.append((name, padded, STYLES.get(name, {})))
    run.save_figure(plots.plot_errors(
        reference.t, errors, title=f"closed-loop tracking error on the {reference.x.shape[0]} held-out flights "
        "(the paper's Fig. 3 and Table II as errors; RMS over each group's 3 components)"), "figures/closed_loop_error")


def _world_lines(world: World) -> list[str]:
    """The report's world: what the vehicle flew in and which state is which."""
    if world.ideal:
        return [f"World: `{world.name}` (the rigid body alone; the controllers and the records see the true "
                "state; docs/world.md).", ""]
    return [f"World: `{world.name}` (docs/world.md): the controllers saw the measured state; the training "
            "records are measured (`simulate/trajectories.npz` `x`, MCAP `/flight/<label>/measured`), "
            "the truth is `x_true` (MCAP `/flight/<label>/state`); predictions start from and are scored "
            "against the true state.", ""]


def _scenario_lines(scenarios: dict[str, list[dict]]) -> list[str]:
    """The hover scenarios of a non-ideal world (none in the ideal one)."""
    if not scenarios:
        return []
    return ["## Hover against mean wind (force at hover; position RMS after `score_after`, steady offset "
            "over the last `steady_window`)", "", tables.to_markdown(scenarios["wind"], WIND_COLUMNS),
            "## Hover through a payload step and a motor fault", "",
            tables.to_markdown(scenarios["disturbances"], DISTURBANCE_COLUMNS)]


def _report(run: StageRun, result: EvaluationResult, design: dict, model: dict, world: World,
            scenarios: dict[str, list[dict]]) -> str:
    prov = run.provenance
    figures = FIGURES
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
        f"(docs/stages/identify.md).", "",
        *_world_lines(world),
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
        *_scenario_lines(scenarios),
        "## Figures", "",
        "![spectrum](design/figures/spectrum.png)", "",
        *(["![spectrum of the predictor](design/figures/spectrum_predictor.png)", ""]
          if model["predictor_A"].shape != model["A"].shape else []),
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
        try:
            recording.record_every(cfg["mcap_period"], 1.0)
        except ValueError as exc:
            raise ConfigError("mcap_period", str(exc)) from None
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
    check_estimators(section(run_cfg, "estimator"), section(run_cfg, "controller"))
    with config_section("divergence"):
        DivergenceLimits.from_config(section(run_cfg, "divergence"))
    world_of(run_cfg)
    with config_section("evaluate.world_scenarios"):
        ScenarioSettings.from_config(cfg["world_scenarios"])
    # The flights evaluate flies must exist (else every stage before it would run for nothing).
    sim, split = section(run_cfg, "simulate"), str(run_cfg.evaluate.split)
    spec = sim[split]
    with config_section(f"simulate.{split}"):
        cases = flight_cases(sim["families"], spec["families"], spec["yaw_modes"], spec["n_per_case"],
                             spec["counts"])
    if sum(c.n for c in cases) < 1:
        raise ConfigError(f"simulate.{split}.n_per_case", f"no {split} flights to evaluate on "
                                                          f"(evaluate.split={split}); must give at least one")


def _recording(builders: dict) -> tuple[dict, dict[str, list]]:
    """The builders, each also keeping every controller it builds (to read their stats after)."""
    built: dict[str, list] = {name: [] for name in builders}

    def keep(name: str, build):
        def make():
            built[name].append(build())
            return built[name][-1]
        return make

    return {name: keep(name, build) for name, build in builders.items()}, built


def _figure_flight(label: str | None, labels: list[str]) -> int:
    """Index of the held-out flight the figures show: ``label``, or the first one if ``None``."""
    if label is None:
        return 0
    if label not in labels:
        with config_section("evaluate"):
            raise ConfigError("figure_flight", f"no held-out flight {label!r} (e.g. {labels[0]!r})")
    return labels.index(label)


def _mcap_subset(family: np.ndarray, n: int) -> list[int]:
    """Up to ``n`` flight indices: the first of each family, then the next of each, in order."""
    order = sorted(range(len(family)), key=lambda i: (int(np.sum(family[:i] == family[i])), i))
    return sorted(order[:n])


def body(run: StageRun) -> str:
    configure(run.cfg)
    cfg = section(run.cfg, "evaluate")
    traj_data, _ = run.load_npz("simulate/trajectories.npz")
    # The vehicle that flew the flights (their record), never the vehicle config: the closed loops
    # fly it in the simulator.
    params = vehicle_from_record(json.loads(str(traj_data["params"])), str(run.inputs["simulate/trajectories.npz"]),
                                 need="closed-loop scoring")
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
        # Predictions start from, and are scored against, the true state (``x_true``, written
        # where the world's sensors are not perfect; else ``x`` is the truth).
        flights = Flights(
            t=traj_data["t"], x=traj_data.get("x_true", traj_data["x"])[sel], u=traj_data["u"][sel],
            reference=Reference(traj_data["t"], *(traj_data[k][sel] for k in ("x_ref", "acc_ref", "jerk_ref", "u_ref"))),
            labels=[str(s) for s in labels[sel]], family=[str(s) for s in family[sel]],
            yaw_mode=[str(s) for s in yaw_mode[sel]],
        )
        ctx = ControllerContext(params, dt, lifting, model, design)
        train = traj_data["split"] == "train"
        builders, built = _recording(with_estimators(
            controller_builders(section(run.cfg, "controller"), ctx), section(run.cfg, "controller"),
            section(run.cfg, "estimator"), EstimatorContext(ctx, (traj_data["x"][train], traj_data["u"][train]),
                                                            run.cfg.simulate.record_input == "rotor")))
        pred = koopman.predictor
        world = world_of(run.cfg)
        limits = DivergenceLimits.from_config(section(run.cfg, "divergence"))
        result = evaluate(pred.A, pred.B, pred.C, pred.lifting, flights, params, dt,
                          EvaluationSettings.from_config(cfg, koopman.relift_steps), builders, int(run.cfg.seed),
                          run.progress, koopman.bilinear, limits, world)
        scenarios = {}
        if not world.ideal:
            with config_section("world_scenarios"):
                scenario = ScenarioSettings.from_config(cfg["world_scenarios"])
            # Own seed stream (the evaluation's are [seed, 5, 0..5]).
            args = (params, builders, world, dt, scenario, (int(run.cfg.seed), 5, 6), limits,
                    int(cfg["n_bootstrap"]), float(cfg["confidence"]))
            scenarios = {"wind": wind_levels(*args), "disturbances": disturbances(*args)}

    shown = _figure_flight(cfg["figure_flight"], flights.labels) if cfg["figures"] else 0
    if cfg["mcap"]:
        # Encoding the recordings is pure Python: a child process writes them while this one
        # writes the tables and figures.
        run.write_aside(["prediction.mcap", "closed_loop.mcap"], lambda: _write_mcaps(run, result, flights, cfg))
    if cfg["figures"]:
        # And another draws the closed-loop figures while this one draws the open-loop ones.
        plots.preload()
        run.write_aside([f"figures/{name}.{ext}" for name in ("closed_loop", "closed_loop_error", "flight_3d")
                         for ext in ("png", "pdf")],
                        lambda: _closed_loop_figures(run, result, shown, flights.labels[shown]))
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
    with np.errstate(invalid="ignore"):  # a blown-up window's +inf: the std of inf is NaN, not a fault
        spread = {g: (np.nanmean(c, axis=0), np.nanstd(c, axis=0)) for g, c in curve.items()}
    save_figure(plots.plot_nrmse_horizon(
        result.curve_steps, spread, dt,
        marks=tuple(int(h) for h in cfg["horizons"]), paper_mean=tables.PAPER_NRMSE[MEAN_ROW][0],
        title="open-loop NRMSE against horizon on held-out flights (the paper's Table II, at every horizon)"),
        "figures/nrmse_horizon")
    run.save_npz("nrmse_horizon.npz", {"steps": result.curve_steps,
                                       **{f"{g}_mean": np.nanmean(c, axis=0) for g, c in curve.items()}})

    h_fig = min(result.predictions)
    x_pred, x_true, p_traj, p_start = result.predictions[h_fig]
    t = flights.t
    finite = finite_windows(x_pred)  # a blown-up window is scored, not drawn
    of_shown = finite[p_traj[finite] == shown]
    w = int(of_shown[0]) if of_shown.size else int(next(iter(finite), 0))
    t_win = t[p_start[w] + 1: p_start[w] + 1 + h_fig]
    save_figure(plots.plot_state_grid(t_win, [
        ("true", x_true[w], STYLES["reference"]), ("Koopman prediction", x_pred[w], STYLES["koopman_lqr"])],
        title=f"{h_fig}-step open-loop prediction, flight {flights.labels[p_traj[w]]} "
              "(the paper's Fig. 3 layout; Table II scores these windows)"), "figures/prediction")
    h_long = max(result.predictions)
    x_pred, x_true, _, _ = result.predictions[h_long]
    finite = finite_windows(x_pred)
    with np.errstate(over="ignore", invalid="ignore"):  # a finite window blown up past float range: +inf, as _scores
        long_errors = error_by_group(x_pred[finite], x_true[finite])
    save_figure(plots.plot_errors(
        np.arange(1, h_long + 1) * dt,
        [("Koopman prediction", long_errors, STYLES["koopman_lqr"])],
        title=f"open-loop prediction error, {finite.size} finite windows of {h_long} steps on held-out flights "
              "(the paper's Table II as errors; RMS over each group's 3 components)",
        xlabel="time since the window's start (s)"), "figures/prediction_error")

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
    for name, rows in scenarios.items():
        columns = WIND_COLUMNS if name == "wind" else DISTURBANCE_COLUMNS
        stem = "wind_levels" if name == "wind" else "disturbances"
        run.write_text(f"{stem}.csv", tables.to_csv(rows, columns))
        run.write_text(f"{stem}.md", tables.to_markdown(rows, columns))
    run.write_text("report.md", _report(run, result, design, model, world, scenarios), at_root=True)

    mean_row = next(r for r in result.nrmse_rows if r["group"] == MEAN_ROW)
    diverged = sum(r["n_diverged"] for r in result.closed_loop_rows if r["group"] == "position")
    blown = (f" ({100 * mean_row['blown_up']:.0f} % of windows blown up, median {mean_row['median']:.3f} %)"
             if mean_row["blown_up"] else "")
    return (f"{len(result.windows['traj'])} windows on {sel.size} flights, mean NRMSE {mean_row['mean']:.3f} % at "
            f"H={cfg['horizons'][0]}{blown}; closed loop {len(result.partial)} controllers x {sel.size} flights, {diverged} diverged")


main = hydra_entry(("evaluate",), {"evaluate": body}, {"evaluate": configure})

if __name__ == "__main__":
    main()
