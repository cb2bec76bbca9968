"""Bilinear input terms of the lifted model: ``z+ = A z + B u + N [(z_S - z_S*) kron (u - u*), quad(u - u*)]``.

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

``quad(u - u*)`` (``identify.input_quadratic``, off by default) are the ``m (m + 1) / 2`` products
``(u_i - u*_i)(u_j - u*_j)``, ``i <= j``. Why: the one-step map of the rigid body is not linear in
the thrusts held over a step. ``omega_dot = J^-1 (tau(u) - omega x J omega)`` gives, at third
order in ``dt``, ``-(dt^3 / 3) J^-1 (alpha x J alpha)`` with ``alpha = J^-1 tau(u)``, a quadratic form of
the thrusts (RK4 keeps it to ``dt^4``). With the training dither it is ~6e-6 rad/s (RMS) a step,
larger than everything else the lifted model leaves out. Least squares without these columns pushes it into the
coefficients of the state terms, differently for each training mixture, and a family left out of
training is then predicted 5x worse (README, "Leave one family out"). Their gradient vanishes at
``u*``, so ``(A, B)`` stay the hover linearisation.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline.errors import ConfigError, DataError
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
    N : (p, s * m + q) array or None
        The fitted coefficients of the products (``None`` before the fit); ``q = m (m + 1) / 2``
        with ``input_quadratic``, else 0.
    input_quadratic : bool
        Whether the products ``(u_i - u*_i)(u_j - u*_j)``, ``i <= j``, are terms too.
    """

    names: tuple[str, ...]
    columns: NDArray[np.int64]
    z_offset: Array
    u_offset: Array
    N: Array | None = None
    input_quadratic: bool = False

    @classmethod
    def from_names(cls, lifting: Lifting, names: Sequence[str], u_hover: ArrayLike,
                   key: str = "bilinear", input_quadratic: bool = False) -> "Bilinear":
        """The (unfitted) terms of ``names`` in ``lifting`` about hover (``u_hover`` (m,), N).

        Raises
        ------
        ConfigError
            Key ``key`` for a name the lifting does not have, a repeated name, or a non-list;
            key ``input_quadratic`` for a value that is not a boolean.
        """
        if not isinstance(input_quadratic, (bool, np.bool_)):
            raise ConfigError("input_quadratic", f"must be true or false, got {input_quadratic!r}")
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
                   np.asarray(u_hover, dtype=np.float64).reshape(-1), input_quadratic=bool(input_quadratic))

    @classmethod
    def none(cls, m: int = INPUT_DIM) -> "Bilinear":
        """No bilinear terms: the plain linear model ``z+ = A z + B u``."""
        return cls((), np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(m))

    @classmethod
    def from_arrays(cls, names: ArrayLike, columns: ArrayLike, z_offset: ArrayLike, u_offset: ArrayLike,
                    N: ArrayLike, p: int, source: str = "model", input_quadratic: bool = False) -> "Bilinear":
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
        width = s * m + (m * (m + 1) // 2 if input_quadratic else 0)
        if columns.shape != (s,) or z_offset.shape != (s,) or N.shape != (p, width) or \
                (s and (columns.min() < 0 or columns.max() >= p)):
            raise DataError(f"{source}: bilinear terms do not fit together ({s} names, columns "
                            f"{columns.shape}, offsets {z_offset.shape}, N {N.shape}, p = {p}, m = {m}, "
                            f"input_quadratic = {bool(input_quadratic)})")
        return cls(names, columns, z_offset, u_offset, N, bool(input_quadratic))

    @property
    def size(self) -> int:
        """Number ``s`` of coordinates that multiply the inputs."""
        return len(self.names)

    @property
    def n_columns(self) -> int:
        """Number of product columns: ``s * m``, plus ``m (m + 1) / 2`` with ``input_quadratic``."""
        m = self.u_offset.size
        return self.size * m + (m * (m + 1) // 2 if self.input_quadratic else 0)

    def products(self, z: ArrayLike, u: ArrayLike) -> Array:
        """The regressors (..., n_columns): ``(z_S - z_S*) kron (u - u*)`` (entry ``i * m + j`` is
        coordinate ``i`` times input ``j``), then with ``input_quadratic`` the ``(u_i - u*_i)(u_j - u*_j)``,
        ``i <= j``, in row-major order of the upper triangle."""
        z, u = np.asarray(z, dtype=np.float64), np.asarray(u, dtype=np.float64)
        dz, du = z[..., self.columns] - self.z_offset, u - self.u_offset
        out = (dz[..., :, None] * du[..., None, :]).reshape(dz.shape[:-1] + (-1,))
        if not self.input_quadratic:
            return out
        rows, cols = np.triu_indices(du.shape[-1])
        return np.concatenate([out, du[..., rows] * du[..., cols]], axis=-1)

    def fitted(self, B_ext: ArrayLike) -> tuple[Array, "Bilinear"]:
        """``B`` (p, m) and these terms with ``N`` of a fit on the inputs ``[u, products]`` (p, m + n_columns)."""
        B_ext = np.asarray(B_ext, dtype=np.float64)
        m = self.u_offset.size
        if B_ext.shape[1] != m + self.n_columns:
            raise DataError(f"input matrix has {B_ext.shape[1]} columns, expected {m + self.n_columns}")
        return B_ext[:, :m].copy(), replace(self, N=B_ext[:, m:].copy())

    def term(self, z: ArrayLike, u: ArrayLike) -> Array:
        """``N ((z_S - z_S*) kron (u - u*))`` (..., p) of a fitted model; zeros without terms."""
        if self.N is None:
            raise DataError("bilinear terms not fitted (N is missing)")
        return self.products(z, u) @ self.N.T

    def input_jacobian(self, z: ArrayLike, u: ArrayLike) -> Array:
        """``d term / d u`` (K, p, m) at states ``z`` (K, p) and inputs ``u`` (K, m) of a fitted model."""
        if self.N is None:
            raise DataError("bilinear terms not fitted (N is missing)")
        z, u = np.atleast_2d(np.asarray(z, np.float64)), np.atleast_2d(np.asarray(u, np.float64))
        m, s = self.u_offset.size, self.size
        dz, du = z[:, self.columns] - self.z_offset, u - self.u_offset
        p = self.N.shape[0]
        jac = (dz @ self.N[:, :s * m].reshape(p, s, m).transpose(1, 0, 2).reshape(s, p * m)).reshape(-1, p, m)
        if self.input_quadratic:
            rows, cols = np.triu_indices(m)
            # d (du_a du_b) / d du_j = [a = j] du_b + [b = j] du_a: one (m, p m) matrix S with
            # jac += du @ S, S[b, (., a)] += N_ab and S[a, (., b)] += N_ab.
            S = np.zeros((m, p, m))
            quad = self.N[:, s * m:]
            for c, (a, b) in enumerate(zip(rows, cols)):
                S[b, :, a] += quad[:, c]
                S[a, :, b] += quad[:, c]
            jac += (du @ S.reshape(m, p * m)).reshape(-1, p, m)
        return jac

    def state_jacobian(self, z: ArrayLike, u: ArrayLike) -> Array:
        """``d term / d z`` (K, p, p) at states ``z`` (K, p) and inputs ``u`` (K, m) of a fitted model
        (non-zero only in the columns of ``z_S``)."""
        if self.N is None:
            raise DataError("bilinear terms not fitted (N is missing)")
        z, u = np.atleast_2d(np.asarray(z, np.float64)), np.atleast_2d(np.asarray(u, np.float64))
        m, s = self.u_offset.size, self.size
        jac = np.zeros(z.shape[:1] + (self.N.shape[0], z.shape[1]))
        jac[:, :, self.columns] = np.einsum("pim,km->kpi", self.N[:, :s * m].reshape(-1, s, m), u - self.u_offset)
        return jac

    def inputs(self, z: ArrayLike, u: ArrayLike) -> Array:
        """The regression's input columns ``[u, products]`` (..., m + n_columns)."""
        u = np.asarray(u, dtype=np.float64)
        return np.concatenate([u, self.products(z, u)], axis=-1) if self.n_columns else u


def hover_thrusts(params: dict, source: str = "params") -> Array:
    """``u*`` (4,): each motor's input at hover: the ``params`` JSON's ``hover_input`` (ingested
    flights, in their input unit), else ``m g / 4`` N from its ``mass`` and ``gravity``.

    Raises
    ------
    DataError
        ``params`` has neither a finite ``hover_input`` of 4 entries nor a positive ``mass`` and
        ``gravity`` (``source`` names the file).
    """
    if params.get("hover_input") is not None:
        u = np.asarray(params["hover_input"], dtype=np.float64)
        if u.shape != (INPUT_DIM,) or not np.all(np.isfinite(u)):
            raise DataError(f"{source}: params 'hover_input' must be {INPUT_DIM} finite numbers, got {params['hover_input']!r}")
        return u
    try:
        mass, gravity = float(params["mass"]), float(params["gravity"])
    except (KeyError, TypeError, ValueError):
        raise DataError(f"{source}: params needs numeric 'mass' (kg) and 'gravity' (m/s^2)") from None
    if not (mass > 0 and gravity > 0):
        raise DataError(f"{source}: params 'mass' and 'gravity' must be > 0, got {mass}, {gravity}")
    return np.full(INPUT_DIM, mass * gravity / INPUT_DIM)
