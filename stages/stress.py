"""``stress``: the controllers where the motor limits bind (very fast flights, large-offset hover recovery).

Reads ``simulate/trajectories.npz`` (the sample period), ``identify/model.npz`` and
``design/lqr.npz``; writes ``stress/fast.{csv,md}``, ``stress/hover.{csv,md}`` and
``stress/stats.json`` (the MPC's solve counts and fallbacks) and ``stress/notes.json`` (the
divergence message of each fast flight that diverged). Run after the five stages:
``python -m stages.stress`` or ``make stress``.
"""

from __future__ import annotations

import json

import numpy as np
from omegaconf import DictConfig

from pipeline import tables
from pipeline.controller_registry import ControllerContext, check_controllers, controller_builders
from pipeline.errors import ConfigError
from pipeline.lqr_control import sample_offsets
from pipeline.simulation import DivergenceLimits
from pipeline.stress import StressSettings, stress_test
from pipeline.trajectories import sample_references
from stages._runner import StageRun, config_section, hydra_entry, section
from stages.design import DESIGN_SCHEMA, MODEL_SCHEMA
from stages.lift import TRAJECTORIES_SCHEMA
from stages.simulate import vehicle_params

FAST_COLUMNS = ["controller", "group", "rms_mean", "rms_max", "n_flights", "n_diverged", "saturated_share"]
HOVER_COLUMNS = ["controller", "n_trials", "n_success", "success_rate", "n_diverged",
                 "median_final_position_error", "max_final_position_error", "saturated_share"]
# Fast flights and hover offsets draw from their own streams of the run's seed.
_FAST_STREAM, _HOVER_STREAM = 11, 12


def _offsets(rng: np.random.Generator, n: int, bounds: dict) -> np.ndarray:
    return sample_offsets(rng, n, bounds["position"], bounds["velocity"], np.radians(bounds["attitude_deg"]),
                          bounds["angular_velocity"])


def _settings(cfg: dict) -> StressSettings:
    hover = cfg["hover"]
    return StressSettings(score_after=float(cfg["fast"]["score_after"]), hover_trials=int(hover["n_trials"]),
                          hover_duration=float(hover["duration"]),
                          success_position=float(hover["success_position"]),
                          success_attitude=float(np.radians(hover["success_attitude_deg"])))


def configure(run_cfg: DictConfig) -> None:
    """Check the stress values that need no data."""
    cfg = section(run_cfg, "stress")
    params = vehicle_params(run_cfg)
    with config_section("stress"):
        fast = cfg["fast"]
        if fast["n_flights"] < 1:
            raise ConfigError("fast.n_flights", f"must be >= 1, got {fast['n_flights']}")
        with config_section("fast"):
            sample_references(fast["family"], 0, np.random.default_rng(0), duration=fast["duration"],
                              dt=0.01, params=params, yaw_mode=fast["yaw_mode"], **fast["ranges"])
        _settings(cfg).validate(float(fast["duration"]), 1e-6)
    check_controllers(section(run_cfg, "controller"), params)
    with config_section("divergence"):
        DivergenceLimits.from_config(section(run_cfg, "divergence"))


def body(run: StageRun) -> str:
    configure(run.cfg)
    cfg = section(run.cfg, "stress")
    params = vehicle_params(run.cfg)
    traj, _ = run.load_npz("simulate/trajectories.npz", TRAJECTORIES_SCHEMA)
    model, _ = run.load_npz("identify/model.npz", MODEL_SCHEMA)
    design, _ = run.load_npz("design/lqr.npz", DESIGN_SCHEMA)
    lifting = run.load_lifting("identify/model.npz", model)
    dt = float(json.loads(str(traj["params"]))["dt"])
    fast_cfg, hover = cfg["fast"], cfg["hover"]
    settings = _settings(cfg)
    with config_section("stress"):
        settings.validate(float(fast_cfg["duration"]), dt)
    seq = np.random.SeedSequence([int(run.cfg.seed), _FAST_STREAM])
    fast = sample_references(fast_cfg["family"], int(fast_cfg["n_flights"]), np.random.default_rng(seq),
                             duration=fast_cfg["duration"], dt=dt, params=params, yaw_mode=fast_cfg["yaw_mode"],
                             **fast_cfg["ranges"])
    fast_offsets = _offsets(np.random.default_rng([int(run.cfg.seed), _FAST_STREAM, 1]), fast.n_flights,
                            fast_cfg["offset"])
    hover_rng = np.random.default_rng([int(run.cfg.seed), _HOVER_STREAM])
    n_hover = int(hover["n_trials"])
    yaw = hover_rng.uniform(-np.pi, np.pi, size=n_hover) if hover["random_heading"] else np.zeros(n_hover)
    offsets = _offsets(hover_rng, n_hover, hover["offset"])
    builders = controller_builders(section(run.cfg, "controller"),
                                   ControllerContext(params, dt, lifting, model, design))
    limits = DivergenceLimits.from_config(section(run.cfg, "divergence"))
    fast_rows, hover_rows, stats, notes = stress_test(params, builders, fast, fast_offsets, offsets, yaw, dt, settings,
                                               limits)
    run.write_text("fast.csv", tables.to_csv(fast_rows, FAST_COLUMNS))
    run.write_text("fast.md", tables.to_markdown(fast_rows, FAST_COLUMNS))
    run.write_text("hover.csv", tables.to_csv(hover_rows, HOVER_COLUMNS))
    run.write_text("hover.md", tables.to_markdown(hover_rows, HOVER_COLUMNS))
    run.write_text("stats.json", json.dumps(stats, indent=2, sort_keys=True) + "\n")
    run.write_text("notes.json", json.dumps(notes, indent=2, sort_keys=True) + "\n")
    summary = ", ".join(f"{r['controller']} {r['n_success']}/{r['n_trials']}" for r in hover_rows)
    diverged = sum(r["n_diverged"] for r in fast_rows if r["group"] == "position")
    return f"{fast.n_flights} fast flights ({diverged} diverged in all); hover recovery {summary}"


main = hydra_entry(("stress",), {"stress": body}, {"stress": configure})

if __name__ == "__main__":
    main()
