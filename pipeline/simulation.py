"""Batched closed-loop and open-loop simulation of the quadrotor (RK4, zero-order-hold inputs)."""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from tqdm import tqdm

from pipeline.controllers import Controller, Excitation, clip_thrusts, start_flight
from pipeline.dynamics import QuadrotorParams, rk4_step
from pipeline.errors import ConfigError, SimulationDiverged
from pipeline.state import ANGULAR_VELOCITY, INPUT_DIM, POSITION, QUATERNION, STATE_DIM, VELOCITY
from pipeline.noise import perturb_states
from pipeline.trajectories import Reference, ReferenceSample
from pipeline.world import Plant, World

Array = NDArray[np.float64]

#: Steps per time-major block in :func:`simulate` (bounds the block copies to 64 steps).
_BLOCK_STEPS = 64


#: Numerical guard on ``|x_i|`` (position m, velocity m/s, angular velocity rad/s) applied to every
#: simulation, physical criterion or not: past it the integration itself is no longer meaningful.
RUNAWAY_BOUND = 1e3


@dataclass(frozen=True)
class DivergenceLimits:
    """When a closed-loop flight counts as diverged: the vehicle is lost, not merely off.

    A flight diverges at the first step whose state is non-finite, leaves :data:`RUNAWAY_BOUND`,
    or breaks one of these physical bounds (config group ``divergence``, README "Divergence"):

    Attributes
    ----------
    position_error
        Largest distance ``|p - p_ref|`` from the reference position, m.
    tilt
        Largest angle between the body z axis (the thrust direction) and the reference's, rad;
        past pi/2 the thrust pushes away from where the reference needs it.
    angular_velocity
        Largest body rate ``|omega|``, rad/s (a tumbling vehicle).
    """

    position_error: float
    tilt: float
    angular_velocity: float

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> "DivergenceLimits":
        """The criterion of the ``divergence`` config section (``tilt_deg`` in degrees), validated."""
        limits = cls(float(cfg["position_error"]), math.radians(float(cfg["tilt_deg"])),
                     float(cfg["angular_velocity"]))
        try:
            limits.validate()
        except ConfigError as err:
            if err.key == "tilt":
                raise ConfigError("tilt_deg", f"must be in (0, 180] deg, got {cfg['tilt_deg']}") from None
            raise
        return limits

    def validate(self) -> None:
        """Raise ConfigError (key = field name) for a non-positive bound or a tilt beyond pi."""
        for key in ("position_error", "tilt", "angular_velocity"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(key, f"must be > 0, got {value}")
        if self.tilt > math.pi:
            raise ConfigError("tilt", f"must be at most pi rad (180 deg), got {self.tilt}")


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


_RUNAWAY = np.full(STATE_DIM, RUNAWAY_BOUND)
_RUNAWAY[QUATERNION] = 2.0  # the unit quaternion only has to stay finite


def _thrust_axes(x: Array) -> Array:
    """Body z axes (K, 3) in the world frame of states ``x`` (K, 13): third column of R(q)."""
    w, a, b, c = (x[:, 6 + i] for i in range(4))
    return np.stack([2.0 * (a * c + w * b), 2.0 * (b * c - w * a), w * w - a * a - b * b + c * c], axis=1)


def _out_of_bounds(x: Array, x_ref: Array, limits: DivergenceLimits | None) -> NDArray[np.bool_]:
    """(K,) which of the states ``x`` (K, 13) count as diverged against the reference ``x_ref``."""
    bad = ~(np.abs(x) <= _RUNAWAY).all(axis=1)  # NaN compares False, so it counts as out of bounds
    if limits is not None:
        e = x[:, POSITION] - x_ref[:, POSITION]
        w = x[:, ANGULAR_VELOCITY]
        cos_tilt = np.einsum("ij,ij->i", _thrust_axes(x), _thrust_axes(x_ref))
        bad |= ~(np.einsum("ij,ij->i", e, e) <= limits.position_error**2)
        bad |= ~(np.einsum("ij,ij->i", w, w) <= limits.angular_velocity**2)
        bad |= ~(cos_tilt >= math.cos(limits.tilt))
    return bad


def _reason(x: Array, x_ref: Array, limits: DivergenceLimits | None) -> str:
    """Why the state ``x`` (13,) diverged (``_out_of_bounds`` said it did)."""
    if not np.all(np.isfinite(x)):
        return "non-finite state"
    names = ("position", "velocity", "quaternion", "angular velocity")
    groups = (POSITION, VELOCITY, QUATERNION, ANGULAR_VELOCITY)
    for name, g in zip(names, groups):
        if not (np.abs(x[g]) <= _RUNAWAY[g]).all():
            return f"runaway {name} (max |.| = {np.abs(x[g]).max():.3g})"
    assert limits is not None
    err = float(np.linalg.norm(x[POSITION] - x_ref[POSITION]))
    if not err <= limits.position_error:
        return f"position error {err:.4g} m > {limits.position_error:g} m"
    rate = float(np.linalg.norm(x[ANGULAR_VELOCITY]))
    if not rate <= limits.angular_velocity:
        return f"body rate {rate:.4g} rad/s > {limits.angular_velocity:g} rad/s"
    cos_tilt = float(np.dot(_thrust_axes(x[None])[0], _thrust_axes(x_ref[None])[0]))
    tilt = math.degrees(math.acos(min(1.0, max(-1.0, cos_tilt))))
    return f"tilt from the reference {tilt:.4g} deg > {math.degrees(limits.tilt):g} deg"


def _fly(
    params: QuadrotorParams, controller: Controller, reference: Reference, dt: float, x0: ArrayLike | None,
    excitation: Excitation | None, rng: np.random.Generator | None, labels: Sequence[str] | None,
    progress: bool, limits: DivergenceLimits | None, freeze: bool, excited: NDArray[np.bool_] | None = None,
    world: World | None = None, world_seed: Sequence[int] = (),
) -> tuple[Array, Array, NDArray[np.intp], list[str], list[str], Recorded]:
    """The closed loop of :func:`simulate` and :func:`simulate_each`.

    Returns the true states (K, N+1, 13) and commanded thrusts (K, N, 4), each flight's count of
    valid states (``N+1`` where it did not diverge), its divergence message (``""`` where none),
    the labels, and what the world added (:class:`Recorded`).
    Without ``freeze`` it returns at the first step where any flight diverges (the counts are
    then that step for every flight). With ``freeze`` a diverged flight is frozen: from then on
    it is fed its reference state, so the batch flies on with the same shapes (and so the same
    arithmetic for every other flight) and the diverged one costs the controller nothing; the
    loop ends early once every flight has diverged.
    """
    n_flights, n_steps = reference.n_flights, reference.n_steps
    if not math.isclose(reference.dt, dt, rel_tol=1e-9):
        raise ConfigError("dt", f"must equal the reference grid spacing {reference.dt:g} s, got {dt:g}")
    labels = [str(i) for i in range(n_flights)] if labels is None else [str(s) for s in labels]
    if len(labels) != n_flights:
        raise ValueError(f"{len(labels)} labels for {n_flights} flights")
    if limits is not None:
        limits.validate()
    dither = None
    if excitation is not None and excitation.enabled:
        if rng is None:
            raise ValueError("an enabled excitation needs a seeded rng")
        if excited is None:
            dither = excitation.sample(n_flights, n_steps, rng)
        else:
            # Only the flights ``excited`` are dithered, with the draws a batch of just those would
            # get; the others add zeros (``u + 0.0`` is ``u``), so one batch flies both kinds.
            excited = np.asarray(excited, dtype=bool)
            if excited.shape != (n_flights,):
                raise ValueError(f"excited must have shape ({n_flights},), got {excited.shape}")
            dither = np.zeros((n_flights, n_steps, INPUT_DIM))
            dither[excited] = excitation.sample(int(excited.sum()), n_steps, rng)

    xs = np.empty((n_flights, n_steps + 1, STATE_DIM))
    us = np.empty((n_flights, n_steps, INPUT_DIM))
    plant = offsets = applied = None
    if world is not None and not world.ideal:
        # The world's draws for every flight, keyed by its label (so a flight's wind and noise
        # do not depend on the batch), and the motors, latency and air around the rigid body.
        realisation = world.realise(world_seed, labels, n_steps, dt)
        offsets = realisation.offsets
        plant = Plant(world, params, realisation, dt)
        applied = np.empty((n_flights, n_steps, INPUT_DIM))
    valid = np.full(n_flights, n_steps + 1, dtype=np.intp)
    notes = [""] * n_flights
    frozen = np.zeros(n_flights, dtype=bool)
    x = np.array(reference.x[:, 0] if x0 is None else x0, dtype=np.float64).reshape(n_flights, STATE_DIM)
    xs[:, 0] = x

    def diverge(bad: NDArray[np.bool_], x_ref: Array, k: int) -> bool:
        """Record the flights ``bad`` as diverged at step ``k``; True when the loop must stop."""
        for j in np.flatnonzero(bad):
            notes[j] = f"flight {labels[j]} diverged at t={float(reference.t[k]):.2f} s: {_reason(x[j], x_ref[j], limits)}"
        if not freeze:
            valid[:] = k
            return True
        valid[bad] = k
        frozen[bad] = True
        x[bad] = x_ref[bad]
        if freeze_hook is not None:
            freeze_hook(frozen.copy())
        return bool(frozen.all())

    start_flight(controller, reference)
    # A controller that keeps per-flight counts or solves per flight (the MPC, LimitMonitor) is
    # told which flights are frozen, so that it can leave them out.
    freeze_hook = getattr(controller, "freeze", None)
    show = progress and sys.stderr.isatty()
    bar = tqdm(total=n_steps, disable=not show, desc="simulate", unit="step", leave=False)
    # Divergence is detected from the state itself; the floating-point warnings on the way there
    # would only repeat it (and the test suite turns them into errors).
    with bar, np.errstate(all="ignore"):
        bad = _out_of_bounds(x, reference.x[:, 0], limits)
        if bad.any() and diverge(bad, reference.x[:, 0], 0):
            return xs, us, valid, notes, labels, _recorded(world, xs, offsets, applied)
        # Time-major (step, component, vehicle) blocks: reading one step of the (K, N+1, .)
        # arrays touches K scattered places, so each block is transposed once and every step then
        # reads and writes contiguous (component, vehicle) slices, the integrator's layout.
        for k0 in range(0, n_steps, _BLOCK_STEPS):
            k1 = min(k0 + _BLOCK_STEPS, n_steps)
            ref_x, ref_acc, ref_u = (
                np.ascontiguousarray(a[:, k0:k1].transpose(1, 2, 0)) for a in (reference.x, reference.acc, reference.u)
            )
            ref_next = reference.x[:, k0 + 1:k1 + 1]
            block_dither = None if dither is None else np.ascontiguousarray(dither[:, k0:k1].transpose(1, 2, 0))
            x_block = np.empty((k1 - k0, STATE_DIM, n_flights))
            u_block = np.empty((k1 - k0, INPUT_DIM, n_flights))
            for i in range(k1 - k0):
                seen = x if offsets is None else perturb_states(x, offsets[k0 + i])
                u = controller(seen, ReferenceSample(ref_x[i].T, ref_acc[i].T, ref_u[i].T))
                if block_dither is not None:
                    u = u + block_dither[i].T
                u = clip_thrusts(u, params)
                if plant is None:
                    x = rk4_step(x, u, params, dt)
                else:
                    x, thrust = plant.step(x, u, k0 + i)
                    applied[:, k0 + i] = thrust
                u_block[i] = u.T
                bad = _out_of_bounds(x, ref_next[:, i], limits) & ~frozen
                if frozen.any():
                    x[frozen] = ref_next[frozen, i]
                stop = bad.any() and diverge(bad, ref_next[:, i], k0 + i + 1)
                x_block[i] = x.T
                if stop:
                    xs[:, k0 + 1:k0 + i + 2] = x_block[:i + 1].transpose(2, 0, 1)
                    us[:, k0:k0 + i + 1] = u_block[:i + 1].transpose(2, 0, 1)
                    return xs, us, valid, notes, labels, _recorded(world, xs, offsets, applied)
            xs[:, k0 + 1:k1 + 1] = x_block.transpose(2, 0, 1)
            us[:, k0:k1] = u_block.transpose(2, 0, 1)
            bar.update(k1 - k0)
    return xs, us, valid, notes, labels, _recorded(world, xs, offsets, applied)


@dataclass(frozen=True)
class Recorded:
    """What a non-ideal world adds to a flight's record (``None`` in the ideal world).

    Attributes
    ----------
    x_measured
        (K, N+1, 13) states as the sensors reported them (what the controllers saw), or ``None``
        where the sensors are perfect.
    u_applied
        (K, N, 4) mean thrusts the rotors gave over each step, N (after latency, motor lag and
        faults), or ``None``.
    """

    x_measured: Array | None = None
    u_applied: Array | None = None


def _recorded(world: World | None, xs: Array, offsets: Array | None, applied: Array | None) -> Recorded:
    if world is None or world.ideal:
        return Recorded()
    with np.errstate(all="ignore"):  # the steps after an early stop are never written
        measured = None if offsets is None else perturb_states(xs, offsets.transpose(1, 0, 2))
    return Recorded(measured, applied)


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
    excited: ArrayLike | None = None,
    world: World | None = None,
    world_seed: Sequence[int] = (),
) -> tuple[Array, Array]:
    """Fly ``K`` vehicles along their references in closed loop.

    At step ``k`` the controller sees the state and the reference at ``t_k`` (what
    :meth:`~pipeline.trajectories.Reference.sample` gives); its command plus the excitation is
    clipped to the motor limits (actuator saturation, so a command already at a limit plus dither
    is clipped again), held over the step and integrated with RK4. In a non-ideal ``world`` the
    controller sees the measured state instead, and the command reaches the rigid body through
    the world's latency and motors, with its drag and wind (:class:`~pipeline.world.Plant`).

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
        The physical divergence criterion; ``None``: only a non-finite state or one past
        :data:`RUNAWAY_BOUND` diverges.
    excited
        Optional (K,) mask of the flights the excitation applies to (default: all); they get
        the dither a batch of only those flights would get from ``rng``. Flying flights with
        and without dither in one batch costs the per-step overhead once.
    world
        The world flown in (:class:`~pipeline.world.World`); ``None`` or an ideal one: the
        rigid body alone, the controllers seeing the true state.
    world_seed
        Entropy of the world's draws; flight ``label`` draws from ``[*world_seed, crc32(label)]``.

    Returns
    -------
    x
        (K, N+1, 13) true states.
    u
        (K, N, 4) commanded motor thrusts (clipped to the motor limits), N; in the ideal world
        also the applied ones.

    Raises
    ------
    DivergedFlight
        At the first step where a flight diverges; names the (first such) flight, the time and
        the reason, and holds the states and thrusts of every flight flown until then.
    """
    xs, us, _ = fly(params, controller, reference, dt, x0, excitation, rng, labels, progress, limits, excited,
                    world, world_seed)
    return xs, us


def fly(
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
    excited: ArrayLike | None = None,
    world: World | None = None,
    world_seed: Sequence[int] = (),
) -> tuple[Array, Array, Recorded]:
    """:func:`simulate`, also returning what the world recorded (:class:`Recorded`): the measured
    states and the thrusts the rotors gave."""
    xs, us, valid, notes, _, recorded = _fly(
        params, controller, reference, dt, x0, excitation, rng, labels, progress, limits, freeze=False,
        excited=None if excited is None else np.asarray(excited), world=world, world_seed=world_seed)
    first = next((note for note in notes if note), None)
    if first is not None:
        k = int(valid[0])
        raise DivergedFlight(first, xs[:, :k].copy(), us[:, :max(k - 1, 0)].copy())
    return xs, us, recorded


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
    world: World | None = None,
    world_seed: Sequence[int] = (),
) -> tuple[list[tuple[Array, Array] | None], list[str]]:
    """Like :func:`simulate`, but a diverging flight does not void the others.

    The batch is flown once: a flight that diverges is frozen at once (fed its reference from
    then on, its record cut at the divergence) and the others fly on unchanged.

    Parameters
    ----------
    limits
        The physical divergence criterion (:class:`DivergenceLimits`), as in :func:`simulate`.
    partial
        Return a diverged flight's states and thrusts up to its divergence instead of ``None``
        (its note says it diverged).
    world, world_seed
        The world flown in, as in :func:`simulate`; the states returned are the true ones.

    Returns
    -------
    flown
        Per flight ``(x (N+1, 13), u (N, 4))``; where it diverged ``None``, or with ``partial``
        ``(x (k+1, 13), u (k, 4))`` up to the last step within bounds.
    notes
        Per flight the divergence message, ``""`` where it did not diverge.
    """
    xs, us, valid, notes, _, _ = _fly(params, controller, reference, dt, x0, None, None, labels, progress, limits,
                                      freeze=True, world=world, world_seed=world_seed)
    flown: list[tuple[Array, Array] | None] = []
    for j, note in enumerate(notes):
        k = int(valid[j])
        if not note:
            flown.append((xs[j], us[j]))
        else:
            flown.append((xs[j, :k].copy(), us[j, :max(k - 1, 0)].copy()) if partial else None)
    return flown, notes
