"""``identify``: the lifted linear model z+ = A z + B u, x = C z, by EDMD with control (torch).

Reads the training snapshots of ``lift/lifted.npz``; writes ``identify/model.npz``. The method
is a config group, ``identify=ls|tls|l1|dmdc`` (``conf/identify/<method>.yaml``, each with its own
hyperparameters). ``identify=dmdc`` is the nominal DMDc baseline: least squares on the state coordinates
alone (identity observables), whatever the lift stage's observables and ``identify.bilinear`` /
``identify.control_observables`` were. ``identify.bilinear`` adds input products to the prediction
model (:mod:`pipeline.bilinear`), ``identify.input_quadratic`` the thrusts' own products; ``identify.predictor_observables`` and ``identify.control_observables`` pick
the prediction model's and the controllers' (linear) model's coordinates out of the lifted ones
(``null``: all of them; README, "Bilinear input terms"). The fit is :func:`pipeline.model.fit_snapshots`;
the model file also carries ``identify.relift_steps``, the sample time and the vehicle, so that it
predicts as ``evaluate`` does (docs/api.md). A method registered outside the pipeline is selected
with its own ``conf/identify/<method>.yaml`` naming its module (``identify.module``).
"""

from __future__ import annotations

import numpy as np
from omegaconf import DictConfig

from pipeline import regression
from pipeline.model import fit_settings, fit_snapshots
from pipeline.observables import Lifting
from stages._runner import StageRun, config_section, hydra_entry, section
from stages._settings import vehicle_params


def configure(run_cfg: DictConfig) -> regression.FitParams:
    """The regression parameters of the config, every value checked (``dmdc`` fits by ``ls``)."""
    with config_section("identify"):
        return fit_settings(section(run_cfg, "identify"))


def body(run: StageRun) -> str:
    cfg = section(run.cfg, "identify")
    method = cfg["method"]
    params = configure(run.cfg)
    data, _ = run.load_npz("lift/lifted.npz")
    train = data["split"] == "train"
    with config_section("identify"):
        model = fit_snapshots(
            data["z"][train], data["z_next"][train], data["u"][train], run.load_lifting("lift/lifted.npz", data),
            data["u_hover"], dt=float(run.cfg.simulate.dt), vehicle=vehicle_params(run.cfg), method=method,
            bilinear=cfg["bilinear"] or [], input_quadratic=cfg["input_quadratic"],
            control_observables=cfg["control_observables"], predictor_observables=cfg["predictor_observables"],
            relift_steps=cfg["relift_steps"], params=params, traj=data["traj"][train], step=data["step"][train],
            source=str(run.inputs["lift/lifted.npz"]))
    run.save_npz("model.npz", model.to_arrays())
    result, c_result = model.predictor.fit, model.control.fit
    lifting, control, terms, B = model.predictor.lifting, model.control.lifting, model.bilinear, model.predictor.B
    control_entries = cfg["control_observables"] if method != "dmdc" else None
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
