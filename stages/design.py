"""``design``: LQR in the lifted space, with controllability/observability checks and spectra.

Reads ``identify/model.npz``; writes ``design/lqr.npz``, ``design/figures/spectrum.{png,pdf}`` (and
``spectrum_predictor.{png,pdf}`` when the predictor is a separate model) and
``design/modes.md`` (the slowest closed-loop modes of the model and of the true vehicle at hover,
what each acts on and the observables it lives on).
"""

from __future__ import annotations

import json

import numpy as np
from omegaconf import DictConfig

from pipeline import artifacts, plots, tables
from pipeline.control_design import (UNCONTROLLABLE_POLICIES, DesignResult, check_weight, design_arrays,
                                     design_lqr, deviation_model, physical_state_map)
from pipeline.dynamics import QuadrotorParams
from pipeline.errors import ConfigError
from pipeline.lqr_control import describe_modes, hover_closed_loop_modes
from pipeline.observables import Lifting
from pipeline.vehicle import unknown_fields, vehicle_from_record
from stages._runner import StageRun, config_section, hydra_entry, section

MODE_COLUMNS = ["closed_loop", "magnitude", "time_constant_s", "frequency_rad_s", "excluded", "acts_on", "observables"]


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
        if isinstance(cfg["n_modes"], bool) or cfg["n_modes"] < 1:
            raise ConfigError("n_modes", f"must be an integer >= 1, got {cfg['n_modes']}")
        if cfg["uncontrollable"] not in UNCONTROLLABLE_POLICIES:
            raise ConfigError("uncontrollable", f"unknown value {cfg['uncontrollable']!r}; valid: "
                              + ", ".join(UNCONTROLLABLE_POLICIES))
    return Q, R


def slowest_modes(result: DesignResult, A: np.ndarray, B: np.ndarray, C: np.ndarray, lifting: Lifting,
                  names: list[str], params: QuadrotorParams | None, dt: float, n: int) -> list[dict]:
    """The ``n`` slowest closed-loop modes, in one table: of the model (the deviation closed loop
    ``A_d - B_d K T``, eigenvectors on the physical error state and on the observables, modes the
    design excluded flagged) and of the flights' vehicle ``params`` (``None``: unknown) at hover
    under the same gain, steps of ``dt`` s."""
    A_d, B_d, T_d = deviation_model(A, B, lifting.constant_column)
    lam, V = np.linalg.eig(A_d - B_d @ result.lifted_gain @ T_d.T)
    lifted = T_d.T @ V
    n_excluded = len(result.report["excluded_modes"])
    model = describe_modes(lam, physical_state_map(C) @ lifted, dt, n, lifted=lifted, lifted_names=names,
                           excluded=result.eig_closed[len(result.eig_closed) - n_excluded:])
    # Flights ingested without the whole vehicle have no true vehicle to close the loop on.
    true = [] if params is None else hover_closed_loop_modes(params, dt, lifting, result.lifted_gain, n)
    return ([{"closed_loop": "model A - B K", **r} for r in model]
            + [{"closed_loop": "true vehicle at hover", **r} for r in true])


def body(run: StageRun) -> str:
    cfg = section(run.cfg, "design")
    Q, R = configure(run.cfg)
    model, _ = run.load_npz("identify/model.npz")
    lifting = run.load_lifting("identify/model.npz", model)
    names = [str(n) for n in model["names"]]
    result = design_lqr(model["A"], model["B"], model["C"], Q, R, lifting.constant_column,
                        cfg["pbh_tol"], names=names, uncontrollable=cfg["uncontrollable"])
    # The vehicle that flew the model's flights, from their record (never the vehicle config).
    source = str(run.inputs["simulate/trajectories.npz"])
    record = json.loads(artifacts.read_npz_text(source, "params", producer="simulate"))
    params = None if unknown_fields(record) else vehicle_from_record(record, source)
    mode_rows = slowest_modes(result, model["A"], model["B"], model["C"], lifting, names, params,
                              float(record["dt"]), int(cfg["n_modes"]))
    run.save_npz("lqr.npz", {
        **design_arrays(result, Q),
        "eig_open": result.eig_open, "eig_closed": result.eig_closed,
        "spectral_radius_open": np.float64(result.spectral_radius_open),
        "spectral_radius_closed": np.float64(result.spectral_radius_closed),
        "dare_residual": np.float64(result.dare_residual),
        "report": json.dumps(result.report, sort_keys=True),
        "modes": json.dumps(mode_rows),
    })
    run.write_text("modes.md", tables.to_markdown(mode_rows, MODE_COLUMNS))
    n_excluded = len(result.report["excluded_modes"])
    separate = model["predictor_A"].shape != model["A"].shape or not np.array_equal(model["predictor_A"], model["A"])
    run.save_figure(plots.plot_spectrum(
        result.eig_open, result.eig_closed, n_excluded,
        title=(f"the controllers' model ({model['A'].shape[0]} coordinates; the predictor is separate)" if separate
               else f"the model ({model['A'].shape[0]} coordinates), for prediction and control")
        + ": the paper's Fig. 2"), "figures/spectrum")
    if separate:
        # The open-loop predictions come from the predictor: its own spectrum, no gain on it.
        run.save_figure(plots.plot_spectrum(
            np.linalg.eigvals(model["predictor_A"]),
            title=f"the predictor ({model['predictor_A'].shape[0]} coordinates, open loop): the paper's Fig. 2a"),
            "figures/spectrum_predictor")
    slow = next((r for r in mode_rows if r["closed_loop"].startswith("true")), None)
    return (f"spectral radius open {result.spectral_radius_open:.6f} -> closed "
            f"{result.spectral_radius_closed:.6f}, DARE residual {result.dare_residual:.2e}; "
            f"slowest mode of the vehicle at hover: " + (
                f"unknown ({', '.join(unknown_fields(record))} of the flights' vehicle unknown)" if slow is None
                else f"{slow['time_constant_s']:.2f} s ({slow['acts_on']})" if slow["magnitude"] < 1
                else f"UNSTABLE, |lambda| {slow['magnitude']:.4g} ({slow['acts_on']})"))


main = hydra_entry(("design",), {"design": body}, {"design": configure})

if __name__ == "__main__":
    main()
