"""Simulated home patrols that produce `objmap.session/1` manifests with ground truth.

Used by the demo (`demo_scenario`), the tests and the benchmarks (`scale`).
"""

from app.simulator.detector import CameraConfig, DetectorConfig, MisalignmentConfig
from app.simulator.dynamics import DEFAULT_DYNAMICS, ClassDynamics
from app.simulator.files import read_scenario, write_bundles, write_scenario
from app.simulator.patrol import RobotConfig
from app.simulator.scale import synthetic_session, synthetic_sessions, synthetic_world
from app.simulator.scenario import (
    AlarmSpec,
    PartialConfig,
    Scenario,
    SimConfig,
    demo_config,
    demo_scenario,
    simulate,
)
from app.simulator.world import DEFAULT_ITEMS, LAYOUTS

__all__ = [
    "DEFAULT_DYNAMICS",
    "DEFAULT_ITEMS",
    "LAYOUTS",
    "AlarmSpec",
    "CameraConfig",
    "ClassDynamics",
    "DetectorConfig",
    "MisalignmentConfig",
    "PartialConfig",
    "RobotConfig",
    "Scenario",
    "SimConfig",
    "demo_config",
    "demo_scenario",
    "read_scenario",
    "simulate",
    "synthetic_session",
    "synthetic_sessions",
    "synthetic_world",
    "write_bundles",
    "write_scenario",
]
