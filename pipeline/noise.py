"""Measurement noise on recorded states: what a real sensor would have logged of a clean flight.

The flight itself is simulated without noise (the controller sees the true state); only the
recording is perturbed, so identification sees noise in both snapshot matrices ``z`` and
``z_next``, the case total least squares is meant for.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from pipeline.errors import ConfigError
from pipeline.lazy import lazy_import
from pipeline.rotation import axis_angle_to_quat, quat_multiply
from pipeline.state import ANGULAR_VELOCITY, POSITION, QUATERNION, STATE_DIM, VELOCITY

scipy_signal = lazy_import("scipy.signal")

#: Groups whose noise is set separately, with their units.
NOISE_GROUPS: dict[str, str] = {
    "position": "m",
    "velocity": "m/s",
    "attitude": "rad",
    "angular_velocity": "rad/s",
}


@dataclass
class MeasurementNoise:
    """Zero-mean Gaussian noise on recorded states, independent per sample and component.

    Attributes
    ----------
    level
        Multiplier of every ``std`` (dimensionless); 0 switches the noise off. One number to
        sweep while the per-group ratios stay fixed.
    std
        Standard deviation at ``level = 1`` per group (:data:`NOISE_GROUPS`): position (m) and
        velocity (m/s) per world axis, angular velocity (rad/s) per body axis, and attitude (rad)
        as a rotation vector per body axis, applied on the right of the recorded quaternion (the
        result stays a unit quaternion).
    """

    level: float = 0.0
    std: dict[str, float] = field(default_factory=lambda: dict.fromkeys(NOISE_GROUPS, 0.0))

    @property
    def enabled(self) -> bool:
        """Whether any noise is added."""
        return self.level > 0 and any(v > 0 for v in self.std.values())

    def validate(self) -> None:
        """Raise ConfigError (key ``level`` or ``std.<group>``) for a negative, non-finite or missing value."""
        for key, value in [("level", self.level)] + [(f"std.{g}", v) for g, v in self.std.items()]:
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or value < 0:
                raise ConfigError(key, f"must be a finite number >= 0, got {value!r}")
        unknown = sorted(set(self.std) - set(NOISE_GROUPS))
        if unknown:
            raise ConfigError("std", f"unknown groups {unknown}; valid: {', '.join(NOISE_GROUPS)}")
        missing = [g for g in NOISE_GROUPS if g not in self.std]
        if missing:
            raise ConfigError("std", f"missing groups {missing}")

    def apply(self, x: NDArray[np.float64], rng: np.random.Generator) -> NDArray[np.float64]:
        """``x`` (..., 13) as recorded: a new array with the noise added (``x`` is not changed).

        The draws are made in a fixed order (position, velocity, attitude, angular velocity),
        each of shape ``x.shape[:-1] + (3,)``, so the same ``rng`` state gives the same noise.
        Without noise (:attr:`enabled` false) nothing is drawn and a copy of ``x`` is returned.
        """
        x = np.array(x, dtype=np.float64)
        if x.shape[-1] != STATE_DIM:
            raise ValueError(f"x must have {STATE_DIM} components in its last axis, got shape {x.shape}")
        if not self.enabled:
            return x
        shape = x.shape[:-1] + (3,)
        s = {g: self.level * float(v) for g, v in self.std.items()}
        offsets = np.concatenate([rng.normal(0.0, s[g], shape) for g in NOISE_GROUPS], axis=-1)
        return perturb_states(x, offsets, out=x)


def perturb_states(x: NDArray[np.float64], offsets: NDArray[np.float64],
                   out: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """States ``x`` (..., 13) with measurement errors ``offsets`` (..., 12): position (m),
    velocity (m/s) and angular velocity (rad/s) added, the attitude error a body rotation vector
    (rad) applied on the right of the quaternion (the result stays a unit quaternion).

    Written into ``out`` (may be ``x`` itself), else into a new array.
    """
    out = np.array(x, dtype=np.float64) if out is None else out
    out[..., POSITION] += offsets[..., 0:3]
    out[..., VELOCITY] += offsets[..., 3:6]
    rotvec = offsets[..., 6:9]
    angle = np.linalg.norm(rotvec, axis=-1)
    axis = np.divide(rotvec, angle[..., None], out=np.zeros_like(rotvec), where=angle[..., None] > 0)
    out[..., QUATERNION] = quat_multiply(out[..., QUATERNION], axis_angle_to_quat(axis, angle))
    out[..., ANGULAR_VELOCITY] += offsets[..., 9:12]
    return out


#: Ways :class:`Smoother` can smooth recorded states.
SMOOTHING_METHODS: tuple[str, ...] = ("none", "savgol")


@dataclass(frozen=True)
class Smoother:
    """Zero-phase smoothing of recorded flights before they are lifted (config ``lift.smooth``).

    Attributes
    ----------
    method
        ``"none"`` (the records as they are) or ``"savgol"``: a Savitzky-Golay filter along time,
        each component a least-squares polynomial of degree ``order`` over a centred window of
        ``window`` samples (edges: the polynomial fitted to the first / last window). The
        quaternion's components are filtered alike and renormalised.
    window
        Samples per window (odd, > ``order``).
    order
        Polynomial degree.
    """

    method: str = "none"
    window: int = 11
    order: int = 3

    def validate(self) -> None:
        """Raise ConfigError (key = field name) for an unknown method or an invalid window."""
        if self.method not in SMOOTHING_METHODS:
            raise ConfigError("method", f"unknown method {self.method!r}; valid: {', '.join(SMOOTHING_METHODS)}")
        for key in ("window", "order"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ConfigError(key, f"must be an integer >= 0, got {value!r}")
        if self.window % 2 == 0 or self.window <= self.order:
            raise ConfigError("window", f"must be odd and > order = {self.order}, got {self.window}")

    def apply(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """Flights ``x`` (K, T, 13) smoothed along time (a new array; ``x`` itself for ``none``)."""
        if self.method == "none":
            return x
        if x.shape[1] < self.window:
            raise ConfigError("window", f"longer than the flights ({x.shape[1]} samples), got {self.window}")
        out = scipy_signal.savgol_filter(x, self.window, self.order, axis=1, mode="interp")
        out[..., QUATERNION] /= np.linalg.norm(out[..., QUATERNION], axis=-1, keepdims=True)
        return out
