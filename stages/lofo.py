"""``lofo``: leave one family out. Train on every training family but one, score on the one left out.

Reads ``simulate/trajectories.npz``; for each family of the training mixture in turn, lifts and fits
(``lift`` and ``identify`` config) on the training flights of the other families, and scores the
held-out flights of the left-out family against the model fitted on all families (its
in-distribution NRMSE). Writes ``lofo/lofo.{csv,md}``. Not part of ``make reproduce``: ``make lofo``.
"""

from __future__ import annotations

import json

import numpy as np
from omegaconf import DictConfig

from pipeline import tables
from pipeline.errors import ConfigError
from pipeline.evaluation import EvaluationSettings, Flights, leave_one_family_out, vehicle_from_params
from pipeline.model import fit, fit_settings
from pipeline.observables import lift_settings
from stages._runner import StageRun, config_section, hydra_entry, section

COLUMNS = ["left_out", "horizon", "group", "left_out_mean", "left_out_ci_low", "left_out_ci_high",
           "in_distribution_mean", "ratio", "n_train_flights", "n_flights"]


def configure(run_cfg: DictConfig) -> None:
    """The lifting, regression and evaluation settings this experiment uses, checked."""
    with config_section("lift"):
        lift_settings(section(run_cfg, "lift"), int(run_cfg.seed))
    with config_section("identify"):
        fit_settings(section(run_cfg, "identify"))
    with config_section("evaluate"):
        EvaluationSettings.from_config(section(run_cfg, "evaluate")).validate(10**12, 1e-6)
    if section(run_cfg, "identify")["method"] == "dmdc":
        raise ConfigError("identify.method", "lofo fits the lifted model; dmdc is not supported")


def body(run: StageRun) -> str:
    configure(run.cfg)
    with config_section("identify"):
        params = fit_settings(section(run.cfg, "identify"))
    identify = section(run.cfg, "identify")
    data, _ = run.load_npz("simulate/trajectories.npz")
    x, u, split = data["x"], data["u"], data["split"]
    family = data.get("family", np.full(split.shape, "helix"))
    meta = json.loads(str(data["params"]))
    vehicle = vehicle_from_params(meta)

    def fit_on(train: np.ndarray):
        with config_section("lift"):
            lifting, window = lift_settings(section(run.cfg, "lift"), int(run.cfg.seed))
        with config_section("identify"):
            # Only the prediction model is scored: no controllers' model is fitted.
            model = fit(Flights.from_arrays(x[train], u[train], float(meta["dt"]), vehicle=vehicle),
                        lifting, identify["method"], frame_window=window, params=params,
                        bilinear=identify["bilinear"] or [], input_quadratic=identify["input_quadratic"],
                        predictor_observables=identify["predictor_observables"],
                        relift_steps=identify["relift_steps"])
        p = model.predictor
        return p.A, p.B, p.C, p.lifting, model.bilinear

    with config_section("evaluate"):
        rows = leave_one_family_out(fit_on, x, u, np.asarray(family, dtype=str),
                                    split == "train", split == "test",
                                    EvaluationSettings.from_config(section(run.cfg, "evaluate"), identify["relift_steps"]),
                                    int(run.cfg.seed))
    run.write_text("lofo.csv", tables.to_csv(rows, COLUMNS))
    run.write_text("lofo.md", tables.to_markdown(rows, COLUMNS))
    worst = max((r for r in rows if r["group"] == "mean"), key=lambda r: r["ratio"])
    return (f"{len({r['left_out'] for r in rows})} families left out in turn; worst left-out/in-distribution "
            f"ratio {worst['ratio']:.2f} ({worst['left_out']}, H={worst['horizon']})"
            + "; mean-row ratios per horizon " + json.dumps(
                {f"{r['left_out']}@{r['horizon']}": round(r["ratio"], 2) for r in rows if r["group"] == "mean"}))


main = hydra_entry(("lofo",), {"lofo": body}, {"lofo": configure})

if __name__ == "__main__":
    main()
