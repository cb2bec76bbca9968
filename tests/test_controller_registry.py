"""The controller registry and the ``controller`` config group."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from pipeline.controller_registry import (ControllerContext, check_controllers, controller_builders,
                                          controller_types, register)
from pipeline.controllers import CascadedPID
from pipeline.dynamics import QuadrotorParams
from pipeline.errors import ConfigError
from stages.config import register as register_schema

CONF = Path(__file__).resolve().parent.parent / "conf"
PARAMS = QuadrotorParams()


def composed(*overrides: str) -> dict:
    register_schema()
    with initialize_config_dir(config_dir=str(CONF), version_base=None):
        cfg = compose(config_name="config", overrides=list(overrides))
    return OmegaConf.to_container(cfg.controller, resolve=True)


def test_every_option_of_the_group_is_a_registered_type_with_valid_parameters():
    names = sorted(p.stem for p in (CONF / "controller").glob("*.yaml"))
    options = composed(f"controller=[{','.join(names)}]")
    assert list(options) == names
    assert {o["type"] for o in options.values()} <= set(controller_types())
    check_controllers(options, PARAMS)


def test_the_selection_and_its_order_come_from_the_override():
    options = composed("controller=[pid,koopman_lqr]", "controller.pid.position_kp=2.5")
    assert list(options) == ["pid", "koopman_lqr"]
    pid = controller_builders(options, ControllerContext(PARAMS, 0.01))["pid"]()
    assert isinstance(pid, CascadedPID) and pid.position_kp == 2.5 and pid.dt == 0.01


@pytest.mark.parametrize(("option", "key"), [
    ({"type": "nope"}, "controller.c.type"),
    ({"position_kp": 1.0}, "controller.c"),
    ({"type": "pid", "position_kp": -1.0}, "controller.c.position_kp"),
    ({"type": "pid", "gain": 1.0}, "controller.c"),
    ({"type": "koopman_lqr", "gain": 1.0}, "controller.c.gain"),
    ({"type": "koopman_mpc", "horizon": 0}, "controller.c.horizon"),
    ({"type": "koopman_mpc", "module": "no.such.module"}, "controller.c.module"),
])
def test_bad_options_name_their_key(option: dict, key: str):
    with pytest.raises(ConfigError) as err:
        check_controllers({"c": option}, PARAMS)
    assert err.value.key == key


def test_no_controller_is_an_error():
    with pytest.raises(ConfigError, match="no controller selected"):
        check_controllers({}, PARAMS)


def test_a_new_type_registers_in_its_own_module_and_builds_by_name():
    class Hold:
        def __init__(self, thrust: float) -> None:
            self.thrust = thrust

        def reset(self, n_vehicles: int) -> None:
            self.n = n_vehicles

        def __call__(self, x, ref):
            return np.full((x.shape[0], 4), self.thrust)

    def check(cfg, params):
        if not 0 <= cfg["thrust"] <= params.thrust_max:
            raise ConfigError("thrust", "outside the motor limits")

    register("test_hold", check=check)(lambda cfg, ctx: Hold(**cfg))
    with pytest.raises(ValueError, match="registered twice"):
        register("test_hold", check=check)(lambda cfg, ctx: Hold(**cfg))
    # A module named in the option is imported before the lookup.
    builders = controller_builders({"hold": {"type": "test_hold", "thrust": 0.3, "module": "pipeline.mpc"}},
                                   ControllerContext(PARAMS, 0.01))
    first, second = builders["hold"](), builders["hold"]()
    assert first is not second and first.thrust == 0.3
    with pytest.raises(ConfigError) as err:
        check_controllers({"hold": {"type": "test_hold", "thrust": 9.0}}, PARAMS)
    assert err.value.key == "controller.hold.thrust"
