"""``simulate``: PD-tracked helical flights of the 6-DOF quadrotor.

Writes ``simulate/trajectories.npz`` and ``simulate/trajectories.mcap`` (see README, Artifacts).
"""

from __future__ import annotations

import json
import math

import numpy as np
from omegaconf import DictConfig

from pipeline import artifacts, recording
from pipeline.controllers import Excitation, GeometricPD
from pipeline.dynamics import QuadrotorParams
from pipeline.errors import ConfigError
from pipeline.noise import MeasurementNoise
from pipeline.simulation import simulate
from pipeline.trajectories import Reference, sample_references
from stages._runner import StageRun, config_section, hydra_entry, section


def vehicle_params(cfg: DictConfig) -> QuadrotorParams:
    """The validated vehicle parameters of the config."""
    with config_section("vehicle"):
        params = QuadrotorParams(**section(cfg, "vehicle"))
        params.validate()
    return params


def _flights(cfg: dict, params: QuadrotorParams, rng: np.random.Generator, n: int) -> Reference:
    return sample_references(
        cfg["family"], n, rng, duration=cfg["duration"], dt=cfg["dt"], params=params,
        yaw_mode=cfg["yaw_mode"], **cfg.get(cfg["family"], {}),
    )


def _references(cfg: dict, params: QuadrotorParams, rng: np.random.Generator, n: int) -> Reference:
    try:
        return _flights(cfg, params, rng, n)
    except ConfigError as err:
        # Range errors name the family's own key (`radius`); it lives under `simulate.helix`.
        if err.key in cfg.get(cfg["family"], {}):
            raise err.prefixed(cfg["family"]) from None
        raise


def configure(run_cfg: DictConfig) -> tuple[QuadrotorParams, GeometricPD, Excitation]:
    """Vehicle, data controller and excitation of the config, every value checked."""
    cfg = section(run_cfg, "simulate")
    params = vehicle_params(run_cfg)
    with config_section("simulate"):
        if not math.isfinite(cfg["dt"]):
            raise ConfigError("dt", f"must be finite, got {cfg['dt']}")
        if not cfg["dt"] > 0:
            raise ConfigError("dt", f"must be > 0, got {cfg['dt']}")
        if cfg["n_trajectories"] < 1:
            raise ConfigError("n_trajectories", f"must be >= 1, got {cfg['n_trajectories']}")
        if cfg["n_test_trajectories"] < 0:
            raise ConfigError("n_test_trajectories", f"must be >= 0, got {cfg['n_test_trajectories']}")
        with config_section("pd"):
            controller = GeometricPD(params, **cfg["pd"])
            controller.validate()
        with config_section("excitation"):
            excitation = Excitation(**cfg["excitation"])
            excitation.validate()
        with config_section("measurement_noise"):
            MeasurementNoise(**cfg["measurement_noise"]).validate()
        _references(cfg, params, np.random.default_rng(0), 0)  # family, ranges, yaw mode, duration
    return params, controller, excitation


def body(run: StageRun) -> str:
    cfg = section(run.cfg, "simulate")
    params, controller, excitation = configure(run.cfg)
    with config_section("simulate"):
        # Train and test flights come from independent streams of one seed, so adding test
        # flights never changes the training data.
        train_seq, test_seq = np.random.SeedSequence(int(run.cfg.seed)).spawn(2)
        train_rng, test_rng = np.random.default_rng(train_seq), np.random.default_rng(test_seq)
        refs = [_references(cfg, params, train_rng, cfg["n_trajectories"])]
        if cfg["n_test_trajectories"]:
            refs.append(_references(cfg, params, test_rng, cfg["n_test_trajectories"]))
    splits = ["train"] * cfg["n_trajectories"] + ["test"] * cfg["n_test_trajectories"]
    labels = [f"{s}/{i}" for s, n in (("train", cfg["n_trajectories"]), ("test", cfg["n_test_trajectories"]))
              for i in range(n)]
    reference = Reference(
        t=refs[0].t, **{k: np.concatenate([getattr(r, k) for r in refs]) for k in ("x", "acc", "jerk", "u")},
        describe=[d for r in refs for d in r.describe],
    )
    # Only training flights are excited (from their own stream of the seed, so switching it on
    # changes neither the helices nor the held-out flights): every experiment with the same seed
    # is then scored on the same test flights, flown by the paper's protocol.
    dither_rng = np.random.default_rng(np.random.SeedSequence(int(run.cfg.seed)).spawn(3)[2])
    flown = [simulate(params, controller, ref, cfg["dt"], excitation=exc, rng=dither_rng,
                      labels=labs, progress=run.progress)
             for ref, exc, labs in zip(refs, (excitation, None), (labels[:cfg["n_trajectories"]],
                                                                 labels[cfg["n_trajectories"]:]))]
    x = np.concatenate([f[0] for f in flown])
    u = np.concatenate([f[1] for f in flown])
    # Noise on the recorded training states only (own seed stream; the flights stay clean and the
    # held-out flights are scored noise-free).
    n_train = cfg["n_trajectories"]
    x[:n_train] = MeasurementNoise(**cfg["measurement_noise"]).apply(
        x[:n_train], np.random.default_rng(np.random.SeedSequence(int(run.cfg.seed)).spawn(4)[3]))
    meta = {
        **params.to_dict(), "dt": cfg["dt"], "duration": cfg["duration"], "family": cfg["family"],
        "yaw_mode": cfg["yaw_mode"], "controller": {"name": "geometric_pd", **controller.gains()},
        "excitation": cfg["excitation"], "flights": reference.describe,
    }
    run.save_npz("trajectories.npz", {
        "t": reference.t, "x": x, "u": u, "x_ref": reference.x, "acc_ref": reference.acc,
        "jerk_ref": reference.jerk, "u_ref": reference.u, "split": np.array(splits),
        "labels": np.array(labels), "params": json.dumps(meta, sort_keys=True),
    })
    if cfg["mcap"]:  # sweeps may switch it off: writing it is most of this stage's time
        flights = recording.flights(reference.t, x, reference.x, u, labels)
        run.write_mcap("trajectories.mcap", flights.channels, flights.messages,
                       metadata={"config": artifacts.json_record(section(run.cfg, "simulate"))})
    n_steps = u.shape[0] * u.shape[1]
    return (f"{len(labels)} flights ({cfg['n_trajectories']} train, {cfg['n_test_trajectories']} test), "
            f"{n_steps:,} steps")


main = hydra_entry(("simulate",), {"simulate": body}, {"simulate": configure})

if __name__ == "__main__":
    main()
