"""``lift``: snapshots of every flight lifted by the configured observables.

Reads ``simulate/trajectories.npz``; writes ``lift/lifted.npz`` (see README, Artifacts).
"""

from __future__ import annotations

import numpy as np
from omegaconf import DictConfig

from pipeline.errors import DataError
from pipeline.observables import Lifting
from stages._runner import StageRun, config_section, hydra_entry, section

#: What the lift stage needs of ``simulate/trajectories.npz``.
TRAJECTORIES_SCHEMA = {
    "t": ("N1",), "x": ("K", "N1", 13), "u": ("K", "N", 4), "x_ref": ("K", "N1", 13),
    "split": ("K",), "labels": ("K",),
}


def check_finite(x: np.ndarray, labels: np.ndarray, what: str) -> None:
    """Raise DataError naming the first flight and step where ``x`` (K, N, d) is NaN or inf."""
    bad = ~np.isfinite(x).all(axis=-1)
    if bad.any():
        flight, step = np.argwhere(bad)[0]
        raise DataError(f"{what}: flight {labels[flight]} step {step} is not finite (NaN or inf)")


def configure(run_cfg: DictConfig) -> Lifting:
    """The (unfitted) lifting of the config, every entry checked."""
    cfg = section(run_cfg, "lift")
    with config_section("lift"):
        return Lifting.from_config(cfg["observables"], dedup=cfg["dedup"], seed=int(run_cfg.seed))


def body(run: StageRun) -> str:
    lifting = configure(run.cfg)
    data, _ = run.load_npz("simulate/trajectories.npz", TRAJECTORIES_SCHEMA)
    x, u, split, labels = data["x"], data["u"], data["split"], data["labels"]
    source = run.inputs["simulate/trajectories.npz"]
    check_finite(x, labels, f"{source} x")
    check_finite(u, labels, f"{source} u")
    with config_section("lift"):
        lifting.fit(x[split == "train", :-1].reshape(-1, x.shape[-1]))
    n_flights, n_steps = u.shape[:2]
    z_all = lifting(x)
    run.save_npz("lifted.npz", {
        "z": z_all[:, :-1].reshape(-1, lifting.dim),
        "z_next": z_all[:, 1:].reshape(-1, lifting.dim),
        "u": u.reshape(-1, u.shape[-1]),
        "traj": np.repeat(np.arange(n_flights), n_steps),
        "step": np.tile(np.arange(n_steps), n_flights),
        "split": np.repeat(split, n_steps),
        "names": np.array(lifting.names),
        "C": lifting.C,
        "lifting": lifting.to_json(),
    })
    n_train = int((split == "train").sum()) * n_steps
    return f"{n_flights * n_steps:,} snapshots ({n_train:,} train) lifted to p = {lifting.dim}"


main = hydra_entry(("lift",), {"lift": body}, {"lift": configure})

if __name__ == "__main__":
    main()
