"""Settings files: one TOML file (or the older JSON) for every setting, perception's and the exoskeleton's.

The file's top level holds ``PerceptionConfig``'s settings, one table per stage (``[ground]``,
``[similarity]``, ``[measure]``, ``[path]``, ``[tracking]``, ``[odometry]``), and an optional ``[exo]``
table of ``exocross.control.ExoConfig`` (``[exo.leg]``, ``[exo.gait]``, ``[exo.crossing]`` with the
affected side, ...). A file names only what it changes; ``exocross config --print-defaults`` prints
every setting with its one-line doc, ``exocross config --check FILE`` validates one. Unknown keys,
values of the wrong type and values out of range are a ``ConfigError`` naming the file and the setting.
"""

import ast
import dataclasses
import inspect
import json
import math
import sys
import textwrap
import types
import typing
from dataclasses import dataclass
from pathlib import Path

from .errors import ConfigError
from .perception import PerceptionConfig

if sys.version_info >= (3, 11):
    import tomllib
else:  # the same parser, before it joined the standard library
    import tomli as tomllib


@dataclass(frozen=True)
class Settings:
    """What one settings file configures."""

    perception: PerceptionConfig
    """Perception, tracking and odometry."""
    exo: typing.Any = None
    """``exocross.control.ExoConfig`` from the file's ``[exo]`` table; None without one (each command
    then uses its own default)."""


def build_config(cls, data: dict, prefix: str = "", base=None):
    """A frozen config dataclass from a dict of its settings, nested configs as nested dicts.

    Args:
        cls: The config class.
        data: Settings by field name; missing ones keep their defaults.
        prefix: Dotted path of ``cls`` in the file, for error messages (``"ground."``).
        base: An instance of ``cls`` whose values the missing settings keep instead of the defaults.

    Raises:
        ConfigError: An unknown key, a value of the wrong type, or one the class rejects.
    """
    if not isinstance(data, dict):
        raise ConfigError(f"{prefix.rstrip('.') or 'settings'}: expected a table of settings, got {data!r}")
    known = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise ConfigError(f"unknown setting {prefix}{unknown[0]} (known: {', '.join(sorted(known))})")
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for name, value in data.items():
        if dataclasses.is_dataclass(hints[name]):
            kwargs[name] = build_config(hints[name], value, prefix=f"{prefix}{name}.",
                                        base=None if base is None else getattr(base, name))
        else:
            kwargs[name] = _typed(hints[name], value, f"{prefix}{name}")
    try:
        return cls(**kwargs) if base is None else dataclasses.replace(base, **kwargs)
    except (TypeError, ValueError) as exc:  # the class's own range checks (pipeline's or control's)
        raise ConfigError(_qualified(str(exc), prefix)) from None


def _qualified(message: str, prefix: str) -> str:
    """A class's own error message with the setting's full dotted path: control's "leg.x: ..." under
    ``exo.leg.`` reads "exo.leg.x: ..."."""
    parts = prefix.rstrip(".").split(".") if prefix else []
    for k in range(len(parts)):
        if message.startswith(".".join(parts[k:]) + "."):
            return ".".join(parts[:k] + [message])
    return f"{prefix}{message}"


def _typed(hint, value, name: str):
    """``value`` as the field's type: ints accepted for floats, lists for tuples; anything else that
    does not match is an error."""
    options = typing.get_args(hint) if isinstance(hint, types.UnionType) else (hint,)
    if value is None and type(None) in options:
        return None
    for option in options:
        if option is bool and isinstance(value, bool):
            return value
        if option is int and isinstance(value, int) and not isinstance(value, bool):
            return value
        if option is float and isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        if option is str and isinstance(value, str):
            return value
        if typing.get_origin(option) is tuple and isinstance(value, (list, tuple)):
            items = typing.get_args(option)
            if len(items) == len(value):
                return tuple(_typed(item, v, f"{name}[{k}]") for k, (item, v) in enumerate(zip(items, value)))
    expected = " or ".join(getattr(o, "__name__", str(o)) for o in options if o is not type(None))
    raise ConfigError(f"{name}: expected {expected}, got {value!r}")


def settings_from_dict(data: dict, base: Settings | None = None) -> Settings:
    """``Settings`` from a parsed file: ``PerceptionConfig``'s settings and an optional ``exo`` table;
    what the file leaves out keeps ``base``'s values (a command's own defaults), else the defaults."""
    data = dict(data)
    exo_data = data.pop("exo", None)
    perception = build_config(PerceptionConfig, data, base=base and base.perception)
    base_exo = base and base.exo
    if exo_data is None:
        return Settings(perception, base_exo)
    from exocross.control import ExoConfig

    return Settings(perception, build_config(ExoConfig, exo_data, prefix="exo.", base=base_exo))


def read_settings(path: str | Path, base: Settings | None = None) -> Settings:
    """Read a settings file: TOML (``.toml``) or JSON (any other name, the older format); what it
    leaves out keeps ``base``'s values, else the defaults.

    Raises:
        ConfigError: "FILE: problem" for a missing or unparsable file and for any bad setting.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not readable ({exc})") from None
    try:
        data = tomllib.loads(text) if path.suffix.lower() == ".toml" else json.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        kind = "TOML" if path.suffix.lower() == ".toml" else "JSON"
        raise ConfigError(f"{path}: not a valid {kind} settings file ({exc})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a table (JSON object) of settings")
    try:
        return settings_from_dict(data, base)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def field_docs(cls) -> dict[str, str]:
    """The docstring under each field of a config class, whitespace folded (from its source)."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body
    return {a.target.id: " ".join(b.value.value.split()) for a, b in zip(body, body[1:])
            if isinstance(a, ast.AnnAssign) and isinstance(b, ast.Expr) and isinstance(b.value, ast.Constant)}


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "nan" if math.isnan(value) else repr(value)  # repr round-trips; inf and -inf are TOML too
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return json.dumps(value)  # a JSON string is a TOML basic string
    if isinstance(value, tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"no TOML form for {value!r}")


def _toml_table(config, table: str, lines: list[str]) -> None:
    docs = field_docs(type(config))
    nested = []
    if table:
        lines += ["", f"[{table}]"]
    summary = " ".join((inspect.getdoc(type(config)) or "").split("\n\n")[0].split())
    lines.append(f"# {summary}")
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            nested.append((f.name, value))
            continue
        doc = docs.get(f.name, "")
        if value is None:  # TOML has no null: an unset optional setting is shown commented out
            lines.append(f"# {f.name} =  # unset by default. {doc}")
        else:
            lines.append(f"{f.name} = {_toml_value(value)}  # {doc}")
    for name, value in nested:
        _toml_table(value, f"{table}.{name}" if table else name, lines)


def defaults_toml() -> str:
    """Every setting with its default and one-line doc, as a TOML settings file."""
    from exocross.control import ExoConfig

    lines = ["# exocross settings: every setting at its default. A file needs only what it changes;",
             "# `exocross config --check FILE` validates one. Lengths in metres, angles as named."]
    _toml_table(PerceptionConfig(), "", lines)
    _toml_table(ExoConfig(), "exo", lines)
    return "\n".join(lines) + "\n"
