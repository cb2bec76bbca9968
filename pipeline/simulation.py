"""Batched closed-loop and open-loop simulation of the quadrotor (RK4, zero-order-hold inputs)."""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from tqdm import tqdm

from pipeline.controllers import Controller, Excitation, clip_thrusts, start_flight
from pipeline.dynamics import QuadrotorParams, rk4_step
from pipeline.errors import ConfigError, SimulationDiverged
from pipeline.state import ANGULAR_VELOCITY, INPUT_DIM, POSITION, QUATERNION, STATE_DIM, VELOCITY
from pipeline.trajectories import Reference, ReferenceSample

Array = NDArray[np.float64]

#: Steps per time-major block in :func:`simulate` (bounds the block copies to 64 steps).
_BLOCK_STEPS = 64


@dataclass(frozen=True)
class DivergenceLimits:
    """Bounds beyond which a flight counts as diverged.

    Attributes
    ----------
    position
        Largest allowed ``|p_i|``, m.
    velocity
        Largest allowed ``|v_i|``, m/s.
    angular_velocity
        Largest allowed ``|omega_i|``, rad/s.
    """

    position: float = 1e3
    velocity: float = 1e3
    angular_velocity: float = 1e3

    def validate(self) -> None:
        """Raise ConfigError (key = field name) for a non-positive bound."""
        for key in ("position", "velocity", "angular_velocity"):
            value = getattr(self, key)
            if not (value > 0):
                raise ConfigError(key, f"must be > 0, got {value}")

    def state_bounds(self) -> Array:
        """Per-component bound on ``|x|`` (13,); the unit quaternion only has to stay finite."""
        bound = np.empty(STATE_DIM)
        bound[POSITION] = self.position
        bound[VELOCITY] = self.velocity
        bound[QUATERNION] = 2.0
        bound[ANGULAR_VELOCITY] = self.angular_velocity
        return bound


class DivergedFlight(SimulationDiverged):
    """A :class:`SimulationDiverged` that keeps what was flown before the divergence.

    Attributes
    ----------
    x
        (K, k+1, 13) states of every flight up to the last step where all were within bounds.
    u
        (K, k, 4) thrusts applied up to then.
    """

    def __init__(self, message: str, x: Array, u: Array) -> None:
        super().__init__(message)
        self.x, self.u = x, u


def _divergence(x: Array, bound: Array, t: float, labels: Sequence[str]) -> SimulationDiverged:
    bad = ~(np.abs(x) <= bound)  # NaN compares False, so it counts as out of bounds
    flight = int(np.flatnonzero(bad.any(axis=1))[0])
    row = x[flight]
    if not np.all(np.isfinite(row)):
        reason = "non-finite state"
    else:
        names = ("position", "velocity", "quaternion", "angular velocity")
        groups = (POSITION, VELOCITY, QUATERNION, ANGULAR_VELOCITY)
        name = next(n for n, g in zip(names, groups) if bad[flight, g].any())
        reason = f"runaway {name} (max |.| = {np.abs(row[groups[names.index(name)]]).max():.3g})"
    return SimulationDiverged(f"flight {labels[flight]} diverged at t={t:.2f} s: {reason}")


def simulate(
    params: QuadrotorParams,
    controller: Controller,
    reference: Reference,
    dt: float,
    x0: ArrayLike | None = None,
    excitation: Excitation | None = None,
    rng: np.random.Generator | None = None,
    labels: Sequence[str] | None = None,
    progress: bool = False,
    limits: DivergenceLimits | None = None,
) -> tuple[Array, Array]:
    """Fly ``K`` vehicles along their references in closed loop.

    At step ``k`` the controller sees the state and the reference at ``t_k`` (what
    :meth:`~pipeline.trajectories.Reference.sample` gives); its command plus the excitation is
    clipped to the motor limits (actuator saturation, so a command already at a limit plus dither
    is clipped again), held over the step and integrated with RK4.

    Parameters
    ----------
    params
        Vehicle parameters.
    controller
        A :class:`~pipeline.controllers.Controller`; started with
        :func:`~pipeline.controllers.start_flight` (``reset(K)``, and ``preview`` if it has one).
    reference
        K reference flights on a grid of spacing ``dt``.
    dt
        Integration and control step, s; must equal the reference grid spacing.
    x0
        (K, 13) initial states; default ``reference.x[:, 0]``.
    excitation
        Optional dither; needs ``rng`` when enabled.
    rng
        Generator for the excitation.
    labels
        Flight names for error messages (default ``"0"``, ``"1"``, ...).
    progress
        Show a tqdm bar (only when stderr is a terminal).
    limits
        Divergence bounds (default :class:`DivergenceLimits`).

    Returns
    -------
    x
        (K, N+1, 13) states.
    u
        (K, N, 4) applied motor thrusts, N.

    Raises
    ------
    DivergedFlight
        When a state becomes non-finite or leaves ``limits``; names the flight and the time, and
        holds the states and thrusts flown until then.
    """
    n_flights, n_steps = reference.n_flights, reference.n_steps
    if not math.isclose(reference.dt, dt, rel_tol=1e-9):
        raise ConfigError("dt", f"must equal the reference grid spacing {reference.dt:g} s, got {dt:g}")
    labels = [str(i) for i in range(n_flights)] if labels is None else [str(s) for s in labels]
    if len(labels) != n_flights:
        raise ValueError(f"{len(labels)} labels for {n_flights} flights")
    bound = (limits or DivergenceLimits()).state_bounds()
    dither = None
    if excitation is not None and excitation.enabled:
        if rng is None:
            raise ValueError("an enabled excitation needs a seeded rng")
        dither = excitation.sample(n_flights, n_steps, rng)

    xs = np.empty((n_flights, n_steps + 1, STATE_DIM))
    us = np.empty((n_flights, n_steps, INPUT_DIM))
    x = np.array(reference.x[:, 0] if x0 is None else x0, dtype=np.float64).reshape(n_flights, STATE_DIM)
    xs[:, 0] = x
    start_flight(controller, reference)
    show = progress and sys.stderr.isatty()
    bar = tqdm(total=n_steps, disable=not show, desc="simulate", unit="step", leave=False)
    # Divergence is detected from the state itself; the floating-point warnings on the way there
    # would only repeat it (and the test suite turns them into errors).
    with bar, np.errstate(all="ignore"):
        if not (np.abs(x) <= bound).all():
            err = _divergence(x, bound, float(reference.t[0]), labels)
            raise DivergedFlight(str(err), xs[:, :0].copy(), us[:, :0].copy())
        # Time-major (step, component, vehicle) blocks: reading one step of the (K, N+1, .)
        # arrays touches K scattered places, so each block is transposed once and every step then
        # reads and writes contiguous (component, vehicle) slices, the integrator's layout.
        for k0 in range(0, n_steps, _BLOCK_STEPS):
            k1 = min(k0 + _BLOCK_STEPS, n_steps)
            ref_x, ref_acc, ref_u = (
                np.ascontiguousarray(a[:, k0:k1].transpose(1, 2, 0)) for a in (reference.x, reference.acc, reference.u)
            )
            block_dither = None if dither is None else np.ascontiguousarray(dither[:, k0:k1].transpose(1, 2, 0))
            x_block = np.empty((k1 - k0, STATE_DIM, n_flights))
            u_block = np.empty((k1 - k0, INPUT_DIM, n_flights))
            for i in range(k1 - k0):
                u = controller(x, ReferenceSample(ref_x[i].T, ref_acc[i].T, ref_u[i].T))
                if block_dither is not None:
                    u = u + block_dither[i].T
                u = clip_thrusts(u, params)
                x = rk4_step(x, u, params, dt)
                if not (np.abs(x) <= bound).all():
                    err = _divergence(x, bound, float(reference.t[k0 + i + 1]), labels)
                    xs[:, k0 + 1:k0 + i + 1] = x_block[:i].transpose(2, 0, 1)
                    us[:, k0:k0 + i] = u_block[:i].transpose(2, 0, 1)
                    raise DivergedFlight(str(err), xs[:, :k0 + i + 1].copy(), us[:, :k0 + i].copy())
                u_block[i] = u.T
                x_block[i] = x.T
            xs[:, k0 + 1:k1 + 1] = x_block.transpose(2, 0, 1)
            us[:, k0:k1] = u_block.transpose(2, 0, 1)
            bar.update(k1 - k0)
    return xs, us


def rollout(params: QuadrotorParams, x0: ArrayLike, u: ArrayLike, dt: float) -> Array:
    """Open-loop RK4 rollout of ``K`` vehicles under given thrusts (no clipping, no checks).

    Parameters
    ----------
    params
        Vehicle parameters.
    x0
        (K, 13) initial states.
    u
        (K, N, 4) motor thrusts in N, each held over its step.
    dt
        Step, s.

    Returns
    -------
    (K, N+1, 13) states.
    """
    u = np.asarray(u, dtype=np.float64)
    x = np.array(x0, dtype=np.float64).reshape(u.shape[0], STATE_DIM)
    xs = np.empty((u.shape[0], u.shape[1] + 1, STATE_DIM))
    xs[:, 0] = x
    for k in range(u.shape[1]):
        x = rk4_step(x, u[:, k], params, dt)
        xs[:, k + 1] = x
    return xs


def simulate_each(
    params: QuadrotorParams,
    controller: Controller,
    reference: Reference,
    dt: float,
    x0: ArrayLike | None = None,
    labels: Sequence[str] | None = None,
    progress: bool = False,
    limits: DivergenceLimits | None = None,
    partial: bool = False,
) -> tuple[list[tuple[Array, Array] | None], list[str]]:
    """Like :func:`simulate`, but a diverging flight does not void the others.

    Parameters
    ----------
    partial
        Return a diverged flight's states and thrusts up to its divergence instead of ``None``
        (its note says it diverged).

    Returns
    -------
    flown
        Per flight ``(x (N+1, 13), u (N, 4))``; where it diverged ``None``, or with ``partial``
        ``(x (k+1, 13), u (k, 4))`` up to the last step within bounds.
    notes
        Per flight the divergence message, ``""`` where it did not diverge.
    """
    n = reference.n_flights
    labels = [str(i) for i in range(n)] if labels is None else [str(s) for s in labels]
    x0 = np.array(reference.x[:, 0] if x0 is None else x0, dtype=np.float64).reshape(n, STATE_DIM)
    flown: list[tuple[Array, Array] | None] = [None] * n
    notes = [""] * n

    # The batch stops at the first divergence: split it in halves and fly each again, so d
    # divergent flights out of K cost O(d log K) batched reflights, not K single ones.
    def fly(idx: NDArray[np.intp], show: bool) -> None:
        sub = Reference(reference.t, *(a[idx] for a in (reference.x, reference.acc, reference.jerk, reference.u)))
        try:
            x, u = simulate(params, controller, sub, dt, x0=x0[idx], labels=[labels[i] for i in idx],
                            progress=show, limits=limits)
        except DivergedFlight as err:
            if idx.size == 1:
                notes[int(idx[0])] = str(err)
                if partial:
                    flown[int(idx[0])] = (err.x[0], err.u[0])
                return
            fly(idx[: idx.size // 2], False)
            fly(idx[idx.size // 2:], False)
            return
        for j, i in enumerate(idx):
            flown[int(i)] = (x[j], u[j])

    if n:
        fly(np.arange(n), progress)
    return flown, notes
