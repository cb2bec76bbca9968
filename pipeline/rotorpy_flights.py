"""Flights in rotorpy (optional extra ``rotorpy``): a second simulator with aerodynamics and motor lag.

Our references (:mod:`pipeline.trajectories`) are flown in rotorpy's vehicle by rotorpy's SE3
controller, with dither on the commanded rotor speeds for the training flights. The records
come out in rotorpy's own terms (rotor speeds in rad/s, its rotor layout), and go into the
pipeline the way any recording does: written as a ROS 2 bag (:func:`pipeline.ingest_ros2.bag_bytes`)
and read back by ``stages.ingest`` with ``ingest=rotorpy`` (its mixer, thrust coefficient).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rotorpy.controllers.quadrotor_control import SE3Control
from rotorpy.vehicles.multirotor import Multirotor

from pipeline.dynamics import QuadrotorParams
from pipeline.rotation import quat_to_euler
from pipeline.trajectories import Reference

Array = NDArray[np.float64]

#: rotorpy's vehicle parameter sets, by name.
VEHICLES = ("hummingbird", "crazyflie")


def vehicle_params(name: str) -> dict[str, Any]:
    """rotorpy's parameter dict of the vehicle ``name``."""
    if name == "crazyflie":
        from rotorpy.vehicles.crazyflie_params import quad_params
    else:
        from rotorpy.vehicles.hummingbird_params import quad_params
    return dict(quad_params)


def mixer(quad: Mapping[str, Any]) -> Array:
    """(4, 4) rows ``[F, tau_x, tau_y, tau_z]`` (FLU) per unit thrust of rotorpy's rotors 1-4."""
    pos = np.array([quad["rotor_pos"][f"r{i + 1}"] for i in range(4)])
    return np.array([np.ones(4), pos[:, 1], -pos[:, 0], np.asarray(quad["rotor_directions"]) * quad["k_m"] / quad["k_eta"]])


def our_params(quad: Mapping[str, Any]) -> QuadrotorParams:
    """The rigid body of rotorpy's vehicle in our terms (arm length and drag constant of the X
    layout with its wrench, as :class:`pipeline.ingest.InputMap` maps it)."""
    m = mixer(quad)
    thrust_max = quad["k_eta"] * quad["rotor_speed_max"] ** 2
    return QuadrotorParams(mass=quad["mass"], inertia=(quad["Ixx"], quad["Iyy"], quad["Izz"]),
                           arm_length=float(np.mean(np.abs(m[1:3]))), c_tau=float(np.mean(np.abs(m[3]))),
                           motor_thrust_max=float(thrust_max))


def _flat(reference: Reference, k: int, i: int, yaw: Array, yaw_dot: Array) -> dict[str, Any]:
    x = reference.x[k, i]
    return {"x": x[0:3], "x_dot": x[3:6], "x_ddot": reference.acc[k, i], "x_dddot": reference.jerk[k, i],
            "x_ddddot": np.zeros(3), "yaw": yaw[k, i], "yaw_dot": yaw_dot[k, i], "yaw_ddot": 0.0}


def fly(reference: Reference, dt: float, quad: Mapping[str, Any], aero: bool, dither: float, hold_steps: int,
        excited: NDArray[np.bool_], rng: np.random.Generator, wind: Array) -> tuple[Array, Array, Array]:
    """Fly every reference flight in rotorpy, tracked by its SE3 controller.

    Parameters
    ----------
    reference
        K flights of N steps of ``dt`` s.
    quad
        rotorpy vehicle parameters (its motor lag ``tau_m``, drag ``c_D*``, rotor aerodynamics).
    aero
        Rotor and frame aerodynamics on (rotorpy's default).
    dither, hold_steps
        Excited flights: each commanded rotor speed times ``1 + d``, ``d ~ U(-dither, dither)``
        redrawn every ``hold_steps`` steps.
    excited
        (K,) which flights are dithered.
    wind
        (3,) constant wind, world frame, m/s.

    Returns
    -------
    x : (K, N+1, 13)
        States in our layout (ENU, FLU, scalar-first quaternion).
    applied, commanded : (K, N, 4)
        Rotor speeds (rad/s) at the start of each step (what the rotors did) and commanded over it.
    """
    n_flights, n_steps = reference.x.shape[0], reference.x.shape[1] - 1
    yaw = np.unwrap(quat_to_euler(reference.x[..., 6:10])[..., 2], axis=1)
    yaw_dot = np.gradient(yaw, dt, axis=1)
    x = np.empty((n_flights, n_steps + 1, 13))
    applied, commanded = np.empty((n_flights, n_steps, 4)), np.empty((n_flights, n_steps, 4))
    hover = np.sqrt(quad["mass"] * 9.81 / (4 * quad["k_eta"]))
    for k in range(n_flights):
        r0 = reference.x[k, 0]
        state = {"x": r0[0:3].copy(), "v": r0[3:6].copy(), "q": r0[[7, 8, 9, 6]].copy(), "w": r0[10:13].copy(),
                 "wind": np.array(wind, dtype=np.float64), "rotor_speeds": np.full(4, hover)}
        vehicle = Multirotor(dict(quad), initial_state=state, aero=aero)
        controller = SE3Control(dict(quad))
        d = np.zeros(4)
        for i in range(n_steps):
            x[k, i] = np.concatenate([state["x"], state["v"], state["q"][[3, 0, 1, 2]], state["w"]])
            cmd = controller.update(i * dt, state, _flat(reference, k, i, yaw, yaw_dot))["cmd_motor_speeds"]
            if excited[k] and i % hold_steps == 0:
                d = rng.uniform(-dither, dither, size=4)
            cmd = np.clip(cmd * (1.0 + d), quad["rotor_speed_min"], quad["rotor_speed_max"])
            applied[k, i], commanded[k, i] = state["rotor_speeds"], cmd
            state = vehicle.step(state, {"cmd_motor_speeds": cmd}, dt)
            state["wind"] = np.array(wind, dtype=np.float64)
        x[k, -1] = np.concatenate([state["x"], state["v"], state["q"][[3, 0, 1, 2]], state["w"]])
    return x, applied, commanded
