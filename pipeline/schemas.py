"""What every npz artifact must hold: each key a stage reads, with kind, shape and finiteness.

A schema maps a key to a :class:`Spec`: the kind of its dtype (``real`` floating, ``complex``,
``int``, ``str`` or ``json``, a string holding a JSON document), its shape (each dimension an
int, ``None`` for any, or a name such as ``"K"`` or ``"N+1"`` that must agree wherever it
appears) and whether its numbers must be finite. :data:`ARTIFACTS` holds the schema of each
artifact by its path relative to ``artifacts_dir``; stages check their inputs against it when
they load them, and ``python -m pipeline.inspect --verify`` checks every artifact it finds.

An older shape-only schema (key -> shape tuple) is still accepted by :func:`check_arrays`.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline.errors import ArtifactError

#: Shape entry: an int (exact), ``None`` (any) or a name with an optional offset (``"N+1"``).
Dim = int | str | None

_DIM = re.compile(r"\A([A-Za-z_][A-Za-z0-9_]*)(?:([+-])(\d+))?\Z")
_KINDS = {"real": "f", "complex": "fc", "int": "iu", "str": "U"}
_DOUBLE = (np.dtype(np.float64), np.dtype(np.complex128))


@dataclass(frozen=True)
class Spec:
    """One key of a schema.

    Attributes
    ----------
    kind
        ``"real"`` (float64), ``"complex"`` (float64 or complex128), ``"int"``,
        ``"str"``, ``"json"`` (a string holding JSON; ``required`` top-level keys), or ``None``
        (any dtype: shape-only schemas).
    shape
        Expected shape, see the module docstring.
    finite
        Numbers must be finite (no NaN, no inf).
    values
        For ``str``: the allowed values.
    minimum
        For ``int``: the smallest allowed value.
    required
        For ``json``: the document must be an object with these keys.
    positive
        For ``json``: keys whose values must be finite numbers > 0.
    """

    kind: str | None
    shape: tuple[Dim, ...]
    finite: bool = True
    values: tuple[str, ...] | None = None
    minimum: int | None = None
    required: tuple[str, ...] = ()
    positive: tuple[str, ...] = ()


def real(*shape: Dim, finite: bool = True) -> Spec:
    return Spec("real", shape, finite=finite)


def complex_(*shape: Dim, finite: bool = True) -> Spec:
    return Spec("complex", shape, finite=finite)


def integer(*shape: Dim, minimum: int | None = None) -> Spec:
    return Spec("int", shape, minimum=minimum)


def text(*shape: Dim, values: Sequence[str] | None = None) -> Spec:
    return Spec("str", shape, values=None if values is None else tuple(values))


def json_text(required: Sequence[str] = (), positive: Sequence[str] = ()) -> Spec:
    return Spec("json", (), required=tuple(required), positive=tuple(positive))


SPLITS = ("train", "test")

TRAJECTORIES = {
    "t": real("N+1"), "x": real("K", "N+1", 13), "u": real("K", "N", 4),
    "x_ref": real("K", "N+1", 13), "acc_ref": real("K", "N+1", 3), "jerk_ref": real("K", "N+1", 3),
    "u_ref": real("K", "N+1", 4), "split": text("K", values=SPLITS), "labels": text("K"),
    "params": json_text(required=("dt",), positive=("dt",)),
}
LIFTED = {
    "z": real("M", "p_lift"), "z_next": real("M", "p_lift"), "u": real("M", 4),
    "traj": integer("M", minimum=0), "step": integer("M", minimum=0),
    "split": text("M", values=SPLITS), "names": text("p_lift"), "C": real(13, "p_lift"),
    "lifting": json_text(required=("observables",)), "u_hover": real(4),
}
MODEL = {
    "A": real("p", "p"), "B": real("p", 4), "C": real(13, "p"), "method": text(),
    "names": text("p"), "lifting": json_text(required=("observables",)),
    "singular_values": real(None, finite=False), "condition_number": real(finite=False),
    "rank": integer(minimum=0), "residual_rms": real("p", finite=False), "info": json_text(),
    # The open-loop prediction model (identify.control_observables: A, B above are the controllers')
    # with its bilinear input terms (pipeline.bilinear), s coordinates; s = 0 for a linear model.
    "predictor_A": real("p_pred", "p_pred"), "predictor_B": real("p_pred", 4), "predictor_C": real(13, "p_pred"),
    "predictor_names": text("p_pred"), "predictor_lifting": json_text(required=("observables",)),
    "N": real("p_pred", None), "bilinear": text(None), "bilinear_columns": integer(None, minimum=0),
    "bilinear_z_offset": real(None), "u_hover": real(4),
    # 1: N's last m (m + 1) / 2 columns are the thrusts' own products (identify.input_quadratic).
    "bilinear_input_quadratic": integer(minimum=0),
    # How to predict with it (pipeline.model): format version, re-lift period (0: lift once),
    # sample time (s), vehicle, and the names and units of the state and input coordinates.
    "model_format": text(), "model_version": integer(minimum=1), "relift_steps": integer(minimum=0),
    "dt": real(), "vehicle": json_text(required=("mass", "gravity")),
    "state_names": text(13), "state_units": text(13), "input_names": text(4), "input_units": text(4),
}
LQR = {
    "K": real(4, "q"), "T": real("q", "p"), "K_lifted": real(4, "p"), "P": real("q", "q"),
    "A_design": real("q", "q"), "B_design": real("q", 4), "Q": real("q", "q"), "R": real(4, 4),
    "Q_physical": real(12, 12), "eig_open": complex_(None), "eig_closed": complex_(None),
    "spectral_radius_open": real(), "spectral_radius_closed": real(), "dare_residual": real(),
    "report": json_text(),
}
WINDOWS = {
    "traj": integer("W", minimum=0), "start": integer("W", minimum=0),
    "horizon": integer("W", minimum=1), "split": text(values=SPLITS),
}
NRMSE_HORIZON = {"steps": integer("H", minimum=1)}

#: The columns the reports read from each of evaluate's CSV tables (``nrmse.csv``,
#: ``closed_loop.csv``, ``hover_recovery.csv``), and their kinds.
NRMSE_COLUMNS = {"horizon": "int", "group": "str", "mean": "float", "std": "float"}
CLOSED_LOOP_COLUMNS = {"controller": "str", "group": "str", "rms_mean": "float", "n_flights": "int",
                       "n_diverged": "int"}
HOVER_COLUMNS = {"controller": "str", "n_trials": "int", "success_rate": "float", "n_diverged": "int"}

#: Schema of each npz artifact, by its path relative to ``artifacts_dir``.
ARTIFACTS: dict[str, dict[str, Spec]] = {
    "simulate/trajectories.npz": TRAJECTORIES,
    "lift/lifted.npz": LIFTED,
    "identify/model.npz": MODEL,
    "design/lqr.npz": LQR,
    "evaluate/windows.npz": WINDOWS,
    "evaluate/nrmse_horizon.npz": NRMSE_HORIZON,
}


def _shape_text(shape: Sequence[Any]) -> str:
    parts = ["*" if d is None else str(d) for d in shape]
    return "(" + ", ".join(parts) + ("," if len(parts) == 1 else "") + ")"


def _dtype_text(value: Any) -> str:
    return "str" if isinstance(value, str) else str(np.asarray(value).dtype)


class Dims:
    """Sizes bound to dimension names, shared by every check that passes the same instance (so
    ``p`` of ``model.npz`` and of ``lqr.npz`` must agree when both are read by one stage)."""

    def __init__(self) -> None:
        self.bound: dict[str, tuple[int, str, str]] = {}

    def check(self, name: str, size: int, path: str, key: str) -> str | None:
        """Bind or compare ``name`` (seen with ``size`` in ``path``'s ``key``); the
        disagreement in words, or ``None``."""
        match = _DIM.match(name)
        if match is None:
            raise ValueError(f"bad dimension name {name!r}")
        base, sign, offset = match.group(1), match.group(2), int(match.group(3) or 0)
        value = size - offset if sign == "+" else size + offset
        known, known_path, known_key = self.bound.setdefault(base, (value, path, key))
        if known != value:
            where = f"key {known_key!r}" if known_path == path else f"{known_path} key {known_key!r}"
            return f"but {base} = {known} in {where}"
        return None


def _check_json(path: object, key: str, spec: Spec, value: str) -> None:
    try:
        doc = json.loads(value)
    except (ValueError, RecursionError) as exc:
        raise ArtifactError(path, f"key {key!r} is not valid JSON ({' '.join(str(exc).split())})") from None
    if not (spec.required or spec.positive):
        return
    if not isinstance(doc, dict):
        raise ArtifactError(path, f"key {key!r} must hold a JSON object, got {type(doc).__name__}")
    for name in spec.required:
        if name not in doc:
            raise ArtifactError(path, f"key {key!r} has no {name!r} entry")
    for name in spec.positive:
        number = doc.get(name)
        if (isinstance(number, bool) or not isinstance(number, (int, float))
                or not np.isfinite(number) or not number > 0):
            raise ArtifactError(path, f"key {key!r}: {name!r} must be a finite number > 0, got {number!r}")


def _check_values(path: object, key: str, spec: Spec, value: Any) -> None:
    if spec.kind is None:
        return
    kinds = _KINDS.get(spec.kind, "U")
    is_text = isinstance(value, str) or (isinstance(value, np.ndarray) and value.dtype.kind == "U")
    if spec.kind in ("str", "json"):
        if not is_text:
            raise ArtifactError(path, f"key {key!r} has dtype {_dtype_text(value)}, expected str")
    elif is_text or not isinstance(value, np.ndarray) or value.dtype.kind not in kinds:
        raise ArtifactError(path, f"key {key!r} has dtype {_dtype_text(value)}, expected {spec.kind}")
    elif spec.kind in ("real", "complex") and value.dtype not in _DOUBLE:
        # The numerics are float64 throughout: a float32 input would lose digits silently.
        raise ArtifactError(path, f"key {key!r} has dtype {value.dtype}, expected "
                                  f"{'float64' if spec.kind == 'real' else 'float64 or complex128'}")
    if spec.kind == "json":
        if not isinstance(value, str):
            raise ArtifactError(path, f"key {key!r} must be one string, got shape {np.shape(value)}")
        _check_json(path, key, spec, value)
    elif spec.kind == "str" and spec.values is not None:
        bad = sorted(set(np.ravel(np.asarray(value)).tolist()) - set(spec.values))
        if bad:
            raise ArtifactError(path, f"key {key!r} has value {bad[0]!r}; valid: {', '.join(spec.values)}")
    elif spec.kind in ("real", "complex") and spec.finite:
        finite = np.isfinite(value)
        if not finite.all():
            where = tuple(int(i) for i in np.argwhere(~finite)[0]) if value.ndim else ()
            raise ArtifactError(path, f"key {key!r} is not finite (NaN or inf) at index {list(where)}")
    elif spec.kind == "int" and spec.minimum is not None and value.size and value.min() < spec.minimum:
        raise ArtifactError(path, f"key {key!r} has a value {value.min()} < {spec.minimum}")


def check_arrays(path: object, arrays: Mapping[str, Any], schema: Mapping[str, Spec | Sequence[Dim]],
                 dims: Dims | None = None) -> None:
    """Check that ``arrays`` (loaded from ``path``) holds every key of ``schema`` as specified.

    Parameters
    ----------
    path
        The file, named in errors.
    arrays
        Loaded members (0-d strings as ``str``).
    schema
        Key -> :class:`Spec` (or a bare shape for a shape-only check).
    dims
        Dimension sizes already bound (by other files of the same run); a fresh set if ``None``.

    Raises
    ------
    ArtifactError
        A key is missing, or has the wrong kind, shape, values, or a non-finite number; the
        message names the key and what was expected.
    """
    dims = Dims() if dims is None else dims
    for key, spec in schema.items():
        if not isinstance(spec, Spec):
            spec = Spec(None, tuple(spec))
        if key not in arrays:
            raise ArtifactError(path, f"missing key {key!r} (has: {', '.join(sorted(arrays)) or 'nothing'})")
        value = arrays[key]
        shape = np.shape(value)
        wrong = f"key {key!r} has shape {_shape_text(shape)}, expected {_shape_text(spec.shape)}"
        if len(shape) != len(spec.shape):
            raise ArtifactError(path, wrong)
        for size, want in zip(shape, spec.shape, strict=True):
            if isinstance(want, str):
                clash = dims.check(want, int(size), str(path), key)
                if clash:
                    raise ArtifactError(path, f"{wrong}, {clash}")
            elif want is not None and size != want:
                raise ArtifactError(path, wrong)
        _check_values(path, key, spec, value)


def schema_for(rel: str) -> dict[str, Spec] | None:
    """The schema of the artifact at ``rel`` (relative to ``artifacts_dir``), if it has one."""
    return ARTIFACTS.get(rel)
