"""Layout of the quadrotor state and input vectors.

State ``x`` (13,): position ``p`` (world, m), velocity ``v`` (world, m/s), attitude quaternion
``q`` (scalar first w, x, y, z; rotates body vectors into the world frame), body angular velocity
``omega`` (body, rad/s). Input ``u`` (4,): motor thrusts ``T0..T3`` (N).
"""

from __future__ import annotations

STATE_DIM = 13
INPUT_DIM = 4

POSITION = slice(0, 3)
VELOCITY = slice(3, 6)
QUATERNION = slice(6, 10)
ANGULAR_VELOCITY = slice(10, 13)

STATE_NAMES: tuple[str, ...] = (
    "p_x", "p_y", "p_z",
    "v_x", "v_y", "v_z",
    "q_w", "q_x", "q_y", "q_z",
    "omega_x", "omega_y", "omega_z",
)
INPUT_NAMES: tuple[str, ...] = ("T0", "T1", "T2", "T3")

#: The paper's four state groups (Table II), each with its components' names.
#: ``euler`` is derived from the quaternion (roll, pitch, yaw; ZYX convention).
STATE_GROUPS: dict[str, tuple[str, ...]] = {
    "position": ("p_x", "p_y", "p_z"),
    "velocity": ("v_x", "v_y", "v_z"),
    "euler": ("roll", "pitch", "yaw"),
    "angular_velocity": ("omega_x", "omega_y", "omega_z"),
}
