"""Errors of the gait controller (``control/`` imports nothing from ``pipeline/``, so it keeps its own)."""


class ControlError(Exception):
    """Base of the gait controller's errors."""


class ConfigError(ControlError, ValueError):
    """A control setting is out of range; the message names the field and its value."""


class OutOfReachError(ControlError, ValueError):
    """A wanted step cannot be taken within the joint limits and the longest allowed step."""
