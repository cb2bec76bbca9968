"""``rotorpy``: our references flown in rotorpy's vehicle, written as ROS 2 bags.

Writes ``rotorpy/train.mcap`` and ``rotorpy/test.mcap``: nav_msgs/Odometry on ``/odom``, the rotor
speeds (rad/s) on ``/rotor_speeds`` (applied: at the start of each step) and ``/rotor_speeds_cmd``
(commanded), the vehicle's rigid body as the bag's metadata. The flights come into the pipeline as
any recording does:

    python -m stages.rotorpy rotorpy=hummingbird artifacts_dir=/tmp/rp
    python -m stages.ingest ingest=rotorpy ingest.files=[/tmp/rp/rotorpy/train.mcap] \\
        ingest.test_files=[/tmp/rp/rotorpy/test.mcap] artifacts_dir=/tmp/rp

The references are those ``simulate`` would fly (its families, splits, duration, dt and seed).
Needs the optional ``rotorpy`` extra (requirements-rotorpy.lock).
"""

from __future__ import annotations

import math

import numpy as np
from omegaconf import DictConfig

from pipeline.errors import ConfigError
from pipeline.ingest_ros2 import bag_bytes
from stages._runner import StageRun, config_section, hydra_entry, section
from stages.simulate import _DITHER_STREAM, _flight_set


def configure(run_cfg: DictConfig) -> dict:
    """The rotorpy section, checked (and the extra's presence)."""
    if run_cfg.get("rotorpy") is None:
        raise ConfigError("rotorpy", "no vehicle chosen: pass rotorpy=hummingbird")
    cfg = section(run_cfg, "rotorpy")
    try:
        from pipeline.rotorpy_flights import VEHICLES
    except ImportError as exc:
        raise ConfigError("rotorpy", f"needs the optional `rotorpy` extra (pip install -c requirements.lock "
                          f"-r requirements-rotorpy.lock): {exc}") from None
    with config_section("rotorpy"):
        if cfg["vehicle"] not in VEHICLES:
            raise ConfigError("vehicle", f"unknown vehicle {cfg['vehicle']!r}; valid: {', '.join(VEHICLES)}")
        if cfg["tau_m"] is not None and not (math.isfinite(cfg["tau_m"]) and cfg["tau_m"] > 0):
            raise ConfigError("tau_m", f"must be null or > 0 s, got {cfg['tau_m']}")
        if not 0.0 <= cfg["dither"] < 1.0:
            raise ConfigError("dither", f"must be in [0, 1), got {cfg['dither']}")
        if isinstance(cfg["hold_steps"], bool) or cfg["hold_steps"] < 1:
            raise ConfigError("hold_steps", f"must be an integer >= 1, got {cfg['hold_steps']!r}")
        if len(cfg["wind"]) != 3:
            raise ConfigError("wind", f"must be 3 numbers (m/s), got {cfg['wind']!r}")
    return cfg


def body(run: StageRun) -> str:
    from pipeline.rotorpy_flights import fly, our_params, vehicle_params

    cfg = configure(run.cfg)
    sim = section(run.cfg, "simulate")
    quad = vehicle_params(cfg["vehicle"])
    if cfg["tau_m"] is not None:
        quad["tau_m"] = float(cfg["tau_m"])
    params = our_params(quad)
    seed = int(run.cfg.seed)
    rng = np.random.default_rng(np.random.SeedSequence([seed, _DITHER_STREAM]))
    summary = []
    for split in ("train", "test"):
        with config_section("simulate"):
            reference = _flight_set(sim, split, params, seed)
        x, applied, commanded = fly(reference, float(sim["dt"]), quad, bool(cfg["aero"]), float(cfg["dither"]),
                                    int(cfg["hold_steps"]), np.full(reference.n_flights, split == "train"), rng,
                                    np.asarray(cfg["wind"], dtype=np.float64))
        run.write_bytes(f"{split}.mcap", bag_bytes(reference.t, x, {"/rotor_speeds": applied,
                                                                    "/rotor_speeds_cmd": commanded}, params.to_dict()))
        summary.append(f"{reference.n_flights} {split}")
    return f"{' and '.join(summary)} flights in rotorpy's {cfg['vehicle']} written as ROS 2 bags"


main = hydra_entry(("rotorpy",), {"rotorpy": body}, {"rotorpy": configure})

if __name__ == "__main__":
    main()
