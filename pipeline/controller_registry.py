"""Controllers by name: the registry behind the ``controller`` config group.

A controller option (``conf/controller/<name>.yaml``) is a mapping ``{<name>: {type: <type>,
...parameters}}``; ``type`` names an entry of this registry, the other keys are that entry's
parameters, and ``<name>`` is what tables, figures and MCAP channels call the controller (so
one type can be flown with two parameter sets under two names).

An entry is registered with :func:`register` next to the controller it builds::

    @register("my_controller", check=MySettings.check)
    def _build(cfg, ctx):
        return MyController(ctx.params, ctx.dt, **cfg)

``check(cfg, params)`` validates the parameters before any data is read (it raises
:class:`~pipeline.errors.ConfigError` with the parameter's key); the builder gets the
parameters and a :class:`ControllerContext` (vehicle, control period, the identified model and
its design). The built-in controllers live in :data:`BUILTIN_MODULES` (imported on the first
lookup: they import this module, which therefore never imports them); a controller defined
elsewhere names its module in its option (``module: my_package.my_controller``), which is
imported before the lookup, so adding one takes that module and one YAML file.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from pipeline.dynamics import QuadrotorParams
from pipeline.errors import ConfigError
from pipeline.observables import Lifting
from pipeline.registry import Registry
from pipeline.trajectories import ReferenceSample

Array = NDArray[np.float64]


class Controller(Protocol):
    """What :func:`pipeline.simulation.simulate` drives: every registered controller type builds one.

    ``reset(n_vehicles)`` before a flight, then one call per time step ``u = controller(x, ref)``
    with ``x`` (K, 13) states and ``ref`` a :class:`~pipeline.trajectories.ReferenceSample`,
    returning (K, 4) motor thrusts in N already clipped to the motor limits.
    """

    def reset(self, n_vehicles: int) -> None:
        """Clear internal state (integrators) for a new batch of ``n_vehicles`` flights."""

    def __call__(self, x: Array, ref: ReferenceSample) -> Array:
        """Motor thrusts (K, 4) in N, within the motor limits, for states ``x`` (K, 13)."""

#: Modules whose controllers register themselves on import.
BUILTIN_MODULES: tuple[str, ...] = ("pipeline.controllers", "pipeline.lqr_control", "pipeline.mpc", "pipeline.online",
                                    "pipeline.bilinear_mpc")
#: Keys of a controller option that are not parameters of the controller (``estimator``: the
#: estimator option it flies with, :mod:`pipeline.estimation`).
RESERVED_KEYS: tuple[str, ...] = ("type", "module", "estimator")


@dataclass(frozen=True)
class ControllerContext:
    """What a builder may use besides its own parameters.

    Attributes
    ----------
    params
        Vehicle parameters.
    dt
        Control period, s.
    lifting
        The identified model's lifting (None when no model is loaded).
    model
        Arrays of ``identify/model.npz`` (``A`` (p, p), ``B`` (p, 4), ``C`` (13, p), ...).
    design
        Arrays of ``design/lqr.npz`` (``K``, ``K_lifted``, ``T``, ``A_design``, ``B_design``,
        ``Q``, ``R``, ``P``, ``Q_physical``, ...).
    """

    params: QuadrotorParams
    dt: float
    lifting: Lifting | None = None
    model: Mapping[str, Array] = field(default_factory=dict)
    design: Mapping[str, Array] = field(default_factory=dict)


Builder = Callable[[Mapping[str, Any], ControllerContext], Controller]
Check = Callable[[Mapping[str, Any], QuadrotorParams], None]


@dataclass(frozen=True)
class _Entry:
    build: Builder
    check: Check


#: Controller type -> its builder and check.
CONTROLLER_TYPES: Registry[_Entry] = Registry("controller type", BUILTIN_MODULES)


def register(type_name: str, check: Check) -> Callable[[Builder], Builder]:
    """Decorator: register ``builder`` as controller type ``type_name`` with its ``check``."""

    def decorate(builder: Builder) -> Builder:
        CONTROLLER_TYPES.register(type_name, _Entry(builder, check))
        return builder

    return decorate


def no_parameters(cfg: Mapping[str, Any], params: QuadrotorParams) -> None:
    """``check`` of a controller type that takes no parameters of its own."""
    if cfg:
        raise ConfigError(sorted(cfg)[0], "unknown parameter (this controller type takes none)")


def controller_types() -> tuple[str, ...]:
    """Names of every registered controller type (after importing the built-in modules)."""
    return CONTROLLER_TYPES.names()


def _split(name: str, option: Mapping[str, Any]) -> tuple[_Entry, dict[str, Any]]:
    """The registry entry and the parameters of controller option ``name``."""
    key = f"controller.{name}"
    if not isinstance(option, Mapping) or "type" not in option:
        raise ConfigError(key, "must be a mapping with a 'type' key naming a controller type")
    entry = CONTROLLER_TYPES.get_entry(option["type"], f"{key}.type", option.get("module"))
    return entry, {k: v for k, v in option.items() if k not in RESERVED_KEYS}


def check_controllers(options: Mapping[str, Mapping[str, Any]], params: QuadrotorParams) -> None:
    """Validate every controller option (name -> option) without data.

    Raises
    ------
    ConfigError
        Keyed ``controller.<name>.<parameter>``: no option selected, an unknown type, an
        unknown or out-of-range parameter.
    """
    if not options:
        raise ConfigError("controller", "no controller selected (e.g. controller=[koopman_lqr,pid])")
    for name, option in options.items():
        entry, cfg = _split(name, option)
        try:
            entry.check(cfg, params)
        except ConfigError as err:
            raise err.prefixed(f"controller.{name}") from err
        except TypeError as err:  # an unknown or missing keyword of the settings
            raise ConfigError(f"controller.{name}", str(err)) from err


def controller_builders(options: Mapping[str, Mapping[str, Any]],
                        ctx: ControllerContext) -> dict[str, Callable[[], Controller]]:
    """Name -> zero-argument builder of a fresh controller, in the options' order.

    Each call of a builder returns a new controller (its own integrators, plans and counters).
    """
    check_controllers(options, ctx.params)
    out: dict[str, Callable[[], Controller]] = {}
    for name, option in options.items():
        entry, cfg = _split(name, option)
        out[name] = (lambda e=entry, c=cfg: e.build(c, ctx))
    return out
