"""``lift``: snapshots of the training flights lifted by the configured observables.

Only ``identify`` reads lifted snapshots; ``evaluate`` lifts the states it predicts from itself, so
the held-out flights are not lifted here (they made up 70 % of the default's lifted data).

Reads ``simulate/trajectories.npz``; writes ``lift/lifted.npz`` (see README, Artifacts). With
``lift.frame=heading`` every snapshot pair is lifted in the frame of its anchor state
(``anchor_step``), see :func:`pipeline.observables.anchor_steps`.
"""

from __future__ import annotations

import json

import numpy as np
from omegaconf import DictConfig

from pipeline.bilinear import hover_thrusts
from pipeline.errors import DataError
from pipeline.noise import Smoother
from pipeline.observables import Lifting, lift_settings, lift_snapshots
from stages._runner import StageRun, config_section, hydra_entry, section

def check_finite(x: np.ndarray, labels: np.ndarray, what: str) -> None:
    """Raise DataError naming the first flight and step where ``x`` (K, N, d) is NaN or inf."""
    bad = ~np.isfinite(x).all(axis=-1)
    if bad.any():
        flight, step = np.argwhere(bad)[0]
        raise DataError(f"{what}: flight {labels[flight]} step {step} is not finite (NaN or inf)")


def configure(run_cfg: DictConfig) -> Lifting:
    """The (unfitted) lifting of the config, every entry checked."""
    with config_section("lift"):
        with config_section("smooth"):
            Smoother(**section(run_cfg, "lift")["smooth"]).validate()
        return lift_settings(section(run_cfg, "lift"), int(run_cfg.seed))[0]


def body(run: StageRun) -> str:
    lifting = configure(run.cfg)
    window = int(section(run.cfg, "lift")["frame_window"])
    data, _ = run.load_npz("simulate/trajectories.npz")
    x, u, split, labels = data["x"], data["u"], data["split"], data["labels"]
    source = run.inputs["simulate/trajectories.npz"]
    check_finite(x, labels, f"{source} x")
    check_finite(u, labels, f"{source} u")
    n_steps = u.shape[1]
    train = np.flatnonzero(split == "train")
    if train.size == 0:
        raise DataError(f"{source}: no training flights to lift (every flight's split is 'test')")
    with config_section("lift.smooth"):
        # Noisy records (a non-ideal world's sensors): smoothed before anything is lifted.
        x_train = Smoother(**section(run.cfg, "lift")["smooth"]).apply(x[train])
    with config_section("lift"):
        z, z_next, anchor = lift_snapshots(lifting, x_train, window, run.progress)
    run.save_npz("lifted.npz", {
        "z": z.reshape(-1, lifting.dim),
        "z_next": z_next.reshape(-1, lifting.dim),
        "u": u[train].reshape(-1, u.shape[-1]),
        "traj": np.repeat(train, n_steps),
        "step": np.tile(np.arange(n_steps), train.size),
        "anchor_step": np.tile(anchor, train.size),
        "split": np.repeat(split[train], n_steps),
        "names": np.array(lifting.names),
        "C": lifting.C,
        "lifting": lifting.to_json(),
        # The vehicle's hover thrusts: the point identify's bilinear terms are taken about.
        "u_hover": hover_thrusts(json.loads(str(data["params"])), source),
    })
    return (f"{train.size * n_steps:,} snapshots of {train.size} training flights lifted to "
            f"p = {lifting.dim}, frame {lifting.frame}")


main = hydra_entry(("lift",), {"lift": body}, {"lift": configure})

if __name__ == "__main__":
    main()
