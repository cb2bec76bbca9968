"""The ``vehicle`` and ``world`` sections, which several stages read (simulate, identify, design,
evaluate, stress).

A stage imports this rather than another stage. The other shared sections turn into their
pipeline objects in the pipeline (:func:`pipeline.observables.lift_settings`,
:func:`pipeline.model.fit_settings`, :meth:`pipeline.evaluation.EvaluationSettings.from_config`), so
that each stage's source hash covers only the modules it runs.
"""

from __future__ import annotations

from omegaconf import DictConfig

from pipeline.dynamics import QuadrotorParams
from pipeline.world import World
from stages._runner import config_section, section


def vehicle_params(cfg: DictConfig) -> QuadrotorParams:
    """The validated vehicle parameters of the config."""
    with config_section("vehicle"):
        params = QuadrotorParams(**section(cfg, "vehicle"))
        params.validate()
    return params


def world_of(cfg: DictConfig) -> World:
    """The validated world of the config (``world`` section)."""
    with config_section("world"):
        return World.from_config(section(cfg, "world"))
