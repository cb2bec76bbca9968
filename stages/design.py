"""``design``: LQR in the lifted space, with controllability/observability checks and spectra.

Reads ``identify/model.npz``; writes ``design/lqr.npz``, ``design/figures/spectrum.{png,pdf}`` and
``design/slow_modes.md`` (the slowest closed-loop modes and the observables they live on).
"""

from __future__ import annotations

import json

import numpy as np
from omegaconf import DictConfig

from pipeline import modes, plots, schemas, tables
from pipeline.control_design import UNCONTROLLABLE_POLICIES, check_weight, design_lqr
from pipeline.errors import ConfigError
from stages._runner import StageRun, config_section, hydra_entry, section

MODEL_SCHEMA = schemas.MODEL


def _diag(key: str, values: list[float], n: int) -> np.ndarray:
    if len(values) != n:
        raise ConfigError(key, f"must have {n} entries, got {len(values)}")
    return np.diag(np.asarray(values, dtype=np.float64))


def configure(run_cfg: DictConfig) -> tuple[np.ndarray, np.ndarray]:
    """The weights ``Q`` (12, 12) on the physical states and ``R`` (4, 4), checked with the rest."""
    cfg = section(run_cfg, "design")
    with config_section("design"):
        Q = check_weight("q_diag", _diag("q_diag", cfg["q_diag"], 12), (12, 12), definite=False)
        R = check_weight("r_diag", _diag("r_diag", cfg["r_diag"], 4), (4, 4), definite=True)
        if not cfg["pbh_tol"] > 0:
            raise ConfigError("pbh_tol", f"must be > 0, got {cfg['pbh_tol']}")
        if cfg["uncontrollable"] not in UNCONTROLLABLE_POLICIES:
            raise ConfigError("uncontrollable", f"unknown value {cfg['uncontrollable']!r}; valid: "
                              + ", ".join(UNCONTROLLABLE_POLICIES))
    return Q, R


def body(run: StageRun) -> str:
    cfg = section(run.cfg, "design")
    Q, R = configure(run.cfg)
    model, _ = run.load_npz("identify/model.npz", MODEL_SCHEMA)
    lifting = run.load_lifting("identify/model.npz", model)
    names = [str(n) for n in model["names"]]
    result = design_lqr(model["A"], model["B"], model["C"], Q, R, lifting.constant_column,
                        cfg["pbh_tol"], names=names, uncontrollable=cfg["uncontrollable"])
    run.save_npz("lqr.npz", {
        "K": result.K, "K_lifted": result.lifted_gain, "Q_physical": Q, "P": result.P, "T": result.T,
        "A_design": result.A_design, "B_design": result.B_design, "Q": result.Q, "R": result.R,
        "eig_open": result.eig_open, "eig_closed": result.eig_closed,
        "spectral_radius_open": np.float64(result.spectral_radius_open),
        "spectral_radius_closed": np.float64(result.spectral_radius_closed),
        "dare_residual": np.float64(result.dare_residual),
        "report": json.dumps(result.report, sort_keys=True),
    })
    n_excluded = len(result.report["excluded_modes"])
    run.save_figure(plots.plot_spectrum(result.eig_open, result.eig_closed, n_excluded), "figures/spectrum")
    slow = modes.slow_modes(model["A"], model["B"], result.lifted_gain, names,
                            result.eig_closed[len(result.eig_closed) - n_excluded:], constant_column=lifting.constant_column)
    run.write_text("slow_modes.md", tables.to_markdown(slow, modes.SLOW_MODE_COLUMNS, digits=6))
    return (f"spectral radius open {result.spectral_radius_open:.6f} -> closed "
            f"{result.spectral_radius_closed:.6f}, DARE residual {result.dare_residual:.2e}")


main = hydra_entry(("design",), {"design": body}, {"design": configure})

if __name__ == "__main__":
    main()
