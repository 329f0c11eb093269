"""The force law a configuration asks for, in float or integer arithmetic."""

from __future__ import annotations

from firmware_py.controller_config import ControllerConfig
from firmware_py.fixed_point import FixedPointForceController
from firmware_py.force_loop import ForceController
from firmware_py.law_contract import ForceLaw


def make_controller(config: ControllerConfig, *, fixed_point: bool = False) -> ForceLaw:
    """The float :class:`ForceController`, or the fixed-point one of firmware_py.fixed_point."""
    if fixed_point:
        return FixedPointForceController(config)
    return ForceController(config)
