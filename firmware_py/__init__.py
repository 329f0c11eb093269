"""Force-control firmware: the seed's force controllers as a deterministic control step."""

from firmware_py.controller_config import (
    DEFAULT_CONTROLLER_CONFIG,
    LAWS,
    ConfigError,
    ControllerConfig,
    PIGains,
    SensorLimits,
    load_controller_config,
)
from firmware_py.force_loop import (
    BRANCH_NONE,
    BRANCH_SUPPLY,
    BRANCH_TANK,
    FAULT_NONE,
    FAULT_NOT_FINITE,
    FAULT_OUT_OF_RANGE,
    ControlOutput,
    ForceController,
    SensorSample,
    ValveCompensator,
)
from firmware_py.laws import make_controller

__all__ = [
    "BRANCH_NONE", "BRANCH_SUPPLY", "BRANCH_TANK", "DEFAULT_CONTROLLER_CONFIG", "FAULT_NONE",
    "FAULT_NOT_FINITE", "FAULT_OUT_OF_RANGE", "LAWS", "ConfigError", "ControlOutput",
    "ControllerConfig", "ForceController", "PIGains", "SensorLimits", "SensorSample",
    "ValveCompensator", "load_controller_config", "make_controller",
]
