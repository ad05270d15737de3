"""Errors of the pipeline. The CLI turns each into one line and exit code 2."""


class PipelineError(Exception):
    """Base of the errors the CLI reports as bad input rather than a crash."""


class FrameError(PipelineError, ValueError):
    """A frame's arrays or metadata are malformed (shape, dtype, non-finite values)."""


class SourceError(PipelineError, RuntimeError):
    """A frame source cannot be opened or read; the message names the file or device."""


class ConfigError(PipelineError, ValueError):
    """A configuration value is out of range or a config file is malformed."""


def check_ranges(prefix: str, config, checks: list[tuple[str, bool]]) -> None:
    """Raise ``ConfigError`` naming the first setting whose check failed, with its value."""
    for name, ok in checks:
        if not ok:
            raise ConfigError(f"{prefix}.{name}: out of range, got {getattr(config, name)!r}")
