"""``ingest``: flights recorded elsewhere (ROS 2 bag, PX4 ULog, CSV) as ``simulate/trajectories.npz``.

Writes the file ``simulate`` writes, with the same keys, so ``lift``, ``identify``, ``design`` and
``evaluate`` run on the recorded flights unchanged (docs/ingest.md). Its provenance holds the
sha256 of every source file; ``simulate`` refuses to overwrite it without ``force=true``.

    python -m stages.ingest ingest=ros2 ingest.files=[flight.mcap] ingest.test_every=4
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from omegaconf import DictConfig

from pipeline.dynamics import QuadrotorParams
from pipeline.errors import ConfigError, DataError
from pipeline.ingest import READERS, SMOOTHING_DEGREE, Conventions, Cutting, InputMap, estimate_hover, flat_reference, read_source, resample, to_canonical
from pipeline.vehicle import VEHICLE_FIELDS, unknown_fields
from stages._runner import StageRun, config_section, hydra_entry, section


def _files(cfg: dict) -> list[tuple[str, str]]:
    return [(str(p), "train") for p in cfg["files"]] + [(str(p), "test") for p in cfg["test_files"]]


def sources(run_cfg: DictConfig) -> dict[str, str]:
    """The source files, hashed into the stage's provenance and fingerprint."""
    return {f"{split}:{path}": path for path, split in _files(section(run_cfg, "ingest"))}


def configure(run_cfg: DictConfig) -> tuple[Conventions, InputMap, Cutting]:
    """Conventions, input map and cutting of the config, every value checked."""
    if run_cfg.get("ingest") is None:
        raise ConfigError("ingest", f"no source chosen: pass ingest={'|'.join(READERS)} and ingest.files=[...]")
    cfg = section(run_cfg, "ingest")
    with config_section("ingest"):
        if cfg["source"] not in READERS:
            raise ConfigError("source", f"unknown source {cfg['source']!r}; valid: {', '.join(READERS)}")
        if not cfg["files"]:
            raise ConfigError("files", "lists no recording to train on")
        with config_section("conventions"):
            conv = Conventions.from_config(cfg["conventions"])
        with config_section("input"):
            inputs = InputMap.from_config(cfg["input"])
        cut = Cutting(float(cfg["dt"]), float(cfg["flight_duration"]), float(cfg["max_gap"]), float(cfg["max_jump"]),
                      float(cfg["max_attitude_jump"]))
        cut.validate()
        if isinstance(cfg["test_every"], bool) or cfg["test_every"] < 0:
            raise ConfigError("test_every", f"must be an integer >= 0, got {cfg['test_every']!r}")
        window = cfg["reference_window"]
        if isinstance(window, bool) or window < SMOOTHING_DEGREE + 2 or window % 2 == 0 or window > cut.n_steps + 1:
            raise ConfigError("reference_window", f"must be an odd integer in [{SMOOTHING_DEGREE + 2}, "
                              f"{cut.n_steps + 1}] (steps of a flight), got {window!r}")
        vehicle = cfg["vehicle"]
        unknown = sorted(set(vehicle) - {*VEHICLE_FIELDS, "hover_input"})
        if unknown:
            raise ConfigError(f"vehicle.{unknown[0]}", f"unknown key; valid: {', '.join(VEHICLE_FIELDS)}, hover_input")
        for key in ("mass", "arm_length", "c_tau", "gravity"):
            value = vehicle.get(key)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ConfigError(f"vehicle.{key}", f"must be null or a finite number > 0, got {value}")
        if vehicle.get("gravity") is None:
            raise ConfigError("vehicle.gravity", "must be given (m/s^2)")
        if vehicle.get("hover_input") is not None and len(vehicle["hover_input"]) != 4:
            raise ConfigError("vehicle.hover_input", f"must be null or 4 numbers, got {vehicle['hover_input']!r}")
    return conv, inputs, cut


def _vehicle(cfg: dict, from_files: dict, inputs: InputMap, x: np.ndarray, u: np.ndarray,
             dt: float) -> tuple[dict, dict]:
    """The vehicle record: the config's values, else the files' own, else estimated from ``x``, ``u``
    (training flights); and what was estimated."""
    given = cfg["vehicle"]
    record = {k: given.get(k) if given.get(k) is not None else from_files.get(k) for k in VEHICLE_FIELDS}
    estimated: dict = {}
    geometry = inputs.geometry()
    if geometry is not None:
        # The thrusts were mapped onto an X layout with this geometry (InputMap.thrusts).
        record["arm_length"], record["c_tau"] = geometry
        estimated["arm_length, c_tau"] = "from input.mixer"
    ratio, residual = estimate_hover(x, u, dt, float(record["gravity"]))
    if record["mass"] is None and inputs.in_newtons:
        record["mass"] = ratio
        estimated["mass"] = f"hover thrust fit, relative residual {residual:.3g}"
    if given.get("hover_input") is not None:
        hover = [float(v) for v in given["hover_input"]]
    elif record["mass"] is not None and inputs.in_newtons:
        hover = [record["mass"] * record["gravity"] / 4.0] * 4
    else:
        hover = [ratio * record["gravity"] / 4.0] * 4
        estimated["hover_input"] = f"hover input fit, relative residual {residual:.3g}"
    if record.get("motor_thrust_max") is None and record["mass"] is not None:
        record["motor_thrust_max"] = record["mass"] * record["gravity"] / 2.0
    return {**record, "hover_input": hover}, estimated


def body(run: StageRun) -> str:
    conv, inputs, cut = configure(run.cfg)
    cfg = section(run.cfg, "ingest")
    xs, us, labels, splits, describe, from_files = [], [], [], [], [], {}
    counted = 0
    for path, split in _files(cfg):
        streams = read_source(cfg["source"], path, cfg)
        for key, value in streams.vehicle.items():
            from_files.setdefault(key, value)
        flights = resample(to_canonical(streams, conv), cut)
        stem = Path(path).stem
        for j, (x, u_raw, t0) in enumerate(flights):
            held = split == "test" or (cfg["test_every"] > 0 and counted % cfg["test_every"] == cfg["test_every"] - 1)
            counted += split == "train"
            xs.append(x)
            us.append(inputs.thrusts(u_raw, conv.body))
            splits.append("test" if held else "train")
            labels.append(f"{splits[-1]}/{stem}/{j}")
            describe.append({"family": stem, "yaw_mode": "recorded", "source": path, "start": t0})
    if not xs:
        raise DataError(f"no gap-free piece of {cut.flight_duration} s in {', '.join(p for p, _ in _files(cfg))} "
                        f"(ingest.flight_duration, ingest.max_gap, ingest.max_jump)")
    x, u = np.stack(xs), np.stack(us)
    if not np.all(np.isfinite(x)) or not np.all(np.isfinite(u)):
        raise DataError("ingested flights hold NaN or inf values")
    train = np.array(splits) == "train"
    if not train.any():
        raise DataError("every ingested flight is held out (ingest.test_every, ingest.test_files): none to train on")
    vehicle, estimated = _vehicle(cfg, from_files, inputs, x[train], u[train], cut.dt)
    complete = not unknown_fields(vehicle)
    # The reference states need only gravity; the feedforward thrusts need the whole vehicle, and
    # without it they are the hover input (the stand-in's other parameters shape nothing kept).
    stand_in = {k: vehicle[k] for k in VEHICLE_FIELDS} if complete else {"gravity": vehicle["gravity"]}
    reference = flat_reference(x, cut.dt, QuadrotorParams(**stand_in), int(cfg["reference_window"]))
    u_ref = reference.u if complete else np.broadcast_to(np.asarray(vehicle["hover_input"]), reference.u.shape)
    meta = {
        **vehicle, "dt": cut.dt, "duration": cut.flight_duration, "input_unit": "N" if inputs.in_newtons else "command",
        "estimated": estimated, "source": cfg["source"], "conventions": cfg["conventions"], "input": cfg["input"],
        "reference": "recorded flat outputs (position, heading), differentiated by local polynomial fits; feedforward "
                     + ("by flatness" if complete else "the hover input (vehicle not fully known)"),
        "flights": describe,
    }
    run.save_npz("trajectories.npz", {
        "t": reference.t, "x": x, "u": u, "x_ref": reference.x, "acc_ref": reference.acc, "jerk_ref": reference.jerk,
        "u_ref": np.ascontiguousarray(u_ref), "split": np.array(splits), "labels": np.array(labels),
        "family": np.array([d["family"] for d in describe]), "yaw_mode": np.array([d["yaw_mode"] for d in describe]),
        "params": json.dumps(meta, sort_keys=True),
    })
    unknown = unknown_fields(vehicle)
    return (f"{len(labels)} flights ({int(train.sum())} train, {int((~train).sum())} test) of {cut.n_steps} steps "
            f"from {len(_files(cfg))} {cfg['source']} file(s); vehicle: "
            + (f"{', '.join(unknown)} unknown" if unknown else "complete")
            + (f"; estimated {', '.join(estimated)}" if estimated else ""))


body.sources = sources  # type: ignore[attr-defined]

main = hydra_entry(("ingest",), {"ingest": body}, {"ingest": configure})

if __name__ == "__main__":
    main()
