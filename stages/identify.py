"""``identify``: the lifted linear model z+ = A z + B u, x = C z, by EDMD with control (torch).

Reads the training snapshots of ``lift/lifted.npz``; writes ``identify/model.npz``. The method
is a config group, ``identify=ls|tls|l1|dmdc`` (``conf/identify/<method>.yaml``, each with its own
hyperparameters). ``identify=dmdc`` is the nominal DMDc baseline: least squares on the state coordinates
alone (identity observables), whatever the lift stage's observables were.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
from omegaconf import DictConfig

from pipeline import regression, schemas
from pipeline.errors import ConfigError, DataError
from pipeline.observables import Lifting
from stages._runner import StageRun, config_section, hydra_entry, section

METHODS: tuple[str, ...] = tuple(sorted(("dmdc",) + regression.METHODS))

LIFTED_SCHEMA = schemas.LIFTED


def configure(run_cfg: DictConfig) -> regression.FitParams:
    """The regression parameters of the config, every value checked (``dmdc`` fits by ``ls``)."""
    cfg = section(run_cfg, "identify")
    with config_section("identify"):
        if cfg["method"] not in METHODS:
            raise ConfigError("method", f"unknown method {cfg['method']!r}; valid: {', '.join(METHODS)}")
        own = cfg.get(cfg["method"]) or {}
        if cfg["method"] == "l1" and not own:
            raise ConfigError("l1", "missing: select the method as identify=l1, whose config "
                              "(conf/identify/l1.yaml) carries alpha, max_iter and tol")
        params = regression.FitParams(
            method="ls" if cfg["method"] == "dmdc" else cfg["method"], rtol=cfg["rtol"],
            rank=cfg["rank"], chunk_size=cfg["chunk_size"], device=cfg["device"],
            accumulate=cfg["accumulate"], **own,
        )
        params.validate()
    return params


def body(run: StageRun) -> str:
    method = section(run.cfg, "identify")["method"]
    params = configure(run.cfg)
    data, _ = run.load_npz("lift/lifted.npz", LIFTED_SCHEMA)
    source = run.inputs["lift/lifted.npz"]
    train = data["split"] == "train"
    lifting = run.load_lifting("lift/lifted.npz", data)
    z, z_next = data["z"][train], data["z_next"][train]
    with config_section("identify"):
        if method == "dmdc":
            cols = lifting.state_columns
            z, z_next = z[:, cols], z_next[:, cols]
            lifting = Lifting.from_config([{"name": "x"}])
        try:
            result = regression.fit(z, z_next, data["u"][train], traj=data["traj"][train],
                                    step=data["step"][train], **dataclasses.asdict(params))
        except DataError as err:
            # The regression names the snapshot (flight, step) but not the file it came from.
            raise DataError(f"{source}: {err}") from None
    run.save_npz("model.npz", {
        "A": result.A, "B": result.B, "C": lifting.C, "method": method,
        "names": np.array(lifting.names), "lifting": lifting.to_json(),
        "singular_values": result.singular_values,
        "condition_number": np.float64(result.condition_number),
        "rank": np.int64(result.rank), "residual_rms": result.residual_rms,
        "info": json.dumps(result.info, sort_keys=True),
    })
    rho = float(np.max(np.abs(np.linalg.eigvals(result.A))))
    for warning in result.info.get("warnings", []):
        print(f"identify: warning: {warning}")
    sparsity = f", sparsity {result.info['l1']['sparsity']:.1%}" if method == "l1" else ""
    return (f"method={method}, p={lifting.dim}, {int(train.sum()):,} snapshots, rank {result.rank}, "
            f"cond {result.condition_number:.3g}, spectral radius {rho:.6f}{sparsity}")


main = hydra_entry(("identify",), {"identify": body}, {"identify": configure})

if __name__ == "__main__":
    main()
