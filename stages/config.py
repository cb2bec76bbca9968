"""Structured config schema (Hydra ConfigStore) for every stage.

The dataclasses here are the schema: a mistyped key or a wrong-typed value fails when Hydra
composes the config, before any stage runs. Defaults live in ``conf/*.yaml``; a field's default
here only matters for keys a yaml file leaves out. Value checks (ranges, names) belong to the
pipeline objects built from these sections and are reported with the dotted key.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING


@dataclass
class VehicleConfig:
    mass: float = 0.18
    inertia: list[float] = field(default_factory=lambda: [2.5e-4, 2.32e-4, 3.738e-4])
    arm_length: float = 0.086
    c_tau: float = 0.013
    gravity: float = 9.81
    motor_thrust_min: float = 0.0
    motor_thrust_max: Optional[float] = None


@dataclass
class FamilyConfig:
    family: str = MISSING
    params: dict[str, Any] = MISSING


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
    position_omega_n: float = 2.0
    position_zeta: float = 1.0
    attitude_omega_n: float = 25.0
    attitude_zeta: float = 0.9


@dataclass
class ExcitationConfig:
    amplitude: float = 0.0
    hold_steps: int = 1
    distribution: str = "uniform"


@dataclass
class SimulateConfig:
    families: dict[str, FamilyConfig] = MISSING
    train: FlightSetConfig = MISSING
    test: FlightSetConfig = MISSING
    yaw: YawConfig = MISSING
    mcap_flights_per_case: Optional[int] = MISSING
    duration: float = 30.0
    dt: float = 0.01
    pd: PDConfig = field(default_factory=PDConfig)
    excitation: ExcitationConfig = field(default_factory=ExcitationConfig)


@dataclass
class LiftConfig:
    observables: list[Any] = field(default_factory=list)
    dedup: bool = False
    frame: str = MISSING
    frame_window: int = MISSING


@dataclass
class L1Config:
    alpha: float = 1e-3
    max_iter: int = 5000
    tol: float = 1e-10


@dataclass
class IdentifyConfig:
    method: str = "ls"
    rtol: float = 1e-10
    rank: Optional[int] = None
    accumulate: str = "qr"
    chunk_size: int = 100_000
    device: str = "cpu"
    l1: L1Config = field(default_factory=L1Config)


@dataclass
class DesignConfig:
    q_diag: list[float] = field(default_factory=lambda: [1e3] * 12)
    r_diag: list[float] = field(default_factory=lambda: [1.0] * 4)
    pbh_tol: float = 1e-9
    uncontrollable: str = "error"
    n_modes: int = MISSING


@dataclass
class OffsetConfig:
    position: float = 0.5
    velocity: float = 0.0
    attitude_deg: float = 10.0
    angular_velocity: float = 0.5


@dataclass
class HoverRecoveryConfig:
    n_trials: int = 100
    duration: float = 10.0
    offset: OffsetConfig = field(default_factory=lambda: OffsetConfig(1.0, 0.0, 30.0, 2.0))
    success_position: float = 0.05
    success_attitude_deg: float = 2.0
    random_heading: bool = MISSING


@dataclass
class EvaluateConfig:
    horizons: list[int] = field(default_factory=lambda: [150, 500])
    windows_per_flight: int = MISSING
    n_bootstrap: int = MISSING
    confidence: float = MISSING
    small_signal: dict[str, float] = MISSING
    mcap_flights: int = MISSING
    split: str = "test"
    max_horizon: int = 500
    closed_loop_duration: float = 30.0
    score_after: float = MISSING
    closed_loop_offset: OffsetConfig = field(default_factory=OffsetConfig)
    hover_recovery: HoverRecoveryConfig = field(default_factory=HoverRecoveryConfig)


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
class StressConfig:
    fast: FastStressConfig = field(default_factory=FastStressConfig)
    hover: HoverStressConfig = field(default_factory=HoverStressConfig)


@dataclass
class Config:
    artifacts_dir: str = "artifacts"
    seed: int = 0
    experiment: str = "improved"
    force: bool = False
    progress: bool = True
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    simulate: SimulateConfig = field(default_factory=SimulateConfig)
    lift: LiftConfig = field(default_factory=LiftConfig)
    identify: IdentifyConfig = field(default_factory=IdentifyConfig)
    design: DesignConfig = field(default_factory=DesignConfig)
    evaluate: EvaluateConfig = field(default_factory=EvaluateConfig)
    # Controller name -> option of the `controller` group (type + parameters, each option its own).
    controller: dict[str, Any] = MISSING
    stress: StressConfig = field(default_factory=StressConfig)


def register() -> None:
    """Register the schema as ``base_config`` (the first entry of ``conf/config.yaml``'s defaults)."""
    ConfigStore.instance().store(name="base_config", node=Config)
