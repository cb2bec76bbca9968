"""rotorpy as a second simulator: its rotor layout in our terms, and its flights through ingest."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf
from rotorpy.vehicles.multirotor import Multirotor

from pipeline.dynamics import thrusts_to_wrench
from pipeline.ingest import InputMap, estimate_hover
from pipeline.rotorpy_flights import mixer, our_params, vehicle_params

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_ingest import run  # noqa: E402

REPO = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("name", ["hummingbird", "crazyflie"])
def test_rotor_speeds_map_to_thrusts_with_rotorpys_own_wrench(name):
    quad = vehicle_params(name)
    vehicle = Multirotor(quad, aero=False)
    speeds = np.random.default_rng(1).uniform(0.3, 0.9, size=(20, 4)) * quad["rotor_speed_max"]
    mapping = InputMap("rotor_speed", thrust_coefficient=quad["k_eta"], mixer=mixer(quad))
    ours = thrusts_to_wrench(mapping.thrusts(speeds, "flu"), our_params(quad))
    for w, wrench in zip(speeds, ours):
        force, moment = vehicle.compute_body_wrench(np.zeros(3), w, np.zeros(3))
        np.testing.assert_allclose(wrench, [force[2], *moment], rtol=1e-12, atol=1e-15)


def test_the_ingest_config_holds_the_hummingbirds_mixer():
    cfg = OmegaConf.load(REPO / "conf" / "ingest" / "rotorpy.yaml")
    quad = vehicle_params("hummingbird")
    np.testing.assert_allclose(np.array(cfg.input.mixer), mixer(quad), rtol=1e-15)
    assert cfg.input.thrust_coefficient == quad["k_eta"]


def test_flights_in_rotorpy_come_in_with_the_vehicle_and_its_hover(tmp_path):
    flights = ["experiment=paper", "simulate.duration=3.0", "simulate.train.families=[helix]",
               "simulate.train.yaw_modes=[zero]", "simulate.train.n_per_case=1", "simulate.test.families=[helix]",
               "simulate.test.yaw_modes=[zero]", "simulate.test.n_per_case=1", "cache=false"]
    run("rotorpy", tmp_path, "rotorpy=hummingbird", "rotorpy.aero=false", *flights)
    run("ingest", tmp_path / "in", "ingest=rotorpy", f"ingest.files=[{tmp_path}/rotorpy/train.mcap]",
        f"ingest.test_files=[{tmp_path}/rotorpy/test.mcap]", "ingest.flight_duration=3.0", *flights)
    data = np.load(tmp_path / "in" / "simulate" / "trajectories.npz")
    record = json.loads(str(data["params"]))
    # The bag's metadata holds the rigid body; the mass in it is what the config does not override...
    assert record["mass"] == 0.5 and record["inertia"] == [3.65e-3, 3.68e-3, 7.03e-3]
    # ...and the hover thrust fit on rotorpy's flights (aero off, 5 ms motor lag, dithered) finds it
    # from the recorded rotor speeds alone.
    train = data["split"] == "train"
    mass, residual = estimate_hover(data["x"][train], data["u"][train], 0.01, 9.81)
    assert mass == pytest.approx(0.5, rel=0.01) and residual < 0.02
