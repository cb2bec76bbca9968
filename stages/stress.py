"""``stress``: the controllers where the motor limits bind (very fast flights, large-offset hover
recovery), and on a true vehicle heavier and slower to turn than the nominal one.

Reads ``simulate/trajectories.npz`` (the sample period), ``identify/model.npz`` and
``design/lqr.npz``; writes ``stress/fast.{csv,md}``, ``stress/hover.{csv,md}``,
``stress/mismatch_flights.{csv,md}``, ``stress/mismatch_hover.{csv,md}``, ``stress/stats.json``
(the MPC's solve counts and fallbacks) and ``stress/notes.json`` (the divergence message of each
flight that diverged). Run after the five stages: ``python -m stages.stress`` or ``make stress``.
"""

from __future__ import annotations

import json

import numpy as np
from omegaconf import DictConfig

from pipeline import tables
from pipeline.controller_registry import ControllerContext, check_controllers, controller_builders
from pipeline.dynamics import QuadrotorParams
from pipeline.errors import ConfigError
from pipeline.lqr_control import sample_offsets
from pipeline.simulation import DivergenceLimits
from pipeline.stress import StressSettings, mismatched, stress_test
from pipeline.trajectories import sample_references
from stages._runner import StageRun, config_section, hydra_entry, section
from stages._settings import vehicle_params

FAST_COLUMNS = ["controller", "group", "rms_mean", "rms_max", "n_flights", "n_diverged", "saturated_share"]
HOVER_COLUMNS = ["controller", "n_trials", "n_success", "success_rate", "n_diverged",
                 "median_final_position_error", "max_final_position_error", "saturated_share"]
# Fast flights and hover offsets draw from their own streams of the run's seed, and so do the
# mismatch scenario's.
_FAST_STREAM, _HOVER_STREAM = 11, 12
_MISMATCH_FLIGHT_STREAM, _MISMATCH_HOVER_STREAM = 13, 14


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
    run.write_text("stats.json", json.dumps(stats, indent=2, sort_keys=True) + "\n")
    run.write_text("notes.json", json.dumps(notes, indent=2, sort_keys=True) + "\n")
    return "; ".join(summaries)


main = hydra_entry(("stress",), {"stress": body}, {"stress": configure})

if __name__ == "__main__":
    main()
