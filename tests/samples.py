"""The sample recordings committed under data/samples/, and how to make them again.

``python tests/samples.py`` flies three short flights in our simulator (two training helices, one
held-out lemniscate), writes them as ROS 2 bags with ``python -m stages.export``
(data/samples/ros2/{train,test}.mcap) and the first one as a PX4 ULog in PX4's conventions
(data/samples/px4/helix.ulg: NED, FRD, vehicle_odometry, normalised actuator_motors in PX4's quad-X
motor order, float32, microseconds). Same code, same bytes.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ulog_writer import write_ulog  # noqa: E402

from pipeline.dynamics import QuadrotorParams, thrusts_to_wrench  # noqa: E402
from pipeline.rotation import quat_to_rotmat, rotmat_to_quat  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
SAMPLES = REPO / "data" / "samples"
#: The flights of the samples.
FLIGHTS = ["experiment=paper", "simulate.duration=4.0", "simulate.train.families=[helix]",
           "simulate.train.yaw_modes=[zero]", "simulate.train.n_per_case=2", "simulate.test.families=[lemniscate]",
           "simulate.test.yaw_modes=[tangent]", "simulate.test.n_per_case=1"]
#: PX4's quad X in FRD, motors 1-4: front right, rear left, front left, rear right (positions
#: (x, y) = (l, l), (-l, -l), (l, -l), (-l, l)); motors 1 and 2 spin counter-clockwise seen from
#: above, a yaw torque +c_tau T about the FRD z axis. Rows [F, tau_x = -y T, tau_y = x T, tau_z].
def px4_mixer(arm: float, c_tau: float) -> np.ndarray:
    x = np.array([arm, -arm, arm, -arm])
    y = np.array([arm, -arm, -arm, arm])
    return np.array([np.ones(4), -y, x, c_tau * np.array([1.0, 1.0, -1.0, -1.0])])


NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
FRD = np.diag([1.0, -1.0, -1.0])
#: Command of a motor at its largest thrust (the ULog holds commands in [0, 1]).
THRUST_MAX = 0.8829


def px4_columns(t: np.ndarray, x: np.ndarray, u: np.ndarray, params: QuadrotorParams) -> dict:
    """One of our flights (t (N+1,), x (N+1, 13), u (N, 4)) as PX4 topics, by rotation matrices
    (R_ned_frd = NED R_enu_flu FRD), not by the quaternion products the reader uses."""
    us = np.round(t * 1e6).astype(np.uint64) + np.uint64(1_000_000)
    rot = NED @ quat_to_rotmat(x[:, 6:10]) @ FRD
    wrench = thrusts_to_wrench(u, params)
    wrench[:, 1:] = wrench[:, 1:] @ FRD.T
    commands = np.linalg.solve(px4_mixer(params.arm_length, params.c_tau), wrench.T).T / THRUST_MAX
    odometry = {"timestamp": us, "timestamp_sample": us, "pose_frame": np.ones(len(us), np.uint8),
                "position": x[:, 0:3] @ NED.T, "q": rotmat_to_quat(rot), "velocity_frame": np.ones(len(us), np.uint8),
                "velocity": x[:, 3:6] @ NED.T, "angular_velocity": x[:, 10:13] @ FRD.T}
    motors = {"timestamp": us[:-1], "timestamp_sample": us[:-1], "reversible_flags": np.zeros(len(us) - 1, np.uint16),
              "control": np.concatenate([commands, np.full((len(us) - 1, 8), np.nan)], axis=1)}
    odometry_fields = [("uint64_t", "timestamp", 1), ("uint64_t", "timestamp_sample", 1), ("uint8_t", "pose_frame", 1),
                       ("float", "position", 3), ("float", "q", 4), ("uint8_t", "velocity_frame", 1),
                       ("float", "velocity", 3), ("float", "angular_velocity", 3)]
    motor_fields = [("uint64_t", "timestamp", 1), ("uint64_t", "timestamp_sample", 1),
                    ("uint16_t", "reversible_flags", 1), ("float", "control", 12)]
    return {"vehicle_odometry": (odometry_fields, odometry), "actuator_motors": (motor_fields, motors)}


def make(out: Path) -> None:
    """Write the samples into ``out`` (``ros2/train.mcap``, ``ros2/test.mcap``, ``px4/helix.ulg``)."""
    env = dict(os.environ, PYTHONHASHSEED="0")
    with tempfile.TemporaryDirectory() as tmp:
        for stage in ("simulate", "export"):
            subprocess.run([sys.executable, "-m", f"stages.{stage}", f"artifacts_dir={tmp}", "cache=false", *FLIGHTS],
                           cwd=REPO, check=True, capture_output=True, env=env)
        (out / "ros2").mkdir(parents=True, exist_ok=True)
        (out / "px4").mkdir(parents=True, exist_ok=True)
        for split in ("train", "test"):
            shutil.copyfile(Path(tmp) / "export" / f"{split}.mcap", out / "ros2" / f"{split}.mcap")
        data = np.load(Path(tmp) / "simulate" / "trajectories.npz")
        record = json.loads(str(data["params"]))
        params = QuadrotorParams(**{k: record[k] for k in ("mass", "inertia", "arm_length", "c_tau", "gravity")})
        write_ulog(str(out / "px4" / "helix.ulg"), px4_columns(data["t"], data["x"][0], data["u"][0], params))


if __name__ == "__main__":
    make(SAMPLES)
    for path in sorted(SAMPLES.rglob("*.*")):
        print(path.relative_to(REPO), path.stat().st_size)
