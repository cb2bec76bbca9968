"""Structured config schema (Hydra ConfigStore) for every stage, and what each stage reads.

The dataclasses here are the schema: a mistyped key or a wrong-typed value fails when Hydra
composes the config, before any stage runs. Every value lives in ``conf/*.yaml`` and nowhere
else: fields are ``MISSING`` here, so a key that no yaml file sets is an error, not a silent
second default. Value checks (ranges, names) belong to the pipeline objects built from these
sections and are reported with the dotted key.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING


#: Stage -> (config sections it depends on, inputs as relative path -> producing stage).
STAGES: dict[str, tuple[tuple[str, ...], dict[str, str]]] = {
    "simulate": (("seed", "vehicle", "simulate", "world"), {}),
    "lift": (("seed", "lift"), {"simulate/trajectories.npz": "simulate"}),
    # vehicle and simulate.dt: stored with the model (pipeline.model).
    "identify": (("identify", "vehicle", "simulate"), {"lift/lifted.npz": "lift"}),
    # The flights' vehicle and dt (their params record): the true vehicle's hover closed loop in
    # design/modes.md.
    "design": (("design",), {"identify/model.npz": "identify", "simulate/trajectories.npz": "simulate"}),
    "evaluate": (
        # Its report shows the whole config (but the runtime keys), so all of it decides it.
        ("*",),
        {
            "simulate/trajectories.npz": "simulate",
            "lift/lifted.npz": "lift",
            "identify/model.npz": "identify",
            "design/lqr.npz": "design",
        },
    ),
    # Leave one family out (`make lofo`): its own experiment, not one of the five stages.
    "lofo": (("seed", "lift", "identify", "evaluate"), {"simulate/trajectories.npz": "simulate"}),
    # Flights recorded elsewhere, written where simulate writes its own (FOLDERS): lift, identify,
    # design and evaluate read them as they read simulated ones. Its source files are hashed
    # into its provenance (``body.sources``), not listed as inputs (they lie outside artifacts_dir).
    "ingest": (("ingest",), {}),
    # The flights as ROS 2 bags (export/{train,test}.mcap), the way back in being ingest.
    "export": ((), {"simulate/trajectories.npz": "simulate"}),
    # Our references flown in rotorpy's vehicle, as ROS 2 bags (rotorpy/{train,test}.mcap).
    "rotorpy": (("seed", "simulate", "rotorpy"), {}),
    # Where the motor limits bind (`make stress`): its own run, not one of the five stages either.
    "stress": (
        ("seed", "vehicle", "stress", "controller", "divergence"),
        {"simulate/trajectories.npz": "simulate", "identify/model.npz": "identify", "design/lqr.npz": "design"},
    ),
}
#: The five stages of ``make reproduce``, in order.
STAGE_ORDER: tuple[str, ...] = tuple(s for s in STAGES if s not in ("lofo", "stress", "ingest", "export", "rotorpy"))
#: Stage -> the stage folder it writes (and locks, and keeps its manifest in), where not its own.
FOLDERS: dict[str, str] = {"ingest": "simulate"}
#: Stages whose outputs hold data from outside the pipeline: another stage writing the same folder
#: refuses to overwrite them without ``force=true``.
IMPORTED: tuple[str, ...] = ("ingest",)


@dataclass
class VehicleConfig:
    mass: float = MISSING
    inertia: list[float] = field(default=MISSING)
    arm_length: float = MISSING
    c_tau: float = MISSING
    gravity: float = MISSING
    motor_thrust_min: float = MISSING
    motor_thrust_max: Optional[float] = MISSING


@dataclass
class FamilyConfig:
    family: str = MISSING
    params: dict[str, Any] = MISSING
    # The module that registers a family defined outside the pipeline (pipeline.trajectories).
    module: Optional[str] = None


@dataclass
class FlightSetConfig:
    families: list[str] = MISSING
    yaw_modes: list[str] = MISSING
    n_per_case: int = MISSING
    counts: dict[str, int] = MISSING


@dataclass
class YawConfig:
    sweep_rate: list[float] = MISSING


@dataclass
class PDConfig:
    position_omega_n: float = MISSING
    position_zeta: float = MISSING
    attitude_omega_n: float = MISSING
    attitude_zeta: float = MISSING


@dataclass
class ExcitationConfig:
    amplitude: float = MISSING
    hold_steps: int = MISSING
    distribution: str = MISSING


@dataclass
class MeasurementNoiseConfig:
    level: float = MISSING
    std: dict[str, float] = MISSING


@dataclass
class SimulateConfig:
    families: dict[str, FamilyConfig] = MISSING
    train: FlightSetConfig = MISSING
    test: FlightSetConfig = MISSING
    yaw: YawConfig = MISSING
    mcap_flights_per_case: Optional[int] = MISSING
    duration: float = MISSING
    dt: float = MISSING
    pd: PDConfig = field(default_factory=PDConfig)
    excitation: ExcitationConfig = field(default_factory=ExcitationConfig)
    measurement_noise: MeasurementNoiseConfig = field(default_factory=MeasurementNoiseConfig)
    mcap: bool = MISSING
    record_input: str = MISSING
    mcap_period: float = MISSING


@dataclass
class SmoothConfig:
    method: str = MISSING
    window: int = MISSING
    order: int = MISSING


@dataclass
class LiftConfig:
    observables: list[Any] = field(default=MISSING)
    dedup: bool = MISSING
    frame: str = MISSING
    frame_window: int = MISSING
    smooth: SmoothConfig = field(default_factory=SmoothConfig)


@dataclass
class L1Config:
    alpha: float = MISSING
    max_iter: int = MISSING
    tol: float = MISSING


@dataclass
class IdentifyConfig:
    method: str = MISSING
    rtol: float = MISSING
    rank: Optional[int] = MISSING
    accumulate: str = MISSING
    chunk_size: int = MISSING
    device: str = MISSING
    bilinear: list[str] = field(default=MISSING)
    input_quadratic: bool = MISSING
    control_observables: Optional[list[Any]] = MISSING
    predictor_observables: Optional[list[Any]] = MISSING
    relift_steps: Optional[int] = MISSING
    # A method registered outside the pipeline: the module that registers it and its parameters
    # (pipeline.regression.IDENTIFICATION_METHODS).
    module: Optional[str] = None
    options: Optional[dict[str, Any]] = None
    # Only conf/identify/l1.yaml carries this section: its hyperparameters belong to that method.
    l1: Optional[L1Config] = None


@dataclass
class DesignConfig:
    q_diag: list[float] = field(default=MISSING)
    r_diag: list[float] = field(default=MISSING)
    pbh_tol: float = MISSING
    uncontrollable: str = MISSING
    n_modes: int = MISSING


@dataclass
class OffsetConfig:
    position: float = MISSING
    velocity: float = MISSING
    attitude_deg: float = MISSING
    angular_velocity: float = MISSING


@dataclass
class HoverRecoveryConfig:
    n_trials: int = MISSING
    duration: float = MISSING
    offset: OffsetConfig = field(default_factory=OffsetConfig)
    success_position: float = MISSING
    success_attitude_deg: float = MISSING
    random_heading: bool = MISSING


@dataclass
class WorldScenariosConfig:
    n_trials: int = MISSING
    duration: float = MISSING
    score_after: float = MISSING
    steady_window: float = MISSING
    wind_forces: list[float] = field(default=MISSING)
    event_time: float = MISSING
    payload_scale: float = MISSING
    fault_motor: int = MISSING
    fault_efficiency: float = MISSING
    tolerance: float = MISSING
    recovery_time: float = MISSING


@dataclass
class EvaluateConfig:
    horizons: list[int] = field(default=MISSING)
    windows_per_flight: int = MISSING
    n_bootstrap: int = MISSING
    confidence: float = MISSING
    small_signal: dict[str, float] = MISSING
    mcap_flights: int = MISSING
    split: str = MISSING
    max_horizon: int = MISSING
    closed_loop_duration: float = MISSING
    score_after: float = MISSING
    closed_loop_offset: OffsetConfig = field(default_factory=OffsetConfig)
    hover_recovery: HoverRecoveryConfig = field(default_factory=HoverRecoveryConfig)
    figure_flight: Optional[str] = None
    figures: bool = MISSING
    mcap: bool = MISSING
    world_scenarios: WorldScenariosConfig = field(default_factory=WorldScenariosConfig)
    mcap_period: float = MISSING


@dataclass
class FastStressConfig:
    n_flights: int = MISSING
    family: str = MISSING
    yaw_mode: str = MISSING
    duration: float = MISSING
    score_after: float = MISSING
    ranges: dict[str, Any] = MISSING
    offset: OffsetConfig = MISSING


@dataclass
class HoverStressConfig:
    n_trials: int = MISSING
    duration: float = MISSING
    random_heading: bool = MISSING
    offset: OffsetConfig = MISSING
    success_position: float = MISSING
    success_attitude_deg: float = MISSING


@dataclass
class MismatchStressConfig:
    mass_scale: float = MISSING
    inertia_scale: float = MISSING
    flights: FastStressConfig = field(default_factory=FastStressConfig)
    hover: HoverStressConfig = field(default_factory=HoverStressConfig)


@dataclass
class LargeVehicleConfig:
    size: float = MISSING
    mass_exponent: float = MISSING
    inertia_exponent: float = MISSING


@dataclass
class OnlineStressConfig:
    n_flights: int = MISSING
    family: str = MISSING
    yaw_mode: str = MISSING
    duration: float = MISSING
    ranges: dict[str, Any] = MISSING
    change_at: float = MISSING
    settle: float = MISSING
    tolerance: float = MISSING
    payload_scale: float = MISSING
    fault_motor: int = MISSING
    fault_efficiencies: list[float] = MISSING
    large_vehicle: LargeVehicleConfig = field(default_factory=LargeVehicleConfig)
    controllers: dict[str, Any] = MISSING
    mcap_flights: int = MISSING


@dataclass
class StressConfig:
    fast: FastStressConfig = field(default_factory=FastStressConfig)
    hover: HoverStressConfig = field(default_factory=HoverStressConfig)
    mismatch: MismatchStressConfig = field(default_factory=MismatchStressConfig)
    online: OnlineStressConfig = field(default_factory=OnlineStressConfig)


@dataclass
class DivergenceConfig:
    position_error: float = MISSING
    tilt_deg: float = MISSING
    angular_velocity: float = MISSING


@dataclass
class WindConfig:
    speed: float = MISSING
    direction_deg: Optional[float] = MISSING
    turbulence: bool = MISSING
    altitude: float = MISSING


@dataclass
class MotorsConfig:
    time_constant: float = MISSING
    thrust_coefficient: float = MISSING
    speed_min: Optional[float] = MISSING
    speed_max: Optional[float] = MISSING


@dataclass
class SensorsConfig:
    noise: dict[str, float] = MISSING
    bias_walk: dict[str, float] = MISSING


@dataclass
class PayloadConfig:
    time: Optional[float] = MISSING
    mass: float = MISSING
    inertia: list[float] = field(default=MISSING)


@dataclass
class MotorFaultConfig:
    time: Optional[float] = MISSING
    motor: int = MISSING
    efficiency: float = MISSING


@dataclass
class WorldConfig:
    name: str = MISSING
    wind: WindConfig = field(default_factory=WindConfig)
    drag: list[float] = field(default=MISSING)
    motors: MotorsConfig = field(default_factory=MotorsConfig)
    latency_steps: int = MISSING
    sensors: SensorsConfig = field(default_factory=SensorsConfig)
    payload: PayloadConfig = field(default_factory=PayloadConfig)
    motor_fault: MotorFaultConfig = field(default_factory=MotorFaultConfig)


@dataclass
class IngestConfig:
    source: str = MISSING
    files: list[str] = MISSING
    test_files: list[str] = MISSING
    test_every: int = MISSING
    dt: float = MISSING
    flight_duration: float = MISSING
    max_gap: float = MISSING
    max_jump: float = MISSING
    max_attitude_jump: float = MISSING
    reference_window: int = MISSING
    conventions: dict[str, Any] = MISSING
    input: dict[str, Any] = MISSING
    vehicle: dict[str, Any] = MISSING
    ros2: dict[str, Any] = MISSING
    ulog: dict[str, Any] = MISSING
    csv: dict[str, Any] = MISSING


@dataclass
class Config:
    artifacts_dir: str = MISSING
    sweep_name: str = MISSING
    seed: int = MISSING
    experiment: str = MISSING
    force: bool = MISSING
    progress: bool = MISSING
    cache: bool = MISSING
    cache_dir: str = MISSING
    lock: str = MISSING
    lock_timeout: float = MISSING
    memory_budget_gib: float = MISSING
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    simulate: SimulateConfig = field(default_factory=SimulateConfig)
    lift: LiftConfig = field(default_factory=LiftConfig)
    identify: IdentifyConfig = field(default_factory=IdentifyConfig)
    design: DesignConfig = field(default_factory=DesignConfig)
    evaluate: EvaluateConfig = field(default_factory=EvaluateConfig)
    # Controller name -> option of the `controller` group (type + parameters, each option its own).
    controller: dict[str, Any] = MISSING
    # Estimator name -> option of the `estimator` group (type + parameters); controllers name theirs.
    estimator: dict[str, Any] = field(default_factory=dict)
    stress: StressConfig = field(default_factory=StressConfig)
    divergence: DivergenceConfig = field(default_factory=DivergenceConfig)
    world: WorldConfig = field(default_factory=WorldConfig)
    # Flights recorded elsewhere (`python -m stages.ingest ingest=ros2|ulog|csv`); none by default.
    ingest: Optional[IngestConfig] = None
    # Flights in rotorpy (`python -m stages.rotorpy rotorpy=hummingbird`); none by default.
    rotorpy: Optional[dict[str, Any]] = None


def register() -> None:
    """Register the schema as ``base_config`` (the first entry of ``conf/config.yaml``'s defaults)."""
    ConfigStore.instance().store(name="base_config", node=Config)
