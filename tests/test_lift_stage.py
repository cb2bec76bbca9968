"""``lift``'s flight-by-flight lifting (one progress-bar step per flight) gives exactly the numbers
of lifting every flight at once."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from pipeline.observables import Lifting, anchor_steps, lift_snapshots, to_frame

CONF = Path(__file__).resolve().parent.parent / "conf"


def _lift_config(name: str) -> dict:
    with initialize_config_dir(str(CONF), version_base=None):
        return OmegaConf.to_container(compose("config", overrides=[f"lift={name}"]).lift, resolve=True)


def _flights(rng: np.random.Generator, n_flights: int, n_steps: int) -> np.ndarray:
    x = np.cumsum(rng.normal(scale=0.05, size=(n_flights, n_steps + 1, 13)), axis=1)
    q = rng.normal(size=(n_flights, n_steps + 1, 4))
    x[..., 6:10] = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return x


@pytest.mark.parametrize("name", ["paper", "heading_attitude"])
def test_flight_by_flight_equals_all_at_once(name: str):
    cfg = _lift_config(name)
    rbf = [{"name": "rbf", "coords": ["p_x", "v_z", "q_x"], "n_centres": 7, "kernel": "thin_plate", "shape": 1.0}] if name == "paper" else []
    window = 5
    x = _flights(np.random.default_rng(3), 4, 23)
    z, z_next, anchor = lift_snapshots(
        Lifting.from_config(cfg["observables"] + rbf, dedup=cfg["dedup"], seed=0, frame=cfg["frame"]), x, window)

    whole = Lifting.from_config(cfg["observables"] + rbf, dedup=cfg["dedup"], seed=0, frame=cfg["frame"])
    heading = cfg["frame"] == "heading"
    expect_anchor = anchor_steps(23, window) if heading else np.zeros(23, dtype=np.int64)
    frame_x = to_frame(x[:, :-1], x[:, expect_anchor]) if heading else x[:, :-1]
    whole.fit(frame_x.reshape(-1, 13))
    np.testing.assert_array_equal(anchor, expect_anchor)
    assert z.shape == z_next.shape == (4, 23, whole.dim)
    np.testing.assert_array_equal(z, whole(frame_x))
    np.testing.assert_array_equal(z_next, whole.lift(x[:, 1:], x[:, expect_anchor]))
    # The pairs chain: the lifted next state of step k is the lift of step k + 1 in the same frame.
    if not heading:
        np.testing.assert_array_equal(z_next[:, :-1], z[:, 1:])
