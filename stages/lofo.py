"""``lofo``: leave one family out. Train on every training family but one, score on the one left out.

Reads ``simulate/trajectories.npz``; for each family of the training mixture in turn, lifts and fits
(``lift`` and ``identify`` config) on the training flights of the other families, and scores the
held-out flights of the left-out family against the model fitted on all families (its
in-distribution NRMSE). Writes ``lofo/lofo.{csv,md}``. Not part of ``make reproduce``: ``make lofo``.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
from omegaconf import DictConfig

from pipeline import regression, tables
from pipeline.bilinear import Bilinear, hover_thrusts
from pipeline.errors import ConfigError
from pipeline.evaluation import leave_one_family_out
from stages import evaluate as evaluate_stage
from stages import identify as identify_stage
from stages import lift as lift_stage
from stages._runner import StageRun, config_section, hydra_entry, section

COLUMNS = ["left_out", "horizon", "group", "left_out_mean", "left_out_ci_low", "left_out_ci_high",
           "in_distribution_mean", "ratio", "n_train_flights", "n_flights"]


def configure(run_cfg: DictConfig) -> None:
    """The lifting, regression and evaluation settings this experiment uses, checked."""
    lift_stage.configure(run_cfg)
    identify_stage.configure(run_cfg)
    evaluate_stage.configure(run_cfg)
    if section(run_cfg, "identify")["method"] == "dmdc":
        raise ConfigError("identify.method", "lofo fits the lifted model; dmdc is not supported")


def body(run: StageRun) -> str:
    fit_params = identify_stage.configure(run.cfg)
    window = int(section(run.cfg, "lift")["frame_window"])
    cfg = section(run.cfg, "evaluate")
    data, _ = run.load_npz("simulate/trajectories.npz", lift_stage.TRAJECTORIES_SCHEMA)
    x, u, split = data["x"], data["u"], data["split"]
    family = data.get("family", np.full(split.shape, "helix"))
    u_hover = hover_thrusts(json.loads(str(data["params"])), str(run.inputs["simulate/trajectories.npz"]))

    def fit(train: np.ndarray):
        lifting = lift_stage.configure(run.cfg)
        with config_section("lift"):
            z, z_next, _ = lift_stage.lift_snapshots(lifting, x[train], window)
        n, steps = int(train.sum()), u.shape[1]
        with config_section("identify"):
            identify_cfg = section(run.cfg, "identify")
            if identify_cfg["predictor_observables"] is not None:
                lifting, cols = lifting.subset(list(identify_cfg["predictor_observables"]), key="predictor_observables")
                z, z_next = z[..., cols], z_next[..., cols]
            terms = Bilinear.from_names(lifting, list(identify_cfg["bilinear"] or []), u_hover,
                                        input_quadratic=identify_cfg["input_quadratic"])
            z, z_next = z.reshape(-1, lifting.dim), z_next.reshape(-1, lifting.dim)
            result = regression.fit(z, z_next, terms.inputs(z, u[train].reshape(-1, u.shape[-1])),
                                    traj=np.repeat(np.arange(n), steps), step=np.tile(np.arange(steps), n),
                                    **dataclasses.asdict(fit_params))
            B, terms = terms.fitted(result.B)
        return result.A, B, lifting.C, lifting, terms

    with config_section("evaluate"):
        rows = leave_one_family_out(fit, x, u, np.asarray(family, dtype=str), split == "train", split == "test",
                                    evaluate_stage.settings(cfg), int(run.cfg.seed))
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
