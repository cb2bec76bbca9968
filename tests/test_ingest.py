"""Flights from elsewhere: conventions, inputs, resampling, splitting, and the ingest stage end to end."""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline.dynamics import QuadrotorParams, thrusts_to_wrench
from pipeline.ingest import Conventions, Cutting, InputMap, Streams, resample, sample, segments, slerp, to_canonical
from pipeline.rotation import axis_angle_to_quat, quat_to_rotmat

sys.path.insert(0, str(Path(__file__).resolve().parent))
from samples import FLIGHTS, FRD, NED, THRUST_MAX, make, px4_mixer  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
SAMPLES = REPO / "data" / "samples"
RNG = np.random.default_rng(0)


def _unit(q: np.ndarray) -> np.ndarray:
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _streams(t, p, v, q, w, u) -> Streams:
    return Streams({"position": (t, p), "velocity": (t, v), "attitude": (t, q), "angular_velocity": (t, w),
                    "input": (t, u)})


# --------------------------------------------------------------------------------------------
# Conventions
# --------------------------------------------------------------------------------------------


def test_ned_frd_becomes_enu_flu_as_the_rotation_matrices_say():
    n = 50
    q_ned = _unit(RNG.normal(size=(n, 4)))
    p, v, w = RNG.normal(size=(3, n, 3))
    t = 0.01 * np.arange(n)
    conv = Conventions(world="ned", body="frd")
    out = to_canonical(_streams(t, p, v, q_ned, w, np.ones((n, 4))), conv)
    # Independent truth: R_enu_flu = NED R_ned_frd FRD (each of NED, FRD is its own inverse).
    np.testing.assert_allclose(quat_to_rotmat(out["attitude"][1]), NED @ quat_to_rotmat(q_ned) @ FRD, atol=1e-12)
    np.testing.assert_allclose(out["position"][1], p @ NED.T, atol=0)
    np.testing.assert_allclose(out["velocity"][1], v @ NED.T, atol=0)
    np.testing.assert_allclose(out["angular_velocity"][1], w * [1.0, -1.0, -1.0], atol=0)
    # Facing north in NED (identity attitude) is facing north in ENU: the body x axis along world y.
    north = to_canonical(_streams(t[:1], p[:1], v[:1], np.array([[1.0, 0, 0, 0]]), w[:1], np.ones((1, 4))), conv)
    np.testing.assert_allclose(quat_to_rotmat(north["attitude"][1])[0][:, 0], [0.0, 1.0, 0.0], atol=1e-15)


def test_quaternion_order_and_body_velocity():
    n = 40
    q = _unit(RNG.normal(size=(n, 4)))
    q *= np.sign(q[:, :1])
    v_world = RNG.normal(size=(n, 3))
    v_body = np.einsum("nji,nj->ni", quat_to_rotmat(q), v_world)  # R^T v
    t = 0.01 * np.arange(n)
    conv = Conventions(quaternion="xyzw", velocity_frame="body", time_scale=1e-3, length_scale=1e-3)
    out = to_canonical(_streams(1e3 * t, 1e3 * v_world, 1e3 * v_body, q[:, [1, 2, 3, 0]], v_world, np.ones((n, 4))),
                       conv)
    np.testing.assert_allclose(out["velocity"][1], v_world, atol=1e-12)
    np.testing.assert_allclose(out["position"][0], t, atol=1e-15)
    # One sign along the flight: the attitude may come back as -q, the same rotation.
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", out["attitude"][1], q)), 1.0, atol=1e-12)


def test_slerp_turns_at_a_constant_rate_along_the_shorter_arc():
    axis = np.array([[0.0, 0.0, 1.0]])
    q0, q1 = axis_angle_to_quat(axis, np.array([0.0])), axis_angle_to_quat(axis, np.array([1.2]))
    s = np.linspace(0.0, 1.0, 7)
    q = slerp(np.repeat(q0, 7, 0), np.repeat(-q1, 7, 0), s)  # -q1: the same end, the other sign
    np.testing.assert_allclose(q, axis_angle_to_quat(np.repeat(axis, 7, 0), 1.2 * s), atol=1e-15)


# --------------------------------------------------------------------------------------------
# Resampling and splitting
# --------------------------------------------------------------------------------------------


def test_resampling_keeps_grid_samples_and_interpolates_between_others():
    t_grid = 0.01 * np.arange(101)
    y = np.stack([np.sin(t_grid), np.cos(t_grid), t_grid**2], axis=1)
    np.testing.assert_array_equal(sample(t_grid + 1e-12, y, t_grid, "position"), y)  # stamps within a ns
    t_odd = np.sort(RNG.uniform(0.0, 1.0, 300))
    t_odd[[0, -1]] = 0.0, 1.0
    y_odd = np.stack([np.sin(t_odd), np.cos(t_odd), t_odd**2], axis=1)
    # Linear interpolation of samples at most h apart errs by at most h^2 max|y''| / 8.
    h = np.diff(t_odd).max()
    assert np.abs(sample(t_odd, y_odd, t_grid, "position") - y).max() <= h**2 * 2.0 / 8 + 1e-15
    # Inputs are held from the last command at or before each instant.
    u = sample(np.array([0.0, 0.5]), np.array([[1.0] * 4, [2.0] * 4]), np.array([0.0, 0.49, 0.5, 0.7]), "input")
    np.testing.assert_array_equal(u[:, 0], [1.0, 1.0, 2.0, 2.0])


def _hover_streams(t: np.ndarray) -> dict:
    n = t.size
    p = np.stack([0.1 * t, np.zeros(n), np.ones(n)], axis=1)
    return {"position": (t, p), "velocity": (t, np.tile([0.1, 0.0, 0.0], (n, 1))),
            "attitude": (t, np.tile([1.0, 0, 0, 0], (n, 1))), "angular_velocity": (t, np.zeros((n, 3))),
            "input": (t, np.ones((n, 4)))}


def test_gaps_and_jumps_split_the_recording():
    t = 0.01 * np.arange(1001)  # 10 s
    signals = _hover_streams(t)
    keep = (t < 3.0) | (t > 3.5)  # a 0.5 s gap in the odometry
    for name in ("position", "velocity", "attitude", "angular_velocity"):
        signals[name] = (t[keep], signals[name][1][keep])
    assert segments(signals, 0.05) == [(0.0, t[keep][t[keep] < 3.0][-1]), (t[keep][t[keep] > 3.5][0], 10.0)]
    jumped = signals["position"][1].copy()
    jumped[t[keep] >= 7.0, 1] += 2.0  # an estimator reset at 7 s
    signals["position"] = (t[keep], jumped)
    flights = resample(signals, Cutting(0.01, 1.0, 0.05, 0.5, 0.5))
    starts = [round(t0, 6) for _, _, t0 in flights]
    # [0, 2.99]: two 1 s flights; [3.51, 7.0): 3 flights; [7.0, 10]: 3 flights.
    assert starts == [0.0, 1.0, 3.51, 4.51, 5.51, 7.0, 8.0, 9.0]
    for x, u, _ in flights:
        assert x.shape == (101, 13) and u.shape == (100, 4)
        assert np.abs(np.diff(x[:, 1])).max() == 0.0  # no flight straddles the jump


# --------------------------------------------------------------------------------------------
# Inputs
# --------------------------------------------------------------------------------------------


def test_a_mixer_keeps_the_wrench_of_the_source_motors():
    params = QuadrotorParams()
    ours = RNG.uniform(0.2, 0.8, size=(30, 4))
    wrench = thrusts_to_wrench(ours, params)
    frd = wrench.copy()
    frd[:, 1:] = frd[:, 1:] @ FRD.T
    source = np.linalg.solve(px4_mixer(params.arm_length, params.c_tau), frd.T).T
    mapping = InputMap("normalized", thrust_max=THRUST_MAX, mixer=px4_mixer(params.arm_length, params.c_tau))
    assert mapping.geometry() == pytest.approx((params.arm_length, params.c_tau), rel=1e-15)
    np.testing.assert_allclose(mapping.thrusts(source / THRUST_MAX, "frd"), ours, atol=1e-14)
    # A quadratic curve and rotor speeds.
    curve = InputMap("normalized", thrust_max=2.0, curve=0.5)
    np.testing.assert_allclose(curve.thrusts(np.full((1, 4), 0.5), "flu"), 2.0 * (0.125 + 0.25))
    speed = InputMap("rotor_speed", thrust_coefficient=1e-5)
    np.testing.assert_allclose(speed.thrusts(np.full((1, 4), 300.0), "flu"), 0.9)


# --------------------------------------------------------------------------------------------
# The stage
# --------------------------------------------------------------------------------------------

TINY = [*FLIGHTS, "simulate.train.n_per_case=3", "simulate.test.n_per_case=2", "cache=false"]


def run(module: str, root: Path, *overrides: str, check: bool = True) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONHASHSEED="0")
    env.pop("HYDRA_FULL_ERROR", None)
    proc = subprocess.run([sys.executable, "-m", f"stages.{module}", f"artifacts_dir={root}", *overrides],
                          cwd=REPO, capture_output=True, text=True, env=env, timeout=300)
    if check and proc.returncode != 0:
        raise AssertionError(f"stages.{module} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return proc


@pytest.fixture(scope="module")
def round_trip(tmp_path_factory) -> tuple[Path, Path]:
    """Our flights simulated, exported as ROS 2 bags and ingested again; each tree lifted and identified."""
    ours, back = tmp_path_factory.mktemp("ours"), tmp_path_factory.mktemp("back")
    for stage in ("simulate", "export", "lift", "identify"):
        run(stage, ours, *TINY)
    run("ingest", back, "ingest=ros2", f"ingest.files=[{ours}/export/train.mcap]",
        f"ingest.test_files=[{ours}/export/test.mcap]", *TINY)
    for stage in ("lift", "identify"):
        run(stage, back, *TINY)
    return ours, back


def test_export_and_ingest_give_back_the_flights_and_the_model(round_trip):
    ours, back = round_trip
    a, b = np.load(ours / "simulate" / "trajectories.npz"), np.load(back / "simulate" / "trajectories.npz")
    np.testing.assert_array_equal(a["split"], b["split"])
    np.testing.assert_array_equal(a["t"], b["t"])
    np.testing.assert_array_equal(a["u"], b["u"])
    # The twist goes through the body frame and back (R^T then R): rounding only.
    np.testing.assert_allclose(b["x"], a["x"], rtol=0, atol=1e-14)
    record = json.loads(str(b["params"]))
    assert record["mass"] == 0.18 and record["inertia"] == [2.5e-4, 2.32e-4, 3.738e-4]  # from the bag's metadata
    ma, mb = np.load(ours / "identify" / "model.npz"), np.load(back / "identify" / "model.npz")
    for key in ("A", "B", "C", "predictor_A", "predictor_B"):
        np.testing.assert_allclose(mb[key], ma[key], rtol=0, atol=1e-9 * max(np.abs(ma[key]).max(), 1.0))
    assert int(ma["rank"]) == int(mb["rank"])
    prov = json.loads(str(b["__provenance__"]))
    assert prov["stage"] == "ingest" and len(prov["sources"]) == 2
    assert all(len(digest) == 64 for digest in prov["sources"].values())


def test_simulate_refuses_to_overwrite_ingested_flights(round_trip):
    _, back = round_trip
    proc = run("simulate", back, *TINY, check=False)
    assert proc.returncode == 2
    line = proc.stderr.strip()
    assert "\n" not in line and "stages.ingest" in line and "force=true" in line
    assert json.loads(str(np.load(back / "simulate" / "trajectories.npz")["__provenance__"]))["stage"] == "ingest"


def test_design_and_evaluate_run_on_the_ingested_flights_vehicle(round_trip):
    _, back = round_trip
    short = ["evaluate.horizons=[50]", "evaluate.windows_per_flight=2", "evaluate.max_horizon=60",
             "evaluate.closed_loop_duration=1.0", "evaluate.score_after=0.2", "evaluate.hover_recovery.n_trials=2",
             "evaluate.hover_recovery.duration=1.0", "evaluate.n_bootstrap=50", "evaluate.figures=false",
             "controller=[pid]"]
    # A vehicle config that is not the flights' vehicle changes nothing downstream of them.
    run("design", back, *TINY, "vehicle.mass=0.5")
    proc = run("evaluate", back, *TINY, *short, "vehicle.mass=0.5")
    assert "windows on 2 flights" in proc.stderr + proc.stdout
    rows = list(csv.DictReader(open(back / "evaluate" / "nrmse.csv")))
    assert {"median", "blown_up"} <= set(rows[0])


def test_a_px4_ulog_comes_in_in_our_conventions(tmp_path):
    root = tmp_path / "ulog"
    mixer = px4_mixer(0.086, 0.013).tolist()
    run("ingest", root, "ingest=ulog", f"ingest.files=[{SAMPLES}/px4/helix.ulg]", f"ingest.input.thrust_max={THRUST_MAX}",
        f"ingest.input.mixer={json.dumps(mixer).replace(' ', '')}", "cache=false")
    got = np.load(root / "simulate" / "trajectories.npz")
    sim = tmp_path / "sim"
    run("simulate", sim, *FLIGHTS, "cache=false")
    want = np.load(sim / "simulate" / "trajectories.npz")
    # The log holds float32: about 1e-7 relative (positions of a few metres: 2.4e-7 m).
    np.testing.assert_allclose(got["x"][0], want["x"][0], rtol=0, atol=5e-7)
    np.testing.assert_allclose(got["u"][0], want["u"][0], rtol=0, atol=1e-7)
    record = json.loads(str(got["params"]))
    # Our simulator has no drag: the hover-thrust fit recovers the mass (0.18 kg) to float32 level.
    assert record["mass"] == pytest.approx(0.18, rel=1e-5) and "mass" in record["estimated"]
    assert record["inertia"] is None and record["arm_length"] == pytest.approx(0.086, rel=1e-15)
    # Closed-loop scoring needs the inertia the log does not hold: one line naming the key.
    for stage in ("lift", "identify", "design"):
        run(stage, root, "cache=false", "experiment=paper")
    proc = run("evaluate", root, "cache=false", "experiment=paper", check=False)
    assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0
    assert "vehicle inertia unknown" in proc.stderr and "ingest.vehicle.inertia" in proc.stderr
    modes = (root / "design" / "modes.md").read_text()
    assert "true vehicle" not in modes


@pytest.mark.parametrize("source, override, says", [
    ("ros2", "ingest.ros2.input=/fmu/out/actuator_motors", "no topic /fmu/out/actuator_motors (ingest.ros2.input)"),
    ("ros2", "ingest.ros2.input_field=control", "has no field 'control'"),
    ("ulog", "ingest.ulog.odometry=vehicle_odometry_missing", "no topic vehicle_odometry_missing (ingest.ulog.odometry)"),
    ("ulog", "ingest.ulog.input=vehicle_odometry", "topic vehicle_odometry (ingest.ulog.input) has no field 'control[0]'"),
])
def test_a_missing_topic_or_field_is_one_line_naming_it(tmp_path, source, override, says):
    path = SAMPLES / ("ros2/train.mcap" if source == "ros2" else "px4/helix.ulg")
    proc = run("ingest", tmp_path, f"ingest={source}", f"ingest.files=[{path}]", override, "cache=false", check=False)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().count("\n") == 0 and says in proc.stderr, proc.stderr
    assert not (tmp_path / "simulate").exists()


def test_csv_with_scalar_last_quaternions_and_ragged_rates(tmp_path):
    sim = tmp_path / "sim"
    run("simulate", sim, *FLIGHTS, "cache=false")
    want = np.load(sim / "simulate" / "trajectories.npz")
    t, x, u = want["t"], want["x"][0], want["u"][0]
    path = tmp_path / "flight.csv"
    with open(path, "w", newline="") as fh:
        out = csv.writer(fh)
        out.writerow(["time", "x", "y", "z", "vx", "vy", "vz", "qx", "qy", "qz", "qw", "wx", "wy", "wz", "m0", "m1", "m2", "m3"])
        for i in range(t.size):
            thrust = [repr(float(v)) for v in u[i]] if i < u.shape[0] else [""] * 4
            q = x[i, 6:10]
            out.writerow([repr(float(t[i])), *map(repr, x[i, 0:6].tolist()), *map(repr, [float(q[1]), float(q[2]), float(q[3]), float(q[0])]),
                          *map(repr, x[i, 10:13].tolist()), *thrust])
    columns = ("{time:[time],position:[x,y,z],velocity:[vx,vy,vz],attitude:[qx,qy,qz,qw],"
               "angular_velocity:[wx,wy,wz],input:[m0,m1,m2,m3]}")
    root = tmp_path / "csv"
    run("ingest", root, "ingest=csv", f"ingest.files=[{path}]", f"ingest.csv.columns={columns}",
        "ingest.conventions.quaternion=xyzw", "ingest.vehicle.mass=0.18", "cache=false")
    got = np.load(root / "simulate" / "trajectories.npz")
    np.testing.assert_array_equal(got["x"][0], x)
    np.testing.assert_array_equal(got["u"][0], u)


def test_the_committed_samples_are_what_the_project_makes(tmp_path):
    make(tmp_path)
    for rel in ("ros2/train.mcap", "ros2/test.mcap", "px4/helix.ulg"):
        assert (tmp_path / rel).read_bytes() == (SAMPLES / rel).read_bytes(), rel
        assert (SAMPLES / rel).stat().st_size < 200_000


_POSE_STAMPED = """std_msgs/Header header
geometry_msgs/Pose pose
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: geometry_msgs/Pose
geometry_msgs/Point position
geometry_msgs/Quaternion orientation
================================================================================
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z
================================================================================
MSG: geometry_msgs/Quaternion
float64 x
float64 y
float64 z
float64 w"""
_TWIST_STAMPED = """std_msgs/Header header
geometry_msgs/Twist twist
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: geometry_msgs/Twist
geometry_msgs/Vector3 linear
geometry_msgs/Vector3 angular
================================================================================
MSG: geometry_msgs/Vector3
float64 x
float64 y
float64 z"""


def test_pose_twist_and_px4_actuator_motors_at_their_own_rates(tmp_path):
    """A bag as a PX4 + ROS 2 stack might record it: PoseStamped and TwistStamped (world-frame
    velocity) stamped by their headers, px4_msgs/ActuatorMotors (float32 commands, microsecond
    ``timestamp``, no header) at 2.5x the rate."""
    from mcap.writer import Writer
    from mcap_ros2._dynamic import serialize_dynamic

    from pipeline.ingest_ros2 import DEFINITIONS

    sim = tmp_path / "sim"
    run("simulate", sim, *FLIGHTS, "cache=false")
    want = np.load(sim / "simulate" / "trajectories.npz")
    t, x, u = want["t"], want["x"][0], want["u"][0]
    thrust_max = 0.8829
    path = tmp_path / "px4.mcap"
    kinds = {"/pose": ("geometry_msgs/msg/PoseStamped", _POSE_STAMPED),
             "/twist": ("geometry_msgs/msg/TwistStamped", _TWIST_STAMPED),
             "/fmu/out/actuator_motors": ("px4_msgs/msg/ActuatorMotors", DEFINITIONS["px4_msgs/msg/ActuatorMotors"])}
    with open(path, "wb") as fh:
        writer = Writer(fh)
        writer.start(profile="ros2", library="test")
        channels, encode = {}, {}
        for topic, (kind, text) in kinds.items():
            channels[topic] = writer.register_channel(topic, "cdr", writer.register_schema(kind, "ros2msg", text.encode()))
            encode[topic] = serialize_dynamic(kind, text)[kind]
        messages = []
        for i, ti in enumerate(t):
            ns = 10**9 + int(round(ti * 1e9))
            header = {"stamp": {"sec": ns // 10**9, "nanosec": ns % 10**9}, "frame_id": "map"}
            q = x[i, 6:10]
            messages.append((ns, "/pose", {"header": header, "pose": {
                "position": dict(zip("xyz", map(float, x[i, 0:3]))),
                "orientation": dict(zip("wxyz", map(float, q)))}}))
            messages.append((ns, "/twist", {"header": header, "twist": {
                "linear": dict(zip("xyz", map(float, x[i, 3:6]))), "angular": dict(zip("xyz", map(float, x[i, 10:13])))}}))
            if i < u.shape[0]:
                for extra_us in (0, 4000):  # the command repeated 4 ms later: a second, faster stream
                    control = [float(c) for c in np.float32(u[i] / thrust_max)] + [float("nan")] * 8
                    messages.append((ns + 1000 * extra_us, "/fmu/out/actuator_motors", {
                        "timestamp": ns // 1000 + extra_us, "timestamp_sample": ns // 1000 + extra_us,
                        "reversible_flags": 0, "control": control}))
        for ns, topic, msg in sorted(messages, key=lambda m: m[0]):
            writer.add_message(channels[topic], ns, encode[topic](msg), ns)
        writer.finish()
    root = tmp_path / "px4"
    run("ingest", root, "ingest=ros2", f"ingest.files=[{path}]", "ingest.ros2.odometry=null", "ingest.ros2.pose=/pose",
        "ingest.ros2.twist=/twist", "ingest.ros2.input=/fmu/out/actuator_motors", "ingest.ros2.input_field=control",
        "ingest.conventions.velocity_frame=world", "ingest.input.kind=normalized", f"ingest.input.thrust_max={thrust_max}",
        "cache=false")
    got = np.load(root / "simulate" / "trajectories.npz")
    np.testing.assert_allclose(got["x"][0], x, rtol=0, atol=1e-15)
    np.testing.assert_allclose(got["u"][0], u, rtol=0, atol=1e-7)  # float32 commands


def test_a_ulog_with_local_position_attitude_and_rates_at_their_own_rates(tmp_path):
    from samples import px4_columns
    from ulog_writer import write_ulog

    sim = tmp_path / "sim"
    run("simulate", sim, *FLIGHTS, "cache=false")
    want = np.load(sim / "simulate" / "trajectories.npz")
    record = json.loads(str(want["params"]))
    params = QuadrotorParams(**{k: record[k] for k in ("mass", "inertia", "arm_length", "c_tau", "gravity")})
    topics = px4_columns(want["t"], want["x"][0], want["u"][0], params)
    odom = topics["vehicle_odometry"][1]
    us = odom["timestamp"]
    # Body rates at twice the rate: the extra samples halfway, linearly interpolated (so the grid
    # points' values are what resampling must give back).
    mid = (us[:-1] + us[1:]) // 2
    rates = np.concatenate([odom["angular_velocity"], 0.5 * (odom["angular_velocity"][:-1] + odom["angular_velocity"][1:])])
    order = np.argsort(np.concatenate([us, mid]), kind="stable")
    ts = [("uint64_t", "timestamp", 1)]
    write_ulog(str(tmp_path / "split.ulg"), {
        "vehicle_local_position": (ts + [("float", f, 1) for f in ("x", "y", "z", "vx", "vy", "vz")],
                                   {"timestamp": us, **dict(zip(("x", "y", "z"), odom["position"].T)),
                                    **dict(zip(("vx", "vy", "vz"), odom["velocity"].T))}),
        "vehicle_attitude": (ts + [("float", "q", 4)], {"timestamp": us, "q": odom["q"]}),
        "vehicle_angular_velocity": (ts + [("float", "xyz", 3)],
                                     {"timestamp": np.concatenate([us, mid])[order], "xyz": rates[order]}),
        "actuator_motors": topics["actuator_motors"],
    })
    mixer = json.dumps(px4_mixer(0.086, 0.013).tolist()).replace(" ", "")
    root = tmp_path / "ulog"
    run("ingest", root, "ingest=ulog", f"ingest.files=[{tmp_path}/split.ulg]", "ingest.ulog.odometry=null",
        f"ingest.input.thrust_max={THRUST_MAX}", f"ingest.input.mixer={mixer}", "cache=false")
    got = np.load(root / "simulate" / "trajectories.npz")
    np.testing.assert_allclose(got["x"][0], want["x"][0], rtol=0, atol=5e-7)
    np.testing.assert_allclose(got["u"][0], want["u"][0], rtol=0, atol=1e-7)


def test_references_from_flat_outputs_match_the_analytic_ones(round_trip):
    """The references of a recording are rebuilt from its flat outputs; rebuilt from the simulator's
    analytic references' own positions and headings they must give those references back."""
    from pipeline.ingest import flat_reference

    ours, _ = round_trip
    a = np.load(ours / "simulate" / "trajectories.npz")
    record = json.loads(str(a["params"]))
    params = QuadrotorParams(**{k: record[k] for k in ("mass", "inertia", "arm_length", "c_tau", "gravity")})
    ref = flat_reference(a["x_ref"], record["dt"], params, 21)
    err = np.abs(ref.x - a["x_ref"])
    assert err[..., 0:3].max() < 1e-6 and err[..., 3:6].max() < 1e-4
    # rad/s: at most 0.07 (a turning heading's rate at the ends), 0.02 RMS.
    assert err[..., 10:13].max() < 0.1 and np.sqrt(np.mean(err[..., 10:13] ** 2)) < 0.02
    assert np.abs(ref.u - a["u_ref"]).max() < 5e-3  # N
