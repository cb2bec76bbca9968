"""``lift``: snapshots of the training flights lifted by the configured observables.

Only ``identify`` reads lifted snapshots; ``evaluate`` lifts the states it predicts from itself, so
the held-out flights are not lifted here (they made up 70 % of the default's lifted data).

Reads ``simulate/trajectories.npz``; writes ``lift/lifted.npz`` (see README, Artifacts). With
``lift.frame=heading`` every snapshot pair is lifted in the frame of its anchor state
(``anchor_step``), see :func:`anchor_steps`.
"""

from __future__ import annotations

import json

import numpy as np
from omegaconf import DictConfig
from tqdm import tqdm

from pipeline.bilinear import hover_thrusts
from pipeline.errors import ConfigError, DataError
from pipeline.noise import Smoother
from pipeline.observables import Lifting, to_frame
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
        window = cfg["frame_window"]
        if isinstance(window, bool) or not isinstance(window, int) or window < 1:
            raise ConfigError("frame_window", f"must be an integer >= 1 (steps), got {window!r}")
        with config_section("smooth"):
            Smoother(**cfg["smooth"]).validate()
        return Lifting.from_config(cfg["observables"], dedup=cfg["dedup"], seed=int(run_cfg.seed),
                                   frame=cfg["frame"])


def anchor_steps(n_steps: int, window: int) -> np.ndarray:
    """Step (n_steps,) whose state anchors each snapshot's frame: the last multiple of ``window``.

    A heading-frame model is used from an anchor on for up to a prediction horizon, so its
    training pairs ``(x_k, x_k+1)`` are expressed in the frame of a state up to ``window`` steps
    earlier, covering the frame coordinates such a rollout visits.
    """
    return (np.arange(n_steps) // window) * window


def lift_snapshots(lifting: Lifting, x: np.ndarray, window: int,
                   progress: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fit ``lifting`` on the flights ``x`` (K, N+1, 13) and lift each of their snapshot pairs.

    Returns ``z``, ``z_next`` (K, N, p) and the anchor step (N,) of each pair's frame (0 for a
    ``world`` lifting). The flights are lifted one by one (``progress``: a bar over them); every
    observable is a function of one state, so that gives the same numbers as lifting them all
    at once.
    """
    n_flights, n_steps = x.shape[0], x.shape[1] - 1
    heading = lifting.frame == "heading"
    anchor = anchor_steps(n_steps, window) if heading else np.zeros(n_steps, dtype=np.int64)
    frame_x = to_frame(x[:, :-1], x[:, anchor]) if heading else x[:, :-1]
    lifting.fit(frame_x.reshape(-1, x.shape[-1]))
    z = np.empty((n_flights, n_steps, lifting.dim))
    z_next = np.empty_like(z)
    for i in tqdm(range(n_flights), desc="lift", unit=" flights", leave=False, disable=not progress):
        z[i] = lifting(frame_x[i])
        z_next[i] = lifting.lift(x[i, 1:], x[i, anchor])
    return z, z_next, anchor


def body(run: StageRun) -> str:
    lifting = configure(run.cfg)
    window = int(section(run.cfg, "lift")["frame_window"])
    data, _ = run.load_npz("simulate/trajectories.npz", TRAJECTORIES_SCHEMA)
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
