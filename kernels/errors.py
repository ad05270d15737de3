"""Errors raised by the kernel wrappers before anything is launched."""


class KernelError(ValueError):
    """Base of every error a kernel wrapper raises for bad arguments."""


class ShapeError(KernelError):
    """An array has the wrong number of dimensions, shape or dtype."""


class DeviceError(KernelError):
    """Arrays of one call live on different devices."""
