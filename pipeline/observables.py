"""Observable functions that lift the quadrotor state into the Koopman (EDMD) space.

The paper's lifting (eq. ``lift``) is

    Xi(x) = [1, x, p, pdot, sin(p), cos(p), vec(R x omega)]

built here from named, composable *families*, each chosen by one config entry
``{"name": <family>, ...params}``:

====================  ====  =========================================================================
family                size  coordinates
====================  ====  =========================================================================
``const``             1     ``1``
``x``                 13    the state itself (``p_x`` ... ``omega_z``, see :mod:`pipeline.state`)
``p``                 3     position ``p_x, p_y, p_z`` (m)
``pdot``              3     velocity ``v_x, v_y, v_z`` (m/s); named like the state, since it *is* it
``sin_p``             3     ``sin(p_x)`` ...  (argument in m, as the paper writes it)
``cos_p``             3     ``cos(p_x)`` ...
``R``                 9     ``R[i,j]``: vec of the body->world rotation matrix
``R_omega``           9     ``R_omega[i,j]``: vec(R hat(omega)) (1/s)
``thrust_axis_rate``  3     ``R_omega[i,2]``: ``R hat(omega) e3``, the rate of the thrust axis (1/s)
``thrust_axis_rate2`` 3     ``R_omega2[i,2]``: ``R hat(omega)^2 e3`` (1/s^2), the drift part of its rate
``poly``              var.  monomials of ``coords`` of total degree 2..``degree`` (``p_x*v_y``, ``p_x^2``)
``rbf``               var.  ``n_centres`` radial basis functions of ``coords`` (``rbf0(p_x,p_y)``)
====================  ====  =========================================================================

Conventions
-----------
* ``vec`` stacks columns, as the paper defines it: coordinate ``3*j + i`` is entry ``[i, j]``.
  Names carry the zero-based (row, column) of the 3x3 matrix, as numpy indexes it.
* ``R`` is evaluated with the polynomial formula of :func:`pipeline.rotation.quat_to_rotmat`
  without renormalising ``q``: the simulator keeps ``q`` unit, and a polynomial lifting stays
  smooth everywhere (also for the slightly non-unit quaternions a linear model predicts).
* Names are unique. A coordinate whose name already occurred (the paper's set repeats ``p`` and
  ``pdot``, which are already in ``x``) gets a suffix ``#2``, ``#3``...; ``dedup=True`` drops
  such repeats instead. Names identify functions: two coordinates with one name are the same
  function (monomials name their factors in state order; RBFs are numbered across the lifting).
* RBF centres are drawn, with a seeded generator, from the training states given to
  :meth:`Lifting.fit`; everything else needs no data. The lifting, fitted centres included,
  serialises with :meth:`Lifting.to_json` so later stages lift new states identically.

Adding a family takes one module and one YAML option: the module subclasses
:class:`ObservableFamily` and registers a builder in :data:`OBSERVABLE_FAMILIES` (called with the
entry's parameters as keywords); a lifting's entry names it, with the module to import under
``module`` (``{"name": "speed2", "module": "my_package.speed2"}``), and the module is stored with
the lifting, so :meth:`Lifting.from_json` imports it again.
"""

from __future__ import annotations

import itertools
import json
import math
import inspect
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from pipeline.errors import ArtifactError, ConfigError, DataError
from pipeline.registry import Registry
from pipeline.rotation import hat, quat_conjugate, quat_multiply, quat_to_rotmat
from pipeline.state import ANGULAR_VELOCITY, POSITION, QUATERNION, STATE_DIM, STATE_NAMES, VELOCITY

Array = NDArray[np.float64]

_CONFIG_KEY = "observables"
_JSON_FORMAT = "koopman-quad/lifting"
_JSON_VERSION = 1
RBF_KERNELS: tuple[str, ...] = ("gaussian", "thin_plate")
#: Frames a lifting evaluates states in: ``world`` as recorded, or ``heading`` (see :func:`to_frame`).
FRAMES: tuple[str, ...] = ("world", "heading")


def _heading_twist(anchor: Array) -> Array:
    """Unit quaternion (..., 4) of the anchor attitude's rotation about the world z axis.

    The twist of the swing-twist split ``q = t (x) s`` about world z: ``t ~ [q_w, 0, 0, q_z]``.
    Rotating the world by ``qz(a)`` maps ``t`` to ``qz(a) (x) t`` exactly (no angle wraps, and
    ``q -> -q`` flips ``t`` with it), which is what makes :func:`to_frame` equivariant.
    """
    q = anchor[..., QUATERNION]
    t = np.zeros(q.shape)
    t[..., 0], t[..., 3] = q[..., 0], q[..., 3]
    norm = np.sqrt(t[..., 0] ** 2 + t[..., 3] ** 2)[..., None]
    # Only an upside-down anchor (roll = 180 deg) has no heading; it gets the identity.
    return np.where(norm > 1e-9, t / np.where(norm > 1e-9, norm, 1.0), [1.0, 0.0, 0.0, 0.0])


def _yaw_rotation(twist: Array) -> Array:
    """Rotation matrices (..., 3, 3) of twist quaternions about z (..., 4)."""
    w, z = twist[..., 0], twist[..., 3]
    c, s = w * w - z * z, 2.0 * w * z
    out = np.zeros(twist.shape[:-1] + (3, 3))
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1], out[..., 2, 2] = c, -s, s, c, 1.0
    return out


def to_frame(x: Any, anchor: Any) -> Array:
    """States ``x`` (..., 13) in the frame that sits at ``anchor`` (..., 13) and turns with its heading.

    With ``t`` the anchor's heading twist (rotation ``R_t`` about world z) and ``p_a`` its
    position: ``p' = R_t^T (p - p_a)``, ``v' = R_t^T v``, ``q' = t^* (x) q``, ``omega' = omega``
    (body rates do not change). The quadrotor's dynamics are invariant under rotations about
    the world vertical and translations, so a model identified in this frame serves every
    heading and place; a flight and the same flight rotated about z and translated give the
    same frame coordinates (to rounding). ``anchor`` broadcasts against ``x``.
    """
    x, anchor = np.asarray(x, dtype=np.float64), np.asarray(anchor, dtype=np.float64)
    twist = _heading_twist(anchor)
    rot_t = np.swapaxes(_yaw_rotation(twist), -1, -2)
    out = np.empty(np.broadcast_shapes(x.shape, anchor.shape))
    out[..., POSITION] = np.einsum("...ij,...j->...i", rot_t, x[..., POSITION] - anchor[..., POSITION])
    out[..., VELOCITY] = np.einsum("...ij,...j->...i", rot_t, x[..., VELOCITY])
    out[..., QUATERNION] = quat_multiply(quat_conjugate(twist), x[..., QUATERNION])
    out[..., ANGULAR_VELOCITY] = x[..., ANGULAR_VELOCITY]
    return out


def from_frame(x_frame: Any, anchor: Any) -> Array:
    """Inverse of :func:`to_frame`: world states (..., 13) of frame states anchored at ``anchor``."""
    x, anchor = np.asarray(x_frame, dtype=np.float64), np.asarray(anchor, dtype=np.float64)
    twist = _heading_twist(anchor)
    rot = _yaw_rotation(twist)
    out = np.empty(np.broadcast_shapes(x.shape, anchor.shape))
    out[..., POSITION] = np.einsum("...ij,...j->...i", rot, x[..., POSITION]) + anchor[..., POSITION]
    out[..., VELOCITY] = np.einsum("...ij,...j->...i", rot, x[..., VELOCITY])
    out[..., QUATERNION] = quat_multiply(twist, x[..., QUATERNION])
    out[..., ANGULAR_VELOCITY] = x[..., ANGULAR_VELOCITY]
    return out


def paper_observables() -> list[dict[str, Any]]:
    """Config entries of the paper's lifting ``[1, x, p, pdot, sin p, cos p, vec(R hat(omega))]``.

    Returns
    -------
    list of dict
        A fresh list (35 coordinates without dedup, 29 with).
    """
    return [{"name": n} for n in ("const", "x", "p", "pdot", "sin_p", "cos_p", "R_omega")]


def _vec(m: Array) -> Array:
    """Column-stacked vec of matrices (..., 3, 3) -> (..., 9)."""
    return np.swapaxes(m, -1, -2).reshape(m.shape[:-2] + (9,))


def _matrix_names(label: str) -> list[str]:
    return [f"{label}[{i},{j}]" for j in range(3) for i in range(3)]


class ObservableFamily:
    """A block of ``k`` lifted coordinates, the building block of :class:`Lifting`.

    Subclasses implement :meth:`names` and :meth:`evaluate`; a family whose coordinates depend
    on training data also implements :meth:`fit` and :attr:`is_fitted`. :class:`Lifting` sets
    ``family`` (the registered name) and ``config`` (the entry it was built from) after building.
    """

    family: str = ""
    config: Mapping[str, Any] = {}

    def names(self) -> list[str]:
        """``k`` names, one per coordinate; a name identifies the function (see the module docstring)."""
        raise NotImplementedError

    def evaluate(self, x: Array) -> Array:
        """The coordinates (..., k) of states ``x`` (..., 13), float64."""
        raise NotImplementedError

    def params(self) -> dict[str, Any]:
        """The config entry that rebuilds this family (``name``, ``module``, parameters)."""
        return dict(self.config) or {"name": self.family}

    def fit(self, x_train: Array, rng: np.random.Generator) -> None:
        """Fit data-dependent coordinates on training states (M, 13) with a seeded ``rng``; a no-op here."""

    @property
    def is_fitted(self) -> bool:
        """Whether the family can be evaluated (always, unless it depends on data)."""
        return True


class _Const(ObservableFamily):
    family = "const"

    def names(self) -> list[str]:
        return ["1"]

    def evaluate(self, x: Array) -> Array:
        return np.ones(x.shape[:-1] + (1,))


class _StateSlice(ObservableFamily):
    """State coordinates taken as they are (``x``, ``p``, ``pdot``)."""

    def __init__(self, family: str, part: slice) -> None:
        self.family = family
        self.part = part

    def names(self) -> list[str]:
        return list(STATE_NAMES[self.part])

    def evaluate(self, x: Array) -> Array:
        return x[..., self.part].copy()


class _PositionTrig(ObservableFamily):
    """``sin`` or ``cos`` of each position coordinate."""

    def __init__(self, family: str, label: str, fn: Callable[[Array], Array]) -> None:
        self.family = family
        self.label = label
        self.fn = fn

    def names(self) -> list[str]:
        return [f"{self.label}({n})" for n in STATE_NAMES[POSITION]]

    def evaluate(self, x: Array) -> Array:
        return self.fn(x[..., POSITION])


class _Rotation(ObservableFamily):
    family = "R"

    def names(self) -> list[str]:
        return _matrix_names("R")

    def evaluate(self, x: Array) -> Array:
        return _vec(quat_to_rotmat(x[..., QUATERNION]))


class _RotationRate(ObservableFamily):
    """vec(R hat(omega)): the paper's ``vec(R x omega)``.

    ``R hat(omega)`` is exactly dR/dt for the body-frame angular velocity ``omega``, so these
    nine coordinates are the time derivative of the ``R`` family: with them the attitude
    kinematics ``R(t+dt) ~ R(t) + dt R hat(omega)`` are linear in the lifted state. Reading
    ``R x omega`` as the product with the vector ``R omega`` would give only 3 coordinates (and
    ``vec`` of a vector is the vector itself), so the matrix product is what vec(.) implies.
    """

    family = "R_omega"

    def names(self) -> list[str]:
        return _matrix_names("R_omega")

    def evaluate(self, x: Array) -> Array:
        r = quat_to_rotmat(x[..., QUATERNION])
        return _vec(r @ hat(x[..., ANGULAR_VELOCITY]))


class _ThrustAxisRate(ObservableFamily):
    """Rates of the thrust axis ``R e3``: ``R hat(omega) e3`` (order 1, 1/s; column 2 of
    ``R hat(omega)``) or ``R hat(omega)^2 e3`` (order 2, 1/s^2).

    ``d/dt (R e3) = R hat(omega) e3`` and ``d^2/dt^2 (R e3) = R hat(omega)^2 e3 + R hat(omega_dot) e3``.
    Over one step of length ``dt`` the translational dynamics ``v_dot = R e3 T / m - g e3`` turn
    the thrust with the axis: ``v+ = v + dt (R e3 T / m - g e3) + (dt^2 / 2) (R hat(omega) e3) T / m
    + (dt^3 / 6) (R hat(omega)^2 e3 + ...) T / m + ...``. These are products of these coordinates
    with the thrust, which ``identify.bilinear`` can name; without them the velocity update's
    ~1e-6 m/s a step is left to the other coefficients (README, "Leave one family out"). The
    order-1 names are those of the same functions in ``R_omega``.
    """

    def __init__(self, order: int) -> None:
        self.order = order
        self.family = "thrust_axis_rate" if order == 1 else "thrust_axis_rate2"

    def names(self) -> list[str]:
        label = "R_omega" if self.order == 1 else "R_omega2"
        return [f"{label}[{i},2]" for i in range(3)]

    def evaluate(self, x: Array) -> Array:
        r = quat_to_rotmat(x[..., QUATERNION])
        wx, wy, wz = (x[..., ANGULAR_VELOCITY][..., k:k + 1] for k in range(3))
        if self.order == 1:
            # R (omega x e3) = R[:, 0] omega_y - R[:, 1] omega_x
            return r[..., :, 0] * wy - r[..., :, 1] * wx
        # R omega x (omega x e3) = R (wx wz, wy wz, -(wx^2 + wy^2))
        return r[..., :, 0] * (wx * wz) + r[..., :, 1] * (wy * wz) - r[..., :, 2] * (wx * wx + wy * wy)


class _Poly(ObservableFamily):
    """All monomials of ``coords`` with total degree 2..``degree``."""

    family = "poly"

    def __init__(self, coords: tuple[int, ...], degree: int) -> None:
        self.coords = coords
        self.degree = degree
        n = len(coords)
        factors = [c for d in range(2, degree + 1) for c in itertools.combinations_with_replacement(range(n), d)]
        self.exponents = np.array([np.bincount(c, minlength=n) for c in factors], dtype=np.int64)
        # Monomials of one degree as a product of gathered columns: ~5x faster than powers.
        self._by_degree = [(np.array([i for i, c in enumerate(factors) if len(c) == d]),
                            np.array([c for c in factors if len(c) == d]).T)
                           for d in range(2, degree + 1)]

    def names(self) -> list[str]:
        out = []
        for row in self.exponents:
            factors = [STATE_NAMES[self.coords[c]] + (f"^{e}" if e > 1 else "")
                       for c, e in enumerate(row) if e > 0]
            out.append("*".join(factors))
        return out

    def params(self) -> dict[str, Any]:
        return {"name": self.family, "coords": [STATE_NAMES[c] for c in self.coords],
                "degree": self.degree}

    def evaluate(self, x: Array) -> Array:
        xs = x[..., list(self.coords)]
        out = np.empty(xs.shape[:-1] + (len(self.exponents),))
        for rows, cols in self._by_degree:
            part = xs[..., cols[0]]
            for c in cols[1:]:
                part = part * xs[..., c]
            out[..., rows] = part
        return out


class _Rbf(ObservableFamily):
    """Radial basis functions of ``coords`` around centres drawn from training states.

    With ``r`` the Euclidean distance to a centre (in the coordinates' own units) and ``s`` the
    length scale ``shape``: ``gaussian`` is ``exp(-r^2 / (2 s^2))``; ``thin_plate`` is
    ``(r/s)^2 log(r/s)`` (0 at the centre, its limit).
    """

    family = "rbf"

    def __init__(self, coords: tuple[int, ...], n_centres: int, kernel: str, shape: float,
                 first_index: int) -> None:
        self.coords = coords
        self.n_centres = n_centres
        self.kernel = kernel
        self.shape = shape
        self.first_index = first_index
        self.centres: Array | None = None

    def names(self) -> list[str]:
        args = ",".join(STATE_NAMES[c] for c in self.coords)
        return [f"rbf{self.first_index + k}({args})" for k in range(self.n_centres)]

    def params(self) -> dict[str, Any]:
        return {"name": self.family, "coords": [STATE_NAMES[c] for c in self.coords],
                "n_centres": self.n_centres, "kernel": self.kernel, "shape": self.shape}

    @property
    def is_fitted(self) -> bool:
        return self.centres is not None

    def fit(self, x_train: Array, rng: np.random.Generator) -> None:
        if x_train.shape[0] < self.n_centres:
            raise DataError(f"rbf{self.first_index}: n_centres={self.n_centres} exceeds the "
                            f"{x_train.shape[0]} training states")
        rows = rng.choice(x_train.shape[0], size=self.n_centres, replace=False)
        self.centres = x_train[rows][:, list(self.coords)].copy()

    def _diff(self, x: Array) -> Array:
        if self.centres is None:
            raise RuntimeError(f"rbf{self.first_index}: Lifting.fit(x_train) must be called "
                               "before lifting")
        return x[..., None, list(self.coords)] - self.centres

    def evaluate(self, x: Array) -> Array:
        rho2 = np.sum(self._diff(x) ** 2, axis=-1) / self.shape**2
        if self.kernel == "gaussian":
            return np.exp(-0.5 * rho2)
        # 0.5 rho^2 log(rho^2) = rho^2 log(rho); the masked log keeps the centre's value at its
        # limit 0 without a log(0) warning.
        return 0.5 * rho2 * np.log(np.where(rho2 > 0, rho2, 1.0))


#: Observable family name -> builder, called with the entry's parameters as keywords (a parameter
#: without a default is required); it returns the :class:`ObservableFamily`.
OBSERVABLE_FAMILIES: Registry[Callable[..., ObservableFamily]] = Registry("observable")
#: Keys of an observable entry that are not parameters of its family.
RESERVED_KEYS: tuple[str, ...] = ("name", "module")
for _name, _build in {
    "const": _Const,
    "x": lambda: _StateSlice("x", slice(0, STATE_DIM)),
    "p": lambda: _StateSlice("p", POSITION),
    "pdot": lambda: _StateSlice("pdot", VELOCITY),
    "sin_p": lambda: _PositionTrig("sin_p", "sin", np.sin),
    "cos_p": lambda: _PositionTrig("cos_p", "cos", np.cos),
    "R": _Rotation,
    "R_omega": _RotationRate,
    "thrust_axis_rate": lambda: _ThrustAxisRate(1),
    "thrust_axis_rate2": lambda: _ThrustAxisRate(2),
}.items():
    OBSERVABLE_FAMILIES.register(_name, _build)


def _parse_coords(key: str, value: Any) -> tuple[int, ...]:
    """State indices (in state order) of a non-empty list of distinct state names."""
    if isinstance(value, str) or not isinstance(value, Sequence) or len(value) == 0:
        raise ConfigError(key, f"must be a non-empty list of state names, got {value!r}")
    valid = ", ".join(STATE_NAMES)
    idx = []
    for name in value:
        if name not in STATE_NAMES:
            raise ConfigError(key, f"unknown state coordinate {name!r}; valid: {valid}")
        idx.append(STATE_NAMES.index(name))
    if len(set(idx)) != len(idx):
        raise ConfigError(key, f"lists a coordinate twice: {list(value)}")
    return tuple(sorted(idx))


def _parse_int(key: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ConfigError(key, f"must be an integer >= {minimum}, got {value!r}")
    if value < minimum:
        raise ConfigError(key, f"must be >= {minimum}, got {value}")
    return int(value)


def _parse_shape(key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ConfigError(key, f"must be a number > 0, got {value!r}")
    if not (math.isfinite(value) and value > 0):
        raise ConfigError(key, f"must be > 0, got {value}")
    return float(value)


@OBSERVABLE_FAMILIES.register("poly")
def _build_poly(coords: Sequence[str] | None = None, degree: int = 2) -> ObservableFamily:
    return _Poly(_parse_coords("coords", coords), _parse_int("degree", degree, 2))


@OBSERVABLE_FAMILIES.register("rbf")
def _build_rbf(coords: Sequence[str] | None = None, n_centres: int | None = None, kernel: str = "gaussian",
               shape: float = 1.0) -> ObservableFamily:
    coords_idx = _parse_coords("coords", coords)
    if kernel not in RBF_KERNELS:
        raise ConfigError("kernel", f"must be one of {', '.join(RBF_KERNELS)}, got {kernel!r}")
    # Numbered across the lifting by Lifting.from_config.
    return _Rbf(coords_idx, _parse_int("n_centres", n_centres, 1), str(kernel), _parse_shape("shape", shape), 0)


#: Parameters of poly and rbf that are required although their builders default them to None
#: (so that a missing one is reported by name rather than as a Python TypeError).
_REQUIRED = {"poly": ("coords",), "rbf": ("coords", "n_centres")}


def _build_family(index: int, entry: Any) -> ObservableFamily:
    """The family of config entry number ``index``."""
    key = f"{_CONFIG_KEY}.{index}"
    if not isinstance(entry, Mapping) or "name" not in entry:
        raise ConfigError(key, f"must be a mapping with a 'name', got {entry!r}")
    name = entry["name"]
    build = OBSERVABLE_FAMILIES.get_entry(name, _CONFIG_KEY, entry.get("module"))
    signature = inspect.signature(build).parameters
    allowed = [k for k, p in signature.items() if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
    unknown = sorted(str(k) for k in entry if k not in RESERVED_KEYS and k not in allowed)
    if unknown:
        raise ConfigError(f"{key}.{unknown[0]}", f"unknown parameter of {name!r}; valid: "
                          + (", ".join(allowed) if allowed else "none"))
    required = [k for k in allowed if signature[k].default is inspect.Parameter.empty
                or (k in _REQUIRED.get(name, ()) and entry.get(k) is None)]
    for k in required:
        if entry.get(k) is None:
            raise ConfigError(f"{key}.{k}", f"is required by {name!r}")
    try:
        family = build(**{k: entry[k] for k in allowed if k in entry})
    except ConfigError as err:
        raise err.prefixed(key) from None
    family.family = str(name)
    family.config = dict(entry)
    return family


def _as_states(x: Any, what: str) -> Array:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 0 or x.shape[-1] != STATE_DIM:
        raise DataError(f"{what}: expected states of shape (..., {STATE_DIM}), got {x.shape}")
    return x


class Lifting:
    """A lifting ``z = Xi(x)`` assembled from observable families (see the module docstring).

    Build it with :meth:`from_config` or :meth:`from_json`, not the constructor.

    Attributes
    ----------
    names : list of str
        One unique, readable name per lifted coordinate, in order.
    dim : int
        Number of lifted coordinates ``p``.
    C : ndarray, shape (13, p)
        0/1 selection with ``x = C @ z`` (first occurrence of each state coordinate).
    state_columns : ndarray of int, shape (13,)
        Column of ``z`` holding each state coordinate (``C[i, state_columns[i]] == 1``).
    constant_column : int or None
        Column of the constant ``1``, if the lifting has one.
    """

    def __init__(self, families: list[ObservableFamily], dedup: bool, seed: int, frame: str = "world") -> None:
        self._families = families
        self.dedup = dedup
        self.seed = seed
        self.frame = frame
        raw = [n for f in families for n in f.names()]
        seen: dict[str, int] = {}
        names, keep = [], []
        for col, name in enumerate(raw):
            seen[name] = seen.get(name, 0) + 1
            if seen[name] == 1:
                names.append(name)
                keep.append(col)
            elif not dedup:
                names.append(f"{name}#{seen[name]}")
                keep.append(col)
        self.names: list[str] = names
        self._keep = np.array(keep, dtype=np.int64)
        missing = [n for n in STATE_NAMES if n not in seen]
        if missing:
            raise ConfigError(_CONFIG_KEY, "must include the state x (or p, pdot, ...) so that "
                              f"x = C z; missing: {', '.join(missing)}")
        self.state_columns = np.array([names.index(n) for n in STATE_NAMES], dtype=np.int64)
        self.C = np.zeros((STATE_DIM, len(names)))
        self.C[np.arange(STATE_DIM), self.state_columns] = 1.0
        self.constant_column: int | None = names.index("1") if "1" in seen else None

    @classmethod
    def from_config(cls, entries: Sequence[Mapping[str, Any]], dedup: bool = False,
                    seed: int = 0, frame: str = "world") -> "Lifting":
        """Build a lifting from config entries ``[{"name": family, ...params}, ...]``.

        Parameters
        ----------
        entries
            Observable families in order; see :data:`OBSERVABLE_FAMILIES` and the module
            docstring. ``poly`` takes ``coords`` (state names) and ``degree`` (>= 2, default 2);
            ``rbf`` takes ``coords``, ``n_centres`` (>= 1), ``kernel`` (``gaussian`` default, or
            ``thin_plate``) and ``shape`` (length scale > 0, units of ``coords``, default 1).
        dedup
            Drop coordinates whose name already occurred instead of suffixing them ``#2``...
        seed
            Seed of the RBF centre draws; entry ``i`` uses the stream ``(seed, i)``.
        frame
            ``world`` (lift states as they are) or ``heading`` (:meth:`lift` evaluates them in
            the frame of an anchor state, :func:`to_frame`).

        Raises
        ------
        ConfigError
            Unknown family, parameter or state name, an invalid value, or a lifting that does
            not contain every state coordinate.
        """
        if isinstance(entries, (str, Mapping)) or not isinstance(entries, Sequence) or not entries:
            raise ConfigError(_CONFIG_KEY, f"must be a non-empty list of entries, got {entries!r}")
        seed = _parse_int("seed", seed, 0)
        families: list[ObservableFamily] = []
        next_rbf = 0
        for i, entry in enumerate(entries):
            family = _build_family(i, entry)
            if isinstance(family, _Rbf):
                family.first_index = next_rbf
                next_rbf += family.n_centres
            families.append(family)
        if frame not in FRAMES:
            raise ConfigError("frame", f"unknown frame {frame!r}; valid: {', '.join(FRAMES)}")
        return cls(families, bool(dedup), seed, frame)

    def subset(self, entries: Sequence[Mapping[str, Any]],
               key: str = _CONFIG_KEY) -> tuple["Lifting", NDArray[np.int64]]:
        """A lifting of ``entries`` whose every coordinate is one of this lifting's, and their columns here.

        Same ``dedup``, ``seed`` and ``frame`` as this lifting, so ``self.lift(x, a)[..., columns]``
        equals ``sub.lift(x, a)``: a model of the smaller lifting is fitted on columns of data
        lifted once (``identify.control_observables``).

        Raises
        ------
        ConfigError
            Key ``key``: invalid entries, an ``rbf`` family (its centres are drawn per lifting), or
            a coordinate this lifting does not have.
        """
        sub = Lifting.from_config(entries, dedup=self.dedup, seed=self.seed, frame=self.frame)
        if any(isinstance(f, _Rbf) for f in sub._families):
            raise ConfigError(key, "rbf observables cannot be selected from another lifting")
        missing = [n for n in sub.names if n not in self.names]
        if missing:
            raise ConfigError(key, f"{missing[0]!r} is not a coordinate of the lifted data "
                              f"({self.dim} coordinates)")
        return sub, np.array([self.names.index(n) for n in sub.names], dtype=np.int64)

    @property
    def dim(self) -> int:
        """Number of lifted coordinates ``p``."""
        return len(self.names)

    @property
    def is_fitted(self) -> bool:
        """Whether every data-dependent family (RBF) has its centres."""
        return all(f.is_fitted for f in self._families)

    def fit(self, x_train: Any) -> "Lifting":
        """Draw RBF centres from training states (a no-op without RBF families).

        Parameters
        ----------
        x_train : array_like, shape (M, 13)
            Training states; each RBF family picks ``n_centres`` distinct rows with the
            generator seeded by ``(seed, entry index)``, so a refit gives the same centres.

        Returns
        -------
        Lifting
            ``self``.

        Raises
        ------
        DataError
            Wrong shape, non-finite values, or fewer rows than some ``n_centres``.
        """
        x_train = _as_states(x_train, "Lifting.fit")
        if x_train.ndim != 2:
            raise DataError(f"Lifting.fit: expected states of shape (M, {STATE_DIM}), "
                            f"got {x_train.shape}")
        if not np.all(np.isfinite(x_train)):
            raise DataError("Lifting.fit: training states contain NaN or inf")
        for i, family in enumerate(self._families):
            family.fit(x_train, np.random.default_rng([self.seed, i]))
        return self

    def __call__(self, x: Any) -> Array:
        """Lift states.

        Parameters
        ----------
        x : array_like, shape (..., 13)
            States (see :mod:`pipeline.state`).

        Returns
        -------
        ndarray, shape (..., p)
            Lifted states, float64, columns as in :attr:`names`.
        """
        x = _as_states(x, "Lifting")
        z = np.concatenate([f.evaluate(x) for f in self._families], axis=-1)
        return z[..., self._keep]

    def lift(self, x: Any, anchor: Any) -> Array:
        """Lift states in this lifting's frame: ``Xi(to_frame(x, anchor))``, or ``Xi(x)`` for ``world``.

        Parameters
        ----------
        x : array_like, shape (..., 13)
            States.
        anchor : array_like, broadcastable to ``x``
            The state that fixes the frame: a prediction window's first state, or the current
            reference of a controller. Ignored by a ``world`` lifting.
        """
        if self.frame == "world":
            return self(x)
        return self(to_frame(_as_states(x, "Lifting.lift"), _as_states(anchor, "Lifting.lift anchor")))

    def to_world(self, x: Any, anchor: Any) -> Array:
        """States (..., 13) in this lifting's frame anchored at ``anchor`` back in the world frame."""
        return np.asarray(x, dtype=np.float64) if self.frame == "world" else from_frame(x, anchor)

    def to_json(self) -> str:
        """Serialise the lifting, fitted RBF centres included, as a JSON string.

        Floats are written with Python's shortest round-trip repr, so :meth:`from_json` lifts
        bit-identically.
        """
        entries = []
        for family in self._families:
            entry = family.params()
            if isinstance(family, _Rbf) and family.centres is not None:
                entry["centres"] = family.centres.tolist()
            entries.append(entry)
        return json.dumps({"format": _JSON_FORMAT, "version": _JSON_VERSION, "dedup": self.dedup,
                           "seed": self.seed, "frame": self.frame, "observables": entries})

    @classmethod
    def from_json(cls, text: str, source: str = "lifting") -> "Lifting":
        """Rebuild a lifting written by :meth:`to_json`.

        Parameters
        ----------
        text
            The JSON string.
        source
            Where the text came from (a file path), named in error messages.

        Raises
        ------
        ArtifactError
            Not a lifting of this format/version, invalid entries or malformed centres.
        """
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ArtifactError(source,
                                f"not valid JSON ({exc.msg} at line {exc.lineno})") from None
        if not isinstance(doc, dict) or doc.get("format") != _JSON_FORMAT:
            raise ArtifactError(source, f"not a {_JSON_FORMAT} document")
        if doc.get("version") != _JSON_VERSION:
            raise ArtifactError(source, f"unsupported lifting version {doc.get('version')!r}, "
                                f"expected {_JSON_VERSION}")
        entries = doc.get("observables")
        if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
            raise ArtifactError(source, "'observables' must be a list of entries")
        centres = [e.get("centres") for e in entries]
        try:
            lifting = cls.from_config([{k: v for k, v in e.items() if k != "centres"}
                                       for e in entries],
                                      dedup=bool(doc.get("dedup", False)), seed=doc.get("seed", 0),
                                      frame=doc.get("frame", "world"))
        except ConfigError as exc:
            raise ArtifactError(source, str(exc)) from None
        for i, (family, c) in enumerate(zip(lifting._families, centres)):
            if c is None:
                continue
            if not isinstance(family, _Rbf):
                raise ArtifactError(source, f"observables.{i}: only rbf entries have centres")
            try:
                arr = np.asarray(c, dtype=np.float64)
            except (TypeError, ValueError):
                arr = np.empty(0)
            expected = (family.n_centres, len(family.coords))
            if arr.shape != expected or not np.all(np.isfinite(arr)):
                raise ArtifactError(source, f"observables.{i}.centres: expected finite "
                                    f"{expected} array")
            family.centres = arr
        return lifting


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


def lift_settings(cfg: Mapping[str, Any], seed: int) -> tuple[Lifting, int]:
    """The (unfitted) lifting and the frame window (steps) of a ``lift`` config section, checked.

    Raises
    ------
    ConfigError
        Keyed within the section (``frame_window``, ``observables.1.coords``, ...).
    """
    window = cfg["frame_window"]
    if isinstance(window, bool) or not isinstance(window, int) or window < 1:
        raise ConfigError("frame_window", f"must be an integer >= 1 (steps), got {window!r}")
    return Lifting.from_config(cfg["observables"], dedup=cfg["dedup"], seed=int(seed), frame=cfg["frame"]), window
