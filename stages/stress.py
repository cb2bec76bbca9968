"""``stress``: the controllers where the motor limits bind (very fast flights, large-offset hover
recovery), on a true vehicle heavier and slower to turn than the nominal one, and on a vehicle
that changes in flight (frozen model, offset-free and online controller side by side).

Reads ``simulate/trajectories.npz`` (the sample period; the training records for the
estimators), ``identify/model.npz`` and ``design/lqr.npz``; writes ``stress/fast.{csv,md}``,
``stress/hover.{csv,md}``, ``stress/mismatch_flights.{csv,md}``, ``stress/mismatch_hover.{csv,md}``,
``stress/online.{csv,md}`` and ``stress/online.mcap`` (docs/online.md), ``stress/stats.json``
(the MPC's solve counts and fallbacks, the online controller's updates and swaps) and
``stress/notes.json`` (the divergence message of each flight that diverged). Run after the five
stages: ``python -m stages.stress`` or ``make stress``.
"""

from __future__ import annotations

import json

import numpy as np
from omegaconf import DictConfig

from pipeline import recording, tables
from pipeline.artifacts import McapChannel, seconds_to_ns
from pipeline.controller_registry import ControllerContext, check_controllers, controller_builders
from pipeline.dynamics import QuadrotorParams
from pipeline.errors import ConfigError
from pipeline.estimation import EstimatorContext, check_estimators, with_estimators
from pipeline.lqr_control import sample_offsets
from pipeline.simulation import DivergenceLimits
from pipeline.stress import StressSettings, fly_online, held_errors, mismatched, online_scenarios, stress_test
from pipeline.trajectories import sample_references
from stages._runner import StageRun, config_section, hydra_entry, section
from stages._settings import vehicle_params, world_of

FAST_COLUMNS = ["controller", "group", "rms_mean", "rms_max", "n_flights", "n_diverged", "saturated_share"]
HOVER_COLUMNS = ["controller", "n_trials", "n_success", "success_rate", "n_diverged",
                 "median_final_position_error", "max_final_position_error", "saturated_share"]
ONLINE_COLUMNS = ["scenario", "controller", "n_flights", "n_diverged", "recovery_time_s", "n_recovered",
                  "pos_rms_before", "pos_rms_after", "pos_rms_after_ci_low", "pos_rms_after_ci_high",
                  "one_step_error_before", "one_step_error_after", "frozen_one_step_error_after", "one_step_recovery_s"]
# Fast flights and hover offsets draw from their own streams of the run's seed, and so do the
# mismatch scenario's and the online scenarios'.
_FAST_STREAM, _HOVER_STREAM = 11, 12
_MISMATCH_FLIGHT_STREAM, _MISMATCH_HOVER_STREAM = 13, 14
_ONLINE_STREAM = 15
#: Fields of the online model's MCAP channel (pipeline.online.OnlineKoopmanLQR.trace).
_MODEL_FIELDS = ("change", "error", "error_frozen", "radius")
#: The online controller's model trace on ``.../model`` (docs/online.md).
OnlineModel = recording.numbers_message("koopman_quad.OnlineModel", _MODEL_FIELDS)


def _offsets(rng: np.random.Generator, n: int, bounds: dict) -> np.ndarray:
    return sample_offsets(rng, n, bounds["position"], bounds["velocity"], np.radians(bounds["attitude_deg"]),
                          bounds["angular_velocity"])


# (scenario, its flights' and hover trials' config keys, output file names, seed streams)
_SCENARIOS = (
    ("nominal", ("fast",), ("hover",), ("fast", "hover"), (_FAST_STREAM, _HOVER_STREAM)),
    ("mismatch", ("mismatch", "flights"), ("mismatch", "hover"), ("mismatch_flights", "mismatch_hover"),
     (_MISMATCH_FLIGHT_STREAM, _MISMATCH_HOVER_STREAM)),
)


def _block(cfg: dict, keys: tuple[str, ...]) -> dict:
    for key in keys:
        cfg = cfg[key]
    return cfg


def _settings(flights: dict, hover: dict) -> StressSettings:
    return StressSettings(score_after=float(flights["score_after"]), hover_trials=int(hover["n_trials"]),
                          hover_duration=float(hover["duration"]),
                          success_position=float(hover["success_position"]),
                          success_attitude=float(np.radians(hover["success_attitude_deg"])))


def _plant(cfg: dict, scenario: str, params: QuadrotorParams) -> QuadrotorParams:
    """The vehicle a scenario flies (the controllers keep ``params``)."""
    if scenario == "nominal":
        return params
    mismatch = cfg["mismatch"]
    return mismatched(params, mismatch["mass_scale"], mismatch["inertia_scale"])


def configure(run_cfg: DictConfig) -> None:
    """Check the stress values that need no data."""
    cfg = section(run_cfg, "stress")
    params = vehicle_params(run_cfg)
    with config_section("stress"):
        _plant(cfg, "mismatch", params)
        for _, flight_keys, hover_keys, _, _ in _SCENARIOS:
            flights, name = _block(cfg, flight_keys), ".".join(flight_keys)
            if flights["n_flights"] < 1:
                raise ConfigError(f"{name}.n_flights", f"must be >= 1, got {flights['n_flights']}")
            with config_section(name):
                sample_references(flights["family"], 0, np.random.default_rng(0), duration=flights["duration"],
                                  dt=0.01, params=params, yaw_mode=flights["yaw_mode"], **flights["ranges"])
            _settings(flights, _block(cfg, hover_keys)).validate(float(flights["duration"]), 1e-6, name,
                                                                 ".".join(hover_keys))
    check_controllers(section(run_cfg, "controller"), params)
    online = cfg["online"]
    with config_section("stress"):
        if online["n_flights"] < 1:
            raise ConfigError("online.n_flights", f"must be >= 1, got {online['n_flights']}")
        if not 0.0 <= online["change_at"] < online["duration"]:
            raise ConfigError("online.change_at", f"must be in [0, {online['duration']:g}) s, got {online['change_at']}")
        for key in ("tolerance", "settle"):
            if not online[key] > 0:
                raise ConfigError(f"online.{key}", f"must be > 0, got {online[key]}")
        online_scenarios(params, online)
        with config_section("online"):
            sample_references(online["family"], 0, np.random.default_rng(0), duration=online["duration"], dt=0.01,
                              params=params, yaw_mode=online["yaw_mode"], **online["ranges"])
            check_controllers(online["controllers"], params)
            check_estimators(section(run_cfg, "estimator"), online["controllers"])
    with config_section("divergence"):
        DivergenceLimits.from_config(section(run_cfg, "divergence"))


def body(run: StageRun) -> str:
    configure(run.cfg)
    cfg = section(run.cfg, "stress")
    params = vehicle_params(run.cfg)
    traj, _ = run.load_npz("simulate/trajectories.npz")
    model, _ = run.load_npz("identify/model.npz")
    design, _ = run.load_npz("design/lqr.npz")
    lifting = run.load_lifting("identify/model.npz", model)
    dt = float(json.loads(str(traj["params"]))["dt"])
    builders = controller_builders(section(run.cfg, "controller"),
                                   ControllerContext(params, dt, lifting, model, design))
    limits = DivergenceLimits.from_config(section(run.cfg, "divergence"))
    stats: dict = {}
    notes: dict = {}
    summaries = []
    for scenario, flight_keys, hover_keys, (flights_file, hover_file), streams in _SCENARIOS:
        flights_cfg, hover = _block(cfg, flight_keys), _block(cfg, hover_keys)
        settings = _settings(flights_cfg, hover)
        with config_section("stress"):
            settings.validate(float(flights_cfg["duration"]), dt, ".".join(flight_keys), ".".join(hover_keys))
        seq = np.random.SeedSequence([int(run.cfg.seed), streams[0]])
        # References and feedforward from the nominal vehicle: what the controllers believe.
        flights = sample_references(flights_cfg["family"], int(flights_cfg["n_flights"]), np.random.default_rng(seq),
                                    duration=flights_cfg["duration"], dt=dt, params=params,
                                    yaw_mode=flights_cfg["yaw_mode"], **flights_cfg["ranges"])
        flight_offsets = _offsets(np.random.default_rng([int(run.cfg.seed), streams[0], 1]), flights.n_flights,
                                  flights_cfg["offset"])
        hover_rng = np.random.default_rng([int(run.cfg.seed), streams[1]])
        n_hover = int(hover["n_trials"])
        yaw = hover_rng.uniform(-np.pi, np.pi, size=n_hover) if hover["random_heading"] else np.zeros(n_hover)
        offsets = _offsets(hover_rng, n_hover, hover["offset"])
        label = "fast" if scenario == "nominal" else "mismatch"
        flight_rows, hover_rows, scenario_stats, scenario_notes = stress_test(
            _plant(cfg, scenario, params), builders, flights, flight_offsets, offsets, yaw, dt, settings, limits, label,
            nominal=params)
        run.write_text(f"{flights_file}.csv", tables.to_csv(flight_rows, FAST_COLUMNS))
        run.write_text(f"{flights_file}.md", tables.to_markdown(flight_rows, FAST_COLUMNS))
        run.write_text(f"{hover_file}.csv", tables.to_csv(hover_rows, HOVER_COLUMNS))
        run.write_text(f"{hover_file}.md", tables.to_markdown(hover_rows, HOVER_COLUMNS))
        for name, phases in scenario_stats.items():
            stats.setdefault(name, {}).update(
                phases if scenario == "nominal" else {f"{label}_{phase}": v for phase, v in phases.items()})
        for name, messages in scenario_notes.items():
            notes.setdefault(name, []).extend(messages)
        recovered = ", ".join(f"{r['controller']} {r['n_success']}/{r['n_trials']}" for r in hover_rows)
        diverged = sum(r["n_diverged"] for r in flight_rows if r["group"] == "position")
        summaries.append(f"{scenario}: {flights.n_flights} flights ({diverged} diverged in all), hover {recovered}")
    summaries.append(_online(run, cfg["online"], params, dt, ControllerContext(params, dt, lifting, model, design),
                             traj, limits, stats, notes))
    run.write_text("stats.json", json.dumps(stats, indent=2, sort_keys=True) + "\n")
    run.write_text("notes.json", json.dumps(notes, indent=2, sort_keys=True) + "\n")
    return "; ".join(summaries)


def _online(run: StageRun, cfg: dict, params: QuadrotorParams, dt: float, ctx: ControllerContext, traj: dict,
            limits: DivergenceLimits, stats: dict, notes: dict) -> str:
    """The online scenarios: ``online.{csv,md}``, ``online.mcap``; stats and notes added to the stage's."""
    train = traj["split"] == "train"
    controllers = cfg["controllers"]
    builders = with_estimators(controller_builders(controllers, ctx), controllers, section(run.cfg, "estimator"),
                               EstimatorContext(ctx, (traj["x"][train], traj["u"][train])))
    seed = [int(run.cfg.seed), _ONLINE_STREAM]
    reference = sample_references(cfg["family"], int(cfg["n_flights"]), np.random.default_rng(seed),
                                  duration=cfg["duration"], dt=dt, params=params, yaw_mode=cfg["yaw_mode"],
                                  **cfg["ranges"])
    n_boot, level = int(run.cfg.evaluate.n_bootstrap), float(run.cfg.evaluate.confidence)
    rows, rec = [], recording.Recording([], [])
    n_mcap = min(int(cfg["mcap_flights"]), reference.n_flights)
    for scenario in online_scenarios(params, cfg, world_of(run.cfg)):
        scenario_rows, flown, scenario_stats = fly_online(scenario, builders, reference, dt, float(cfg["tolerance"]),
                                                          float(cfg["settle"]), seed, limits, n_boot, level)
        rows += scenario_rows
        for name, entry in scenario_stats.items():
            stats.setdefault(name, {})[f"online {scenario.name}"] = entry
        for name, (_, flight_notes, _) in flown.items():
            notes.setdefault(name, []).extend(n for n in flight_notes if n)
        rec += _online_recording(reference, scenario.name, flown, n_mcap,
                                 recording.record_every(float(run.cfg.evaluate.mcap_period), dt))
    run.write_text("online.csv", tables.to_csv(rows, ONLINE_COLUMNS))
    run.write_text("online.md", tables.to_markdown(rows, ONLINE_COLUMNS))
    run.write_mcap("online.mcap", rec.channels, rec.messages)
    worst = max(rows, key=lambda r: r["n_diverged"])
    return (f"online: {len(rows) // len(controllers)} scenarios x {len(controllers)} controllers, "
            f"most diverged {worst['n_diverged']}/{worst['n_flights']} ({worst['controller']}, {worst['scenario']})")


def _online_recording(reference, scenario: str, flown: dict, n_flights: int, every: int) -> recording.Recording:
    """The first ``n_flights`` flights of a scenario, every controller: ``/online/<scenario>/<i>/<controller>/state``
    (a diverged flight up to its divergence), the reference, and for the online controller
    ``.../model``: ``change`` (how far its estimate has moved from the identified model, relative),
    ``error`` (RMS scaled one-step error of the last snapshot it folded in), ``error_frozen`` (the
    identified model's on the same snapshot) and ``radius`` (the closed-loop spectral radius of
    the design in use)."""
    rec = recording.Recording([], [])
    topic_scenario = scenario.replace(" ", "_").replace("%", "pct").replace("+", "plus").replace("-", "minus")
    t_ns = np.atleast_1d(seconds_to_ns(reference.t))
    for i in range(n_flights):
        base = f"/online/{topic_scenario}/{i}"
        rec += recording.states(f"{base}/reference/state", t_ns, reference.x[i], every=every)
        for name, (flights, flight_notes, trace) in flown.items():
            x, u = flights[i]
            meta = {"diverged": flight_notes[i]} if flight_notes[i] else {}
            rec += recording.states(f"{base}/{name}/state", t_ns[:x.shape[0]], x, thrust=u, metadata=meta,
                                    every=every)
            if trace is None:
                continue
            topic = f"{base}/{name}/model"
            steps = min(len(trace["change"]), x.shape[0] - 1)
            # The errors are those of the last snapshot folded in (the excitation test skips some).
            values = np.column_stack([held_errors(trace, f)[:steps, i] for f in _MODEL_FIELDS])
            keep = np.isfinite(values).all(axis=1)
            messages = [(topic, int(t_ns[k]), OnlineModel(**dict(zip(_MODEL_FIELDS, map(float, values[k]))))
                         .SerializeToString()) for k in np.flatnonzero(keep)[::every]]
            rec += recording.Recording([McapChannel(topic, OnlineModel)], messages)
    return rec


main = hydra_entry(("stress",), {"stress": body}, {"stress": configure})

if __name__ == "__main__":
    main()
