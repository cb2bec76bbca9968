"""The identified Koopman model as one object: fit it, save and load it, lift, predict, control.

:func:`fit` is the recipe the ``identify`` and ``lofo`` stages run (on flights, or on lifted
snapshots with :func:`fit_snapshots`); :class:`KoopmanModel` holds what it returns and is what
``identify/model.npz`` stores, with everything a prediction needs (frame, re-lift period,
bilinear terms and their offsets, names, units, sample time), so that::

    from pipeline import KoopmanModel, Flights
    model = KoopmanModel.load("artifacts/improved/identify/model.npz")
    flights = Flights.load("artifacts/improved/simulate/trajectories.npz", split="test")
    x_pred = model.predict(flights.x[:, 0], flights.u[:, :150])

predicts exactly as the ``evaluate`` stage does. The model file has a format version
(:data:`MODEL_VERSION`); a file of another version is refused with one line naming it.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline import artifacts, provenance, schemas
from pipeline.bilinear import Bilinear, hover_thrusts
from pipeline.controller_registry import CONTROLLER_TYPES, Controller, ControllerContext
from pipeline.dynamics import QuadrotorParams
from pipeline.errors import ArtifactError, ConfigError, DataError
from pipeline.evaluation import Flights, vehicle_from_params
from pipeline.observables import Lifting, lift_snapshots, paper_observables
from pipeline.prediction import rollout
from pipeline.regression import IDENTIFICATION_METHODS, FitParams, FitResult
from pipeline.regression import fit as regress
from pipeline.state import INPUT_DIM, INPUT_NAMES, STATE_DIM, STATE_NAMES
from pipeline.trajectories import Reference, hover_reference

Array = NDArray[np.float64]

#: Format tag and version of a saved model; version 1 (no tag) did not carry its prediction settings.
MODEL_FORMAT = "koopman-quad/model"
MODEL_VERSION = 2
#: Units of the state and input coordinates, in the order of ``STATE_NAMES`` and ``INPUT_NAMES``.
STATE_UNITS: tuple[str, ...] = ("m",) * 3 + ("m/s",) * 3 + ("1",) * 4 + ("rad/s",) * 3
INPUT_UNITS: tuple[str, ...] = ("N",) * INPUT_DIM
#: The baseline that is no regression method of its own: least squares on the 13 state coordinates.
DMDC = "dmdc"
_PROJECT_ROOT = Path(__file__).resolve().parents[1]


def methods(module: str | None = None) -> tuple[str, ...]:
    """Every identification method :func:`fit` accepts: the registered ones (after importing
    ``module``, one that registers more) and ``dmdc``."""
    IDENTIFICATION_METHODS.load(module)
    return tuple(sorted((DMDC, *IDENTIFICATION_METHODS.names())))


def fit_settings(cfg: Mapping[str, Any]) -> FitParams:
    """The regression parameters of an ``identify`` config section, every value checked
    (``dmdc`` fits by ``ls``; ``module`` is imported first, so that its method is known).

    Raises
    ------
    ConfigError
        Keyed within the section (``method``, ``module``, ``l1``, ``relift_steps``, ``rtol``, ...).
    """
    method = cfg["method"]
    if method not in methods(cfg.get("module")):
        raise ConfigError("method", f"unknown method {method!r}; valid: {', '.join(methods())}")
    own = cfg.get(method) or {}
    if method == "l1" and not own:
        raise ConfigError("l1", "missing: select the method as identify=l1, whose config "
                          "(conf/identify/l1.yaml) carries alpha, max_iter and tol")
    params = FitParams(method="ls" if method == DMDC else method, rtol=cfg["rtol"], rank=cfg["rank"],
                       chunk_size=cfg["chunk_size"], device=cfg["device"], accumulate=cfg["accumulate"],
                       options=cfg.get("options") or {}, **own)
    params.validate()
    _check_relift(cfg["relift_steps"])
    return params


def _check_relift(relift_steps: Any) -> None:
    if relift_steps is not None and (isinstance(relift_steps, bool) or not isinstance(relift_steps, (int, np.integer))
                                     or relift_steps < 1):
        raise ConfigError("relift_steps", f"must be null or an integer >= 1 (steps), got {relift_steps!r}")


@dataclass(frozen=True)
class LinearModel:
    """A lifted linear model ``z+ = A z + B u``, ``x = C z`` on the coordinates of ``lifting``.

    Attributes
    ----------
    A, B, C : (p, p), (p, 4), (13, p) arrays
        One step of ``dt`` s; ``B`` per N of motor thrust.
    lifting : Lifting
        Its observables (frame included).
    fit : FitResult or None
        The regression that produced it (singular values, rank, residuals, info); ``None`` for
        a loaded prediction model fitted apart from the controllers' (the file keeps theirs).
    """

    A: Array
    B: Array
    C: Array
    lifting: Lifting
    fit: FitResult | None


@dataclass(frozen=True)
class KoopmanModel:
    """An identified Koopman model: the prediction model and the controllers' linear model.

    Attributes
    ----------
    predictor : LinearModel
        What open-loop prediction rolls, with ``bilinear``.
    bilinear : Bilinear
        Its input products ``N [(z_S - z_S*) kron (u - u*), quad(u - u*)]`` (none for a linear model).
    control : LinearModel
        What design and the controllers use (the predictor's linear part unless fitted on fewer
        coordinates, ``control_observables``), linearised at hover.
    method : str
        Identification method (:func:`methods`).
    relift_steps : int or None
        A prediction re-lifts its own predicted state every this many steps (``None``: lifts
        the first state once), see :func:`pipeline.prediction.predict_windows`.
    dt : float
        Sample time of one step, s.
    vehicle : QuadrotorParams
        The vehicle the training flights were flown with (hover thrusts, motor limits).
    provenance : dict
        Where it came from (the record of the file it was loaded from, or of :func:`fit`).
    """

    predictor: LinearModel
    bilinear: Bilinear
    control: LinearModel
    method: str
    relift_steps: int | None
    dt: float
    vehicle: QuadrotorParams
    provenance: Mapping[str, Any] = field(default_factory=dict, compare=False)

    # Reading and writing ---------------------------------------------------------------------

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> "KoopmanModel":
        """Read a model written by :meth:`save` (or the ``identify`` stage).

        Raises
        ------
        ArtifactError
            One line naming ``path``: missing, corrupt, or of another format version.
        """
        raw, record = artifacts.load_npz(path)
        return cls.from_arrays(raw, str(path), record)

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, Any], source: str = "model",
                    record: Mapping[str, Any] | None = None) -> "KoopmanModel":
        """The model stored in the arrays of a model file (as :meth:`to_arrays` returns them).

        Raises
        ------
        ArtifactError
            Another format version, or arrays that do not fit the schema
            (:data:`pipeline.schemas.MODEL`).
        """
        arrays = {k: v if isinstance(v, str) else np.asarray(v) for k, v in arrays.items()}
        version = int(arrays["model_version"]) if "model_version" in arrays else 1
        if version != MODEL_VERSION or str(arrays.get("model_format", MODEL_FORMAT)) != MODEL_FORMAT:
            raise ArtifactError(source, f"model format version {version}; this koopman-quad reads version "
                                f"{MODEL_VERSION} (rerun `python -m stages.identify` to rewrite it)")
        schemas.check_arrays(source, arrays, schemas.MODEL)
        predictor = _stored_lifting(arrays["predictor_lifting"], source, "predictor_lifting")
        control = _stored_lifting(arrays["lifting"], source, "lifting")
        terms = Bilinear.from_arrays(arrays["bilinear"], arrays["bilinear_columns"], arrays["bilinear_z_offset"],
                                     arrays["u_hover"], arrays["N"], predictor.dim, source,
                                     bool(arrays["bilinear_input_quadratic"]))
        control_fit = FitResult(
            A=arrays["A"], B=arrays["B"], method=str(arrays["method"]), singular_values=arrays["singular_values"],
            condition_number=float(arrays["condition_number"]), rank=int(arrays["rank"]),
            residual_rms=arrays["residual_rms"], info=json.loads(str(arrays["info"])))
        # The file keeps the diagnostics of one regression: the controllers' model's, which is the
        # prediction model's unless the two were fitted on different coordinates.
        same = all(np.array_equal(arrays[f"predictor_{k}"], arrays[k]) for k in ("A", "B", "C"))
        relift = int(arrays["relift_steps"])
        vehicle = vehicle_from_params(json.loads(str(arrays["vehicle"])))
        return cls(
            predictor=LinearModel(arrays["predictor_A"], arrays["predictor_B"], arrays["predictor_C"], predictor,
                                  control_fit if same else None),
            bilinear=terms, control=LinearModel(arrays["A"], arrays["B"], arrays["C"], control, control_fit),
            method=str(arrays["method"]), relift_steps=relift or None, dt=float(arrays["dt"]), vehicle=vehicle,
            provenance=dict(record or {}))

    def to_arrays(self) -> dict[str, Any]:
        """The arrays of the model file (what ``identify/model.npz`` holds, provenance aside)."""
        c, p, terms, res = self.control, self.predictor, self.bilinear, self.control.fit
        return {
            # What design and the controllers use: the control model (the prediction model unless
            # identify.control_observables names a smaller lifting), linearised at hover.
            "A": c.A, "B": c.B, "C": c.lifting.C, "method": self.method,
            "names": np.array(c.lifting.names), "lifting": c.lifting.to_json(),
            "singular_values": res.singular_values, "condition_number": np.float64(res.condition_number),
            "rank": np.int64(res.rank), "residual_rms": res.residual_rms,
            "info": json.dumps(res.info, sort_keys=True),
            # What open-loop prediction uses: z+ = A z + B u + N [(z_S - z_S*) kron (u - u*), quad(u - u*)].
            "predictor_A": p.A, "predictor_B": p.B, "predictor_C": p.lifting.C,
            "predictor_names": np.array(p.lifting.names), "predictor_lifting": p.lifting.to_json(),
            "N": terms.N, "bilinear": np.array(terms.names, dtype=str), "bilinear_columns": terms.columns,
            "bilinear_z_offset": terms.z_offset, "u_hover": terms.u_offset,
            "bilinear_input_quadratic": np.int64(terms.input_quadratic),
            # How to predict with it and what its numbers mean (a self-describing file).
            "model_format": MODEL_FORMAT, "model_version": np.int64(MODEL_VERSION),
            "relift_steps": np.int64(self.relift_steps or 0), "dt": np.float64(self.dt),
            "vehicle": json.dumps(asdict(self.vehicle), sort_keys=True),
            "state_names": np.array(STATE_NAMES), "state_units": np.array(STATE_UNITS),
            "input_names": np.array(INPUT_NAMES), "input_units": np.array(INPUT_UNITS),
        }

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the model to ``path`` (``.npz``), atomically; :meth:`load` reads it back equal.

        The file's provenance is the model's own record, or, for a model made in this process,
        a record of the code that made it.
        """
        record = self.provenance or provenance.build_provenance(
            stage="identify", config={"fit": {"method": self.method, "relift_steps": self.relift_steps}},
            inputs={}, artifacts_dir=Path(path).parent, seed=None, root=_PROJECT_ROOT)
        artifacts.save_npz(path, self.to_arrays(), record)

    # Using it ---------------------------------------------------------------------------------

    @property
    def state_names(self) -> tuple[str, ...]:
        """Names of the 13 state coordinates (units :data:`STATE_UNITS`)."""
        return STATE_NAMES

    def lift(self, x: ArrayLike, anchor: ArrayLike | None = None) -> Array:
        """Lifted states ``z`` (..., p) of the prediction model.

        Parameters
        ----------
        x : (..., 13) array_like
            States, world frame (:mod:`pipeline.state`).
        anchor : (..., 13) array_like, optional
            The state that fixes a ``heading`` lifting's frame; default ``x`` itself, as a
            prediction lifts its first state. Ignored by a ``world`` lifting.
        """
        x = np.asarray(x, dtype=np.float64)
        return self.predictor.lifting.lift(x, x if anchor is None else anchor)

    def predict(self, x0: ArrayLike, u: ArrayLike) -> Array:
        """Open-loop prediction from initial states under recorded thrusts, as ``evaluate`` predicts.

        Parameters
        ----------
        x0 : (F, 13) or (13,) array_like
            Initial states of ``F`` flights (or one), world frame.
        u : (F, H, 4) or (H, 4) array_like
            Motor thrusts over the horizon, N.

        Returns
        -------
        (F, H, 13) or (H, 13) array
            Predicted states at steps 1..H (step ``k`` is ``k dt`` s after ``x0``), world frame.

        Raises
        ------
        DataError
            Shapes that do not fit together.
        """
        x0, u = np.asarray(x0, dtype=np.float64), np.asarray(u, dtype=np.float64)
        single = x0.ndim == 1
        x0, u = (x0[None], u[None]) if single else (x0, u)
        if x0.ndim != 2 or x0.shape[1] != STATE_DIM or u.ndim != 3 or u.shape[::2] != (x0.shape[0], INPUT_DIM):
            raise DataError(f"predict: expected x0 (F, {STATE_DIM}) and u (F, H, {INPUT_DIM}), "
                            f"got {x0.shape} and {u.shape}")
        p = self.predictor
        out = rollout(p.A, p.B, p.C, p.lifting, x0, u, self.relift_steps, self.bilinear)
        return out[0] if single else out

    def linearise(self, z: ArrayLike, u: ArrayLike | None = None) -> tuple[Array, Array]:
        """Jacobians of the prediction model's step ``z+ = f(z, u)`` at ``(z, u)``.

        Parameters
        ----------
        z : (p,) array_like
            Lifted state (:meth:`lift`).
        u : (4,) array_like, optional
            Motor thrusts, N; default the hover thrusts ``u*``.

        Returns
        -------
        A_z, B_u : (p, p), (p, 4) arrays
            ``df/dz`` and ``df/du`` (``B_u`` per N). At hover (``z_S = z_S*``, ``u = u*``) they are
            ``A``, ``B`` of the prediction model; without bilinear terms, everywhere.
        """
        terms, p = self.bilinear, self.predictor
        z = np.asarray(z, dtype=np.float64).reshape(-1)
        du = (terms.u_offset if u is None else np.asarray(u, dtype=np.float64).reshape(-1)) - terms.u_offset
        A_z, B_u = p.A.copy(), p.B.copy()
        if terms.n_columns == 0:
            return A_z, B_u
        m, s = du.size, terms.size
        n_kron = terms.N[:, : s * m].reshape(p.A.shape[0], s, m)
        A_z[:, terms.columns] += n_kron @ du
        B_u += np.einsum("pij,i->pj", n_kron, z[terms.columns] - terms.z_offset)
        if terms.input_quadratic:
            rows, cols = np.triu_indices(m)
            n_quad = terms.N[:, s * m:]
            for k, (a, b) in enumerate(zip(rows, cols)):
                B_u[:, a] += n_quad[:, k] * du[b]
                B_u[:, b] += n_quad[:, k] * du[a]
        return A_z, B_u

    def spectrum(self, continuous: bool = False, model: str = "predictor") -> NDArray[np.complex128]:
        """Eigenvalues of ``A``, largest magnitude first.

        Parameters
        ----------
        continuous
            ``log(lambda) / dt`` (1/s) instead of the discrete eigenvalues.
        model
            ``"predictor"`` or ``"control"``: whose ``A``.
        """
        if model not in ("predictor", "control"):
            raise ConfigError("model", f"must be predictor or control, got {model!r}")
        lam = np.linalg.eigvals(getattr(self, model).A)
        lam = lam[np.argsort(-np.abs(lam), kind="stable")]
        return np.log(lam.astype(np.complex128)) / self.dt if continuous else lam

    def controller(self, name: str, reference: Reference | None = None, *, design: Any = None,
                   q_diag: Sequence[float] | None = None, r_diag: Sequence[float] | None = None,
                   vehicle: QuadrotorParams | None = None, **options: Any) -> "ModelController":
        """A registered controller type built on this model, with ``command(t, x)``.

        Parameters
        ----------
        name
            Controller type (:data:`pipeline.controller_registry.CONTROLLER_TYPES`:
            ``koopman_lqr``, ``koopman_mpc``, ``local_lqr``, ``pid``...).
        reference
            What to track (one flight or several); default hover at the origin, one vehicle.
        design
            The LQR design: the arrays of a ``design/lqr.npz`` (a mapping or its path). Without
            it, the LQR is designed here on the control model from ``q_diag`` (12 weights of the
            physical error state) and ``r_diag`` (4, per N^2), as the ``design`` stage does.
        vehicle
            The vehicle flown; default the model's.
        options
            The controller type's own parameters (its ``conf/controller/<name>.yaml`` keys).

        Raises
        ------
        ConfigError
            Unknown type, a bad parameter, or missing weights.
        """
        vehicle = self.vehicle if vehicle is None else vehicle
        entry = CONTROLLER_TYPES.get_entry(name, "controller.type")
        try:
            entry.check(options, vehicle)
        except ConfigError as err:
            raise err.prefixed(f"controller.{name}") from err
        except TypeError as err:  # an unknown or missing keyword of the settings
            raise ConfigError(f"controller.{name}", str(err)) from err
        arrays = self.to_arrays()
        ctx = ControllerContext(vehicle, self.dt, self.control.lifting, arrays,
                                self._design(design, q_diag, r_diag))
        if reference is None:
            reference = hover_reference(1, 0, self.dt, vehicle)
        return ModelController(entry.build(options, ctx), reference)

    def _design(self, design: Any, q_diag: Sequence[float] | None,
                r_diag: Sequence[float] | None) -> Mapping[str, Array]:
        from pipeline.control_design import design_arrays, design_lqr  # python-control: on first use

        if design is not None:
            return design if isinstance(design, Mapping) else artifacts.load_npz(design)[0]
        if q_diag is None or r_diag is None:
            return {}
        Q, R = np.diag(np.asarray(q_diag, dtype=np.float64)), np.diag(np.asarray(r_diag, dtype=np.float64))
        c = self.control
        result = design_lqr(c.A, c.B, c.C, Q, R, c.lifting.constant_column, names=c.lifting.names)
        return design_arrays(result, Q)


class ModelController:
    """A controller bound to the reference it tracks: ``u = command(t, x)``.

    Attributes
    ----------
    controller
        The registered controller (what :func:`pipeline.simulation.simulate` flies).
    reference
        The reference it tracks.
    """

    def __init__(self, controller: Controller, reference: Reference) -> None:
        self.controller = controller
        self.reference = reference
        self._started = False

    def command(self, t: float, x: ArrayLike) -> Array:
        """Motor thrusts (K, 4) or (4,), N, for the state(s) ``x`` (K, 13) or (13,) at time ``t`` s.

        The reference is sampled at the grid step nearest to ``t`` (held after its end); the
        first call starts the flight (integrators, plans).
        """
        if not self._started:
            from pipeline.controllers import start_flight

            start_flight(self.controller, self.reference)
            self._started = True
        x = np.asarray(x, dtype=np.float64)
        k = int(np.clip(round(t / self.reference.dt) if self.reference.n_steps else 0, 0, self.reference.n_steps))
        u = self.controller(np.atleast_2d(x), self.reference.sample(k))
        return u[0] if x.ndim == 1 else u


def _stored_lifting(text: Any, source: str, key: str) -> Lifting:
    lifting = Lifting.from_json(str(text), source=source)
    if not lifting.is_fitted:
        raise ArtifactError(source, f"{key}: RBF centres missing (the lifting was never fitted)")
    return lifting


def _lifting(lifting: Lifting | Sequence[Mapping[str, Any]] | None, seed: int, frame: str | None) -> Lifting:
    if isinstance(lifting, Lifting):
        return lifting
    entries = paper_observables() if lifting is None else list(lifting)
    return Lifting.from_config(entries, seed=seed, frame=frame or "world")


def fit_snapshots(
    z: Array, z_next: Array, u: Array, lifting: Lifting, u_hover: ArrayLike, *, dt: float,
    vehicle: QuadrotorParams, method: str = "ls", bilinear: Sequence[str] = (), input_quadratic: bool = False,
    control_observables: Sequence[Mapping[str, Any]] | None = None,
    predictor_observables: Sequence[Mapping[str, Any]] | None = None, relift_steps: int | None = None,
    params: FitParams | None = None, traj: Array | None = None, step: Array | None = None,
    source: str | None = None,
) -> KoopmanModel:
    """Identify a model from lifted snapshots (what the ``identify`` stage reads from ``lift/lifted.npz``).

    Parameters
    ----------
    z, z_next : (M, p) arrays
        Lifted snapshots and their successors, lifted by ``lifting`` (its frame included).
    u : (M, 4) array
        Motor thrusts between them, N.
    lifting : Lifting
        The fitted lifting of ``z``.
    u_hover : (4,) array_like
        Hover thrusts, N: the point the bilinear terms are taken about.
    dt, vehicle
        Sample time (s) and vehicle of the flights, stored with the model.
    method
        :func:`methods`; ``dmdc`` fits least squares on the state coordinates alone, linear,
        one model for prediction and control (the nominal baseline).
    bilinear, input_quadratic
        Lifted coordinates whose products with the inputs enter the prediction model, and the
        thrusts' own products (:mod:`pipeline.bilinear`).
    control_observables, predictor_observables
        Observable entries (subsets of ``lifting``'s coordinates) of the controllers' linear model
        and of the prediction model; ``None``: all of them, one model for both.
    relift_steps
        Stored with the model: how its predictions re-lift (``None``: lift once).
    params
        Regression settings (:class:`pipeline.regression.FitParams`; its ``method`` is replaced).
    traj, step
        (M,) flight and step of each snapshot, named in data errors.
    source
        The file the snapshots came from, named in data errors.

    Raises
    ------
    ConfigError
        An unknown method, observable or coordinate name, a bad setting (keyed as in ``identify.*``).
    DataError
        Unusable data (naming the snapshot, and ``source``).
    """
    if method not in methods():
        raise ConfigError("method", f"unknown method {method!r}; valid: {', '.join(methods())}")
    _check_relift(relift_steps)
    params = FitParams() if params is None else params
    fit_kwargs = dict(asdict(params), method="ls" if method == DMDC else method, traj=traj, step=step)
    names = list(bilinear or [])
    if method == DMDC:
        names, control_observables, predictor_observables, input_quadratic = [], None, None, False
        cols = lifting.state_columns
        z, z_next = z[:, cols], z_next[:, cols]
        lifting = Lifting.from_config([{"name": "x"}])
    if control_observables is not None:
        control, cols = lifting.subset(list(control_observables), key="control_observables")
        z_c, z_next_c = z[:, cols], z_next[:, cols]
    if predictor_observables is not None:
        lifting, cols = lifting.subset(list(predictor_observables), key="predictor_observables")
        z, z_next = z[:, cols], z_next[:, cols]
    terms = Bilinear.from_names(lifting, names, u_hover, input_quadratic=input_quadratic)
    try:
        result = regress(z, z_next, terms.inputs(z, u), **fit_kwargs)
        B, terms = terms.fitted(result.B)
        # The controllers' model: the same data on fewer coordinates, linear (README, "Bilinear input terms").
        c_result = result if control_observables is None else regress(z_c, z_next_c, u, **fit_kwargs)
    except DataError as err:
        if source is None:
            raise
        # The regression names the snapshot (flight, step) but not the file it came from.
        raise DataError(f"{source}: {err}") from None
    predictor = LinearModel(result.A, B, lifting.C, lifting, result)
    c_model = predictor if control_observables is None else LinearModel(c_result.A, c_result.B, control.C,
                                                                           control, c_result)
    return KoopmanModel(predictor, terms, c_model, method, None if relift_steps is None else int(relift_steps),
                        float(dt), vehicle)


def fit(
    flights: Flights, lifting: Lifting | Sequence[Mapping[str, Any]] | None = None, method: str = "ls", *,
    frame: str | None = None, frame_window: int = 1, seed: int = 0, vehicle: QuadrotorParams | None = None,
    **settings: Any,
) -> KoopmanModel:
    """Identify a Koopman model from flights, as the ``lift`` and ``identify`` stages do.

    Parameters
    ----------
    flights : Flights
        Training flights: ``x`` (K, N+1, 13) states, ``u`` (K, N, 4) thrusts (N), ``t`` (N+1,) s.
    lifting
        A :class:`~pipeline.observables.Lifting`, observable entries as in ``lift.observables``
        (``[{"name": "x"}, {"name": "R"}, ...]``), or ``None`` for the paper's observables. Fitted
        (RBF centres) on these flights.
    method
        Identification method (:func:`methods`).
    frame
        ``world`` or ``heading`` for a lifting given as entries (default ``world``).
    frame_window
        Snapshots are lifted in the frame of a state up to this many steps earlier
        (:func:`pipeline.observables.anchor_steps`, ``lift.frame_window``).
    seed
        Seed of the RBF centre draws of a lifting given as entries.
    vehicle
        The vehicle flown (hover thrusts for the bilinear terms); default the flights' own
        (:meth:`Flights.load`), else the paper's.
    settings
        Keywords of :func:`fit_snapshots` (``bilinear``, ``input_quadratic``, ``relift_steps``,
        ``control_observables``, ``predictor_observables``, ``params``).

    Returns
    -------
    KoopmanModel
    """
    vehicle = (flights.vehicle or QuadrotorParams()) if vehicle is None else vehicle
    lifting = _lifting(lifting, seed, frame)
    x, u = np.asarray(flights.x, dtype=np.float64), np.asarray(flights.u, dtype=np.float64)
    if x.ndim != 3 or u.ndim != 3 or x.shape[:2] != (u.shape[0], u.shape[1] + 1):
        raise DataError(f"fit: expected x (K, N+1, 13) and u (K, N, 4), got {x.shape} and {u.shape}")
    z, z_next, _ = lift_snapshots(lifting, x, frame_window)
    n, steps = u.shape[:2]
    return fit_snapshots(
        z.reshape(-1, lifting.dim), z_next.reshape(-1, lifting.dim), u.reshape(-1, u.shape[-1]), lifting,
        hover_thrusts(asdict(vehicle)), dt=float(flights.t[1] - flights.t[0]), vehicle=vehicle,
        method=method, traj=np.repeat(np.arange(n), steps), step=np.tile(np.arange(steps), n), **settings)
