"""Starting Warp quietly and naming the device a command runs on."""

import os
import sys

import warp as wp

from .errors import ConfigError


def start_warp(verbose: bool = False) -> None:
    """Start Warp's runtime (once; later calls do nothing).

    Warp's C code probes for the CUDA driver and, on a machine without one, prints its own warning
    straight to the process's stderr, beyond Python's reach. Unless ``verbose``, that descriptor is
    pointed at /dev/null for the start, so a run on the CPU, chosen or the only one there, starts
    silently and the CLI names the device in its own words (``describe_device``). With ``verbose``
    Warp's start-up report (banner, CUDA probe) goes to stderr, never to stdout with the results.
    """
    if verbose:
        level = wp.config.log_level
        wp.config.log_level = wp.LOG_INFO
        stdout = sys.stdout
        try:
            sys.stdout = sys.stderr
            wp.init()
        finally:
            sys.stdout, wp.config.log_level = stdout, level
        return
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 2)
            wp.init()
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def resolve_device(name: str) -> wp.Device:
    """The Warp device of ``--device``; ``cuda`` means the first CUDA device.

    Raises:
        ConfigError: No such device here (the message lists those there are).
    """
    alias = "cuda:0" if name == "cuda" else name
    try:
        return wp.get_device(alias)
    except ValueError:
        available = ", ".join(d.alias for d in wp.get_devices())
        why = "" if wp.get_cuda_device_count() else "; Warp found no CUDA device or driver"
        raise ConfigError(f"--device {name}: no such device here (available: {available}{why})") from None


def describe_device(device: wp.Device) -> str:
    """One line naming the device a command runs on, and why the CPU where no CUDA device exists."""
    if device.is_cpu:
        return "cpu" if wp.get_cuda_device_count() else "cpu (no CUDA device here)"
    return f"{device.alias} ({device.name})"
