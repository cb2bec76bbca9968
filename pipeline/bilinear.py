"""Bilinear input terms of the lifted model: ``z+ = A z + B u + N ((z_S - z_S*) kron (u - u*))``.

Why: the quadrotor's translational dynamics ``v_dot = R e3 (sum of thrusts) / m - g e3`` multiply
a state function (the thrust axis ``R e3``) by the input, and its rotational kinematics multiply
``R`` by the torques (``d/dt R hat(omega) = R hat(omega)^2 + R hat(J^-1 tau(u)) - ...``). A model
with one constant ``B`` represents these products only at the attitude where it was linearised;
at 30 deg tilt and 1.15 m g the missing term is ~0.8 m/s^2. With a few lifted coordinates
``z_S`` (``identify.bilinear``: names of lifted coordinates, e.g. the entries of ``R``) the
products go into the regression as extra input columns (:meth:`Bilinear.inputs`, then
:meth:`Bilinear.fitted`), so the solver (:func:`pipeline.regression.fit`) is unchanged, and a prediction forms them from its own
*predicted* ``z`` and the recorded inputs.

The products are taken about hover: ``z_S*`` are the values of ``z_S`` at the level state at
rest in the lifting's frame, ``u*`` the hover thrusts ``m g / 4``. The offsets change nothing
the fit can represent (they shift terms between ``A``, ``B`` and the constant column), but they
make ``(A, B)`` exactly the model's linearisation at hover, which is what the LQR and the MPC are
designed with: the controllers stay linear (README, "Bilinear input terms", a departure from the
paper) and ``N`` is only the correction away from hover.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline.errors import ArtifactError, ConfigError, DataError
from pipeline.observables import Lifting
from pipeline.state import INPUT_DIM, QUATERNION, STATE_DIM

Array = NDArray[np.float64]


def hover_state() -> Array:
    """The level state at rest at the origin (13,)."""
    x = np.zeros(STATE_DIM)
    x[QUATERNION.start] = 1.0
    return x


@dataclass(frozen=True)
class Bilinear:
    """Which lifted coordinates multiply the inputs, about which values, and (once fitted) by what.

    Attributes
    ----------
    names : tuple of str
        Names of the ``s`` lifted coordinates ``z_S`` (from ``Lifting.names``).
    columns : (s,) int array
        Their columns in ``z``.
    z_offset : (s,) array
        ``z_S*``: their values at hover in the lifting's frame.
    u_offset : (m,) array
        ``u*``: the hover thrusts, N.
    N : (p, s * m) array or None
        The fitted coefficients of the products (``None`` before the fit).
    """

    names: tuple[str, ...]
    columns: NDArray[np.int64]
    z_offset: Array
    u_offset: Array
    N: Array | None = None

    @classmethod
    def from_names(cls, lifting: Lifting, names: Sequence[str], u_hover: ArrayLike,
                   key: str = "bilinear") -> "Bilinear":
        """The (unfitted) terms of ``names`` in ``lifting`` about hover (``u_hover`` (m,), N).

        Raises
        ------
        ConfigError
            Key ``key`` for a name the lifting does not have, a repeated name, or a non-list.
        """
        if isinstance(names, str) or not isinstance(names, Sequence):
            raise ConfigError(key, f"must be a list of lifted coordinate names, got {names!r}")
        names = tuple(str(n) for n in names)
        if len(set(names)) != len(names):
            raise ConfigError(key, f"repeats a coordinate: {list(names)}")
        unknown = [n for n in names if n not in lifting.names]
        if unknown:
            raise ConfigError(key, f"{unknown[0]!r} is not a coordinate of the lifting "
                              f"({lifting.dim} coordinates: {', '.join(lifting.names)})")
        columns = np.array([lifting.names.index(n) for n in names], dtype=np.int64)
        z_hover = lifting.lift(hover_state(), hover_state())
        return cls(names, columns, np.asarray(z_hover[columns], dtype=np.float64).reshape(-1),
                   np.asarray(u_hover, dtype=np.float64).reshape(-1))

    @classmethod
    def none(cls, m: int = INPUT_DIM) -> "Bilinear":
        """No bilinear terms: the plain linear model ``z+ = A z + B u``."""
        return cls((), np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(m))

    @classmethod
    def from_arrays(cls, names: ArrayLike, columns: ArrayLike, z_offset: ArrayLike, u_offset: ArrayLike,
                    N: ArrayLike, p: int, source: str = "model") -> "Bilinear":
        """Fitted terms as stored in ``identify/model.npz``, shapes checked against ``p`` lifted coordinates.

        Raises
        ------
        DataError
            Shapes that do not fit together, or a column outside ``[0, p)``.
        """
        names = tuple(str(n) for n in np.asarray(names).reshape(-1))
        columns = np.asarray(columns, dtype=np.int64).reshape(-1)
        z_offset = np.asarray(z_offset, dtype=np.float64).reshape(-1)
        u_offset = np.asarray(u_offset, dtype=np.float64).reshape(-1)
        N = np.asarray(N, dtype=np.float64)
        s, m = len(names), u_offset.size
        if columns.shape != (s,) or z_offset.shape != (s,) or N.shape != (p, s * m) or \
                (s and (columns.min() < 0 or columns.max() >= p)):
            raise DataError(f"{source}: bilinear terms do not fit together ({s} names, columns "
                            f"{columns.shape}, offsets {z_offset.shape}, N {N.shape}, p = {p}, m = {m})")
        return cls(names, columns, z_offset, u_offset, N)

    @property
    def size(self) -> int:
        """Number ``s`` of coordinates that multiply the inputs."""
        return len(self.names)

    def products(self, z: ArrayLike, u: ArrayLike) -> Array:
        """The regressors ``(z_S - z_S*) kron (u - u*)``, (..., s * m): entry ``i * m + j`` is coordinate ``i`` times input ``j``."""
        z, u = np.asarray(z, dtype=np.float64), np.asarray(u, dtype=np.float64)
        dz, du = z[..., self.columns] - self.z_offset, u - self.u_offset
        return (dz[..., :, None] * du[..., None, :]).reshape(dz.shape[:-1] + (-1,))

    def fitted(self, B_ext: ArrayLike) -> tuple[Array, "Bilinear"]:
        """``B`` (p, m) and these terms with ``N`` of a fit on the inputs ``[u, products]`` (p, m + s m)."""
        B_ext = np.asarray(B_ext, dtype=np.float64)
        m = self.u_offset.size
        if B_ext.shape[1] != m * (1 + self.size):
            raise DataError(f"input matrix has {B_ext.shape[1]} columns, expected {m * (1 + self.size)}")
        return B_ext[:, :m].copy(), replace(self, N=B_ext[:, m:].copy())

    def term(self, z: ArrayLike, u: ArrayLike) -> Array:
        """``N ((z_S - z_S*) kron (u - u*))`` (..., p) of a fitted model; zeros without terms."""
        if self.N is None:
            raise DataError("bilinear terms not fitted (N is missing)")
        return self.products(z, u) @ self.N.T

    def inputs(self, z: ArrayLike, u: ArrayLike) -> Array:
        """The regression's input columns ``[u, products]`` (..., m + s m)."""
        u = np.asarray(u, dtype=np.float64)
        return np.concatenate([u, self.products(z, u)], axis=-1) if self.size else u


def hover_thrusts(params: dict, source: str = "params") -> Array:
    """``u*`` (4,): each motor's hover thrust ``m g / 4``, N, from a ``params`` JSON with ``mass``, ``gravity``.

    Raises
    ------
    DataError
        ``params`` lacks a positive ``mass`` or ``gravity`` (``source`` names the file).
    """
    try:
        mass, gravity = float(params["mass"]), float(params["gravity"])
    except (KeyError, TypeError, ValueError):
        raise DataError(f"{source}: params needs numeric 'mass' (kg) and 'gravity' (m/s^2)") from None
    if not (mass > 0 and gravity > 0):
        raise DataError(f"{source}: params 'mass' and 'gravity' must be > 0, got {mass}, {gravity}")
    return np.full(INPUT_DIM, mass * gravity / INPUT_DIM)


@dataclass(frozen=True)
class Predictor:
    """The open-loop prediction model of an ``identify/model.npz``: ``A``, ``B``, ``C``, its lifting and terms."""

    A: Array
    B: Array
    C: Array
    lifting: Lifting
    bilinear: Bilinear

    @classmethod
    def from_model(cls, model: dict, source: str = "model") -> "Predictor":
        """Read the ``predictor_*`` arrays and the bilinear terms.

        Raises
        ------
        ArtifactError
            The stored lifting is unreadable or was never fitted.
        DataError
            Bilinear terms whose shapes do not fit the model.
        """
        lifting = Lifting.from_json(str(model["predictor_lifting"]), source=source)
        if not lifting.is_fitted:
            raise ArtifactError(source, "predictor_lifting: RBF centres missing (the lifting was never fitted)")
        terms = Bilinear.from_arrays(model["bilinear"], model["bilinear_columns"], model["bilinear_z_offset"],
                                     model["u_hover"], model["N"], lifting.dim, source)
        return cls(model["predictor_A"], model["predictor_B"], model["predictor_C"], lifting, terms)
