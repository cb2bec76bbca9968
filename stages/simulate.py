"""``simulate``: PD-tracked helical flights of the 6-DOF quadrotor.

Writes ``simulate/trajectories.npz`` and ``simulate/trajectories.mcap`` (see docs/reliability.md#artifacts).
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
from omegaconf import DictConfig

from pipeline import artifacts, recording
from pipeline.controllers import Excitation, GeometricPD
from pipeline.dynamics import QuadrotorParams
from pipeline.errors import ConfigError
from pipeline.noise import MeasurementNoise
from pipeline.simulation import fly
from pipeline.world import World
from pipeline.trajectories import FlightCase, Reference, flight_cases, sample_flight_set, time_grid
from stages._runner import StageRun, config_section, hydra_entry, section
from stages._settings import vehicle_params, world_of


# Seed streams of the training and held-out flights (sample_flight_set) and of the dither.
_STREAMS = {"train": 1, "test": 2}
_DITHER_STREAM = 3
_NOISE_STREAM = 4
_WORLD_STREAM = 5
#: What ``simulate.record_input`` may name.
RECORD_INPUTS = ("commanded", "rotor")


def _cases(cfg: dict, split: str) -> list[FlightCase]:
    spec = cfg[split]
    try:
        return flight_cases(cfg["families"], spec["families"], spec["yaw_modes"], spec["n_per_case"],
                            spec.get("counts"))
    except ConfigError as err:
        # A family definition's own keys live under simulate.families, not under the split.
        raise err if err.key.startswith("families.") else err.prefixed(split) from None


def _flight_set(cfg: dict, split: str, params: QuadrotorParams, seed: int) -> Reference:
    return sample_flight_set(_cases(cfg, split), seed, _STREAMS[split], cfg["duration"], cfg["dt"], params,
                             cfg["yaw"]["sweep_rate"])


def configure(run_cfg: DictConfig) -> tuple[QuadrotorParams, GeometricPD, Excitation]:
    """Vehicle, data controller and excitation of the config, every value checked."""
    cfg = section(run_cfg, "simulate")
    params = vehicle_params(run_cfg)
    with config_section("simulate"):
        if not math.isfinite(cfg["dt"]):
            raise ConfigError("dt", f"must be finite, got {cfg['dt']}")
        if not cfg["dt"] > 0:
            raise ConfigError("dt", f"must be > 0, got {cfg['dt']}")
        time_grid(cfg["duration"], cfg["dt"])
        per_case = cfg["mcap_flights_per_case"]
        if per_case is not None and (isinstance(per_case, bool) or per_case < 0):
            raise ConfigError("mcap_flights_per_case", f"must be an integer >= 0 or null (all), got {per_case!r}")
        try:
            recording.record_every(cfg["mcap_period"], cfg["dt"])
        except ValueError as exc:
            raise ConfigError("mcap_period", str(exc)) from None
        n_train = sum(c.n for c in _cases(cfg, "train"))
        if n_train < 1:
            raise ConfigError("train.n_per_case", f"the training mixture has no flights ({n_train})")
        _cases(cfg, "test")
        with config_section("pd"):
            controller = GeometricPD(params, **cfg["pd"])
            controller.validate()
        with config_section("excitation"):
            excitation = Excitation(**cfg["excitation"])
            excitation.validate()
        with config_section("measurement_noise"):
            MeasurementNoise(**cfg["measurement_noise"]).validate()
        if cfg["record_input"] not in RECORD_INPUTS:
            raise ConfigError("record_input",
                              f"must be one of {', '.join(RECORD_INPUTS)}, got {cfg['record_input']!r}")
    world_of(run_cfg)
    with config_section("simulate"):
        # Family ranges and the sweep rate: one one-step flight per case.
        sample_flight_set([dataclasses.replace(c, n=1) for c in _cases(cfg, "train") + _cases(cfg, "test")],
                          0, 0, cfg["dt"], cfg["dt"], params, cfg["yaw"]["sweep_rate"])
    return params, controller, excitation


def body(run: StageRun) -> str:
    cfg = section(run.cfg, "simulate")
    params, controller, excitation = configure(run.cfg)
    world = world_of(run.cfg)
    seed = int(run.cfg.seed)
    with config_section("simulate"):
        # Every flight has its own seed stream (sample_flight_set), so adding flights or cases
        # never changes the others.
        refs = [_flight_set(cfg, split, params, seed) for split in ("train", "test")]
    splits = [s for s, r in zip(("train", "test"), refs) for _ in range(r.n_flights)]
    describe = [d for r in refs for d in r.describe]
    counters: dict[tuple[str, str, str], int] = {}
    labels = []
    for s, d in zip(splits, describe):
        key = (s, d["family"], d["yaw_mode"])
        labels.append(f"{s}/{d['family']}/{d['yaw_mode']}/{counters.setdefault(key, 0)}")
        counters[key] += 1
    reference = Reference(
        t=refs[0].t, **{k: np.concatenate([getattr(r, k) for r in refs]) for k in ("x", "acc", "jerk", "u")},
        describe=describe,
    )
    # Only training flights are excited (from their own stream of the seed, so switching it on
    # changes neither the references nor the held-out flights): every experiment with the same seed
    # is then scored on held-out flights flown by the paper's protocol.
    dither_rng = np.random.default_rng(np.random.SeedSequence([seed, _DITHER_STREAM]))
    n_train = refs[0].n_flights
    # One batch for both splits (the per-step cost is mostly per batch, not per flight). In a
    # non-ideal world the data controller flies on the measured state, and the record (``x``,
    # what identification reads) is the measured one; ``x_true`` keeps the truth.
    x_true, u, world_record = fly(params, controller, reference, cfg["dt"], excitation=excitation, rng=dither_rng,
                                  labels=labels, progress=run.progress, excited=np.arange(len(labels)) < n_train,
                                  world=world, world_seed=(seed, _WORLD_STREAM))
    x = x_true if world_record.x_measured is None else world_record.x_measured.copy()
    # Noise on the recorded training states only (own seed stream; the flights stay clean and the
    # held-out flights are scored noise-free).
    x[:n_train] = MeasurementNoise(**cfg["measurement_noise"]).apply(
        x[:n_train], np.random.default_rng(np.random.SeedSequence([seed, _NOISE_STREAM])))
    # A family's ``module`` is recorded only where one was named (a family defined outside the pipeline).
    families = {name: {k: v for k, v in spec.items() if not (k == "module" and v is None)}
                for name, spec in cfg["families"].items()}
    meta = {
        **params.to_dict(), "dt": cfg["dt"], "duration": cfg["duration"], "families": families,
        "train": cfg["train"], "test": cfg["test"], "yaw": cfg["yaw"],
        "controller": {"name": "geometric_pd", **controller.gains()},
        "excitation": cfg["excitation"], "flights": reference.describe,
    }
    # The ideal world's files are those of the rigid body alone, byte for byte.
    world_arrays = {}
    if not world.ideal:
        meta["world"] = section(run.cfg, "world")
        meta["record_input"] = cfg["record_input"]
        # ``u`` is what identification and prediction read: the commands, or the rotors' thrusts
        # (behind the latency and the motors' lag, which a model of the commands has to learn).
        world_arrays = {"x_true": x_true, "u_commanded": u, "u_applied": world_record.u_applied}
        if cfg["record_input"] == "rotor":
            u = world_record.u_applied
    # The MCAP is for looking at flights (Foxglove); every number is in the npz. Writing every
    # flight of a large envelope would dominate the whole pipeline's time. It is encoded and
    # written in a child process (with its progress bar) while this one writes the npz.
    if cfg["mcap"]:  # sweeps may switch it off
        per_case = cfg["mcap_flights_per_case"]
        keep = [j for j, label in enumerate(labels) if per_case is None or int(label.rsplit("/", 1)[1]) < per_case]

        def write_mcap() -> None:
            # /flight/<label>/state is the true state; a non-ideal world's sensors add
            # /flight/<label>/measured.
            every = recording.record_every(cfg["mcap_period"], cfg["dt"])
            flights = recording.flights(reference.t, x_true[keep], reference.x[keep], u[keep],
                                        [labels[j] for j in keep], every=every)
            if world_record.x_measured is not None:
                t_ns = artifacts.seconds_to_ns(reference.t)
                for j in keep:
                    flights += recording.states(f"/flight/{labels[j]}/measured", t_ns, world_record.x_measured[j],
                                                every=every)
            run.write_mcap("trajectories.mcap", flights.channels, flights.messages,
                           metadata={"config": artifacts.json_record(section(run.cfg, "simulate"))})

        run.write_aside(["trajectories.mcap"], write_mcap, progress=True)
    run.save_npz("trajectories.npz", {
        "t": reference.t, "x": x, "u": u, "x_ref": reference.x, "acc_ref": reference.acc,
        "jerk_ref": reference.jerk, "u_ref": reference.u, "split": np.array(splits),
        "labels": np.array(labels), "family": np.array([d["family"] for d in describe]),
        "yaw_mode": np.array([d["yaw_mode"] for d in describe]),
        "params": json.dumps(meta, sort_keys=True), **world_arrays,
    })
    n_steps = u.shape[0] * u.shape[1]
    n_test = len(labels) - n_train
    return f"{len(labels)} flights ({n_train} train, {n_test} test), {n_steps:,} steps"


main = hydra_entry(("simulate",), {"simulate": body}, {"simulate": configure})

if __name__ == "__main__":
    main()
