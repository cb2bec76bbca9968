"""``identify``: the lifted linear model z+ = A z + B u, x = C z, by EDMD with control (torch).

Reads the training snapshots of ``lift/lifted.npz``; writes ``identify/model.npz``. The method
is a config group, ``identify=ls|tls|l1|dmdc`` (``conf/identify/<method>.yaml``, each with its own
hyperparameters). ``identify=dmdc`` is the nominal DMDc baseline: least squares on the state coordinates
alone (identity observables), whatever the lift stage's observables and ``identify.bilinear`` /
``identify.control_observables`` were. ``identify.bilinear`` adds input products to the prediction
model (:mod:`pipeline.bilinear`), ``identify.input_quadratic`` the thrusts' own products; ``identify.predictor_observables`` and ``identify.control_observables`` pick
the prediction model's and the controllers' (linear) model's coordinates out of the lifted ones
(``null``: all of them; README, "Bilinear input terms").
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
from omegaconf import DictConfig

from pipeline import bilinear as bilinear_terms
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
    cfg = section(run.cfg, "identify")
    method = cfg["method"]
    params = configure(run.cfg)
    data, _ = run.load_npz("lift/lifted.npz", LIFTED_SCHEMA)
    source = run.inputs["lift/lifted.npz"]
    train = data["split"] == "train"
    lifting = run.load_lifting("lift/lifted.npz", data)
    z, z_next, u = data["z"][train], data["z_next"][train], data["u"][train]
    names, control_entries = list(cfg["bilinear"] or []), cfg["control_observables"]
    predictor_entries, quadratic = cfg["predictor_observables"], cfg["input_quadratic"]
    fit_kwargs = dict(traj=data["traj"][train], step=data["step"][train], **dataclasses.asdict(params))
    with config_section("identify"):
        if method == "dmdc":
            # The nominal baseline: linear, on the state alone, one model for prediction and control.
            names, control_entries, predictor_entries, quadratic = [], None, None, False
            cols = lifting.state_columns
            z, z_next = z[:, cols], z_next[:, cols]
            lifting = Lifting.from_config([{"name": "x"}])
        if control_entries is not None:
            control, cols = lifting.subset(list(control_entries), key="control_observables")
            z_c, z_next_c = z[:, cols], z_next[:, cols]
        if predictor_entries is not None:
            lifting, cols = lifting.subset(list(predictor_entries), key="predictor_observables")
            z, z_next = z[:, cols], z_next[:, cols]
        terms = bilinear_terms.Bilinear.from_names(lifting, names, data["u_hover"],
                                                   input_quadratic=quadratic)
        try:
            result = regression.fit(z, z_next, terms.inputs(z, u), **fit_kwargs)
            B, terms = terms.fitted(result.B)
            # The controllers' model: the same data on fewer coordinates, linear (README, "Bilinear input terms").
            c_result = result if control_entries is None else regression.fit(z_c, z_next_c, u, **fit_kwargs)
        except DataError as err:
            # The regression names the snapshot (flight, step) but not the file it came from.
            raise DataError(f"{source}: {err}") from None
    if control_entries is None:
        control, c_B = lifting, B
    else:
        c_B = c_result.B
    run.save_npz("model.npz", {
        # What design and the controllers use: the control model (the prediction model unless
        # identify.control_observables names a smaller lifting), linearised at hover.
        "A": c_result.A, "B": c_B, "C": control.C, "method": method,
        "names": np.array(control.names), "lifting": control.to_json(),
        "singular_values": c_result.singular_values,
        "condition_number": np.float64(c_result.condition_number),
        "rank": np.int64(c_result.rank), "residual_rms": c_result.residual_rms,
        "info": json.dumps(c_result.info, sort_keys=True),
        # What open-loop prediction uses: z+ = A z + B u + N [(z_S - z_S*) kron (u - u*), quad(u - u*)].
        "predictor_A": result.A, "predictor_B": B, "predictor_C": lifting.C,
        "predictor_names": np.array(lifting.names), "predictor_lifting": lifting.to_json(),
        "N": terms.N, "bilinear": np.array(terms.names, dtype=str), "bilinear_columns": terms.columns,
        "bilinear_z_offset": terms.z_offset, "u_hover": terms.u_offset,
        "bilinear_input_quadratic": np.int64(terms.input_quadratic),
    })
    for warning in dict.fromkeys(result.info.get("warnings", []) + c_result.info.get("warnings", [])):
        print(f"identify: warning: {warning}")

    def describe(res: regression.FitResult, lift: Lifting) -> str:
        rho = float(np.max(np.abs(np.linalg.eigvals(res.A))))
        sparsity = f", sparsity {res.info['l1']['sparsity']:.1%}" if method == "l1" else ""
        return (f"p={lift.dim}, rank {res.rank}, cond {res.condition_number:.3g}, "
                f"spectral radius {rho:.6f}{sparsity}")

    head = f"method={method}, {int(train.sum()):,} snapshots, "
    bil = f", {terms.size} x {B.shape[1]} bilinear terms" if terms.size else ""
    bil += ", quadratic thrust terms" if terms.input_quadratic else ""
    if control_entries is None:
        return head + describe(result, lifting) + bil
    return head + f"predictor {describe(result, lifting)}{bil}; controller {describe(c_result, control)}"


main = hydra_entry(("identify",), {"identify": body}, {"identify": configure})

if __name__ == "__main__":
    main()
