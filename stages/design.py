"""``design``: LQR in the lifted space, with controllability/observability checks and spectra.

Reads ``identify/model.npz``; writes ``design/lqr.npz`` and ``design/figures/spectrum.{png,pdf}``.
"""

from __future__ import annotations

import json

import numpy as np

from pipeline import plots
from pipeline.control_design import design_lqr
from pipeline.errors import ConfigError
from stages._runner import StageRun, config_section, hydra_entry, section

MODEL_SCHEMA = {"A": ("p", "p"), "B": ("p", 4), "C": (13, "p"), "names": ("p",)}


def _diag(key: str, values: list[float], n: int) -> np.ndarray:
    if len(values) != n:
        raise ConfigError(key, f"must have {n} entries, got {len(values)}")
    return np.diag(np.asarray(values, dtype=np.float64))


def body(run: StageRun) -> str:
    cfg = section(run.cfg, "design")
    model, _ = run.load_npz("identify/model.npz", MODEL_SCHEMA)
    lifting = run.load_lifting("identify/model.npz", model)
    names = [str(n) for n in model["names"]]
    with config_section("design"):
        Q = _diag("q_diag", cfg["q_diag"], 12)
        R = _diag("r_diag", cfg["r_diag"], 4)
        try:
            result = design_lqr(model["A"], model["B"], model["C"], Q, R, lifting.constant_column,
                                cfg["pbh_tol"], names=names, uncontrollable=cfg["uncontrollable"])
        except ConfigError as err:
            # design_lqr names its weights Q and R; in the config they are q_diag and r_diag.
            raise ConfigError({"Q": "q_diag", "R": "r_diag", "tol": "pbh_tol"}.get(err.key, err.key), err.message) from None
    run.save_npz("lqr.npz", {
        "K": result.K, "K_lifted": result.lifted_gain, "Q_physical": Q, "P": result.P, "T": result.T,
        "A_design": result.A_design, "B_design": result.B_design, "Q": result.Q, "R": result.R,
        "eig_open": result.eig_open, "eig_closed": result.eig_closed,
        "spectral_radius_open": np.float64(result.spectral_radius_open),
        "spectral_radius_closed": np.float64(result.spectral_radius_closed),
        "dare_residual": np.float64(result.dare_residual),
        "report": json.dumps(result.report, sort_keys=True),
    })
    run.save_figure(plots.plot_spectrum(result.eig_open, result.eig_closed), "figures/spectrum")
    return (f"spectral radius open {result.spectral_radius_open:.6f} -> closed "
            f"{result.spectral_radius_closed:.6f}, DARE residual {result.dare_residual:.2e}")


main = hydra_entry(("design",), {"design": body})

if __name__ == "__main__":
    main()
