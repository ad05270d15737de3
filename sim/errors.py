"""Errors of the simulator: configuration out of range, a course that does not fit the model."""


class SimError(Exception):
    """Base of every error the simulator raises."""


class SimConfigError(SimError, ValueError):
    """A simulator setting or course is out of range; the message names the field and its value."""
