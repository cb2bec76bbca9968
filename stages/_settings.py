"""Config sections more than one stage reads, each turned into its pipeline object in one place.

A stage imports these rather than another stage: ``vehicle`` (simulate, design, evaluate,
stress), ``lift`` and ``identify`` (their stages and ``lofo``), ``evaluate`` (its stage and ``lofo``).
Each raises :class:`~pipeline.errors.ConfigError` with the dotted key of a bad value.
"""

from __future__ import annotations

import numpy as np
from omegaconf import DictConfig

from pipeline.dynamics import QuadrotorParams
from pipeline.errors import ConfigError
from pipeline.evaluation import EvaluationSettings, Offsets
from pipeline.model import methods
from pipeline.observables import Lifting
from pipeline.regression import FitParams
from stages._runner import config_section, section


def vehicle_params(cfg: DictConfig) -> QuadrotorParams:
    """The validated vehicle parameters of the config."""
    with config_section("vehicle"):
        params = QuadrotorParams(**section(cfg, "vehicle"))
        params.validate()
    return params


def lifting(run_cfg: DictConfig) -> Lifting:
    """The (unfitted) lifting of the ``lift`` section, every entry checked."""
    cfg = section(run_cfg, "lift")
    with config_section("lift"):
        window = cfg["frame_window"]
        if isinstance(window, bool) or not isinstance(window, int) or window < 1:
            raise ConfigError("frame_window", f"must be an integer >= 1 (steps), got {window!r}")
        return Lifting.from_config(cfg["observables"], dedup=cfg["dedup"], seed=int(run_cfg.seed),
                                   frame=cfg["frame"])


def fit_params(run_cfg: DictConfig) -> FitParams:
    """The regression parameters of the ``identify`` section, every value checked (``dmdc`` fits by ``ls``)."""
    cfg = section(run_cfg, "identify")
    with config_section("identify"):
        method = cfg["method"]
        if method not in methods(cfg.get("module")):
            raise ConfigError("method", f"unknown method {method!r}; valid: {', '.join(methods())}")
        own = cfg.get(method) or {}
        if method == "l1" and not own:
            raise ConfigError("l1", "missing: select the method as identify=l1, whose config "
                              "(conf/identify/l1.yaml) carries alpha, max_iter and tol")
        params = FitParams(
            method="ls" if method == "dmdc" else method, rtol=cfg["rtol"], rank=cfg["rank"],
            chunk_size=cfg["chunk_size"], device=cfg["device"], accumulate=cfg["accumulate"],
            options=cfg.get("options") or {}, **own,
        )
        params.validate()
        relift = cfg["relift_steps"]
        if relift is not None and (isinstance(relift, bool) or relift < 1):
            raise ConfigError("relift_steps", f"must be null or an integer >= 1 (steps), got {relift!r}")
    return params


def _offsets(bounds: dict) -> Offsets:
    return Offsets(bounds["position"], bounds["velocity"], np.radians(bounds["attitude_deg"]),
                   bounds["angular_velocity"])


def evaluation_settings(cfg: dict, relift_steps: int | None = None) -> EvaluationSettings:
    """The evaluation settings of the ``evaluate`` section; ``relift_steps`` is the model's."""
    hover = cfg["hover_recovery"]
    return EvaluationSettings(
        horizons=tuple(int(h) for h in cfg["horizons"]), windows_per_flight=int(cfg["windows_per_flight"]),
        max_horizon=int(cfg["max_horizon"]), closed_loop_duration=float(cfg["closed_loop_duration"]),
        closed_loop_offset=_offsets(cfg["closed_loop_offset"]), hover_trials=int(hover["n_trials"]),
        hover_duration=float(hover["duration"]), hover_offset=_offsets(hover["offset"]),
        hover_random_heading=bool(hover["random_heading"]), success_position=float(hover["success_position"]),
        success_attitude=float(np.radians(hover["success_attitude_deg"])), n_bootstrap=int(cfg["n_bootstrap"]),
        confidence=float(cfg["confidence"]), small_signal=dict(cfg["small_signal"]),
        relift_steps=relift_steps, score_after=float(cfg["score_after"]),
    )
