"""Configs as dataclasses: defaults, then a YAML file, then ``a.b=value`` overrides.

Unknown keys and wrongly typed values are errors (nanoGPT's configurator habits, without
its exec): ``load_config(Stage1Config, "config/qmodel_small.yaml", ["iters=100"])``.
"""

from __future__ import annotations

import ast
import dataclasses
import typing
from collections.abc import Mapping, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any, TypeVar

import yaml

from navq_core.errors import NavqInputError
from navq_core.paths import resolve

T = TypeVar("T")


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _coerce(value: Any, tp: Any, where: str) -> Any:
    """``value`` checked against (and converted to) the annotated type ``tp``."""
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, Mapping):
            raise ValueError(f"{where}: expected a mapping of {tp.__name__} fields, got {value!r}")
        return from_dict(tp, value, where)
    if tp is bool and isinstance(value, bool):
        return value
    if tp is int and isinstance(value, int) and not isinstance(value, bool):
        return value
    if tp is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if tp is str and isinstance(value, str):
        return value
    if typing.get_origin(tp) is tuple and isinstance(value, (list, tuple)):
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) == len(args):
            return tuple(_coerce(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if tp not in (bool, int, float, str) and typing.get_origin(tp) is not tuple:
        raise TypeError(f"{where}: unsupported config field type {tp}")
    raise ValueError(f"{where}: expected {_type_name(tp) if typing.get_origin(tp) is None else tp}, "
                     f"got {value!r} ({type(value).__name__})")


def from_dict(cls: type[T], data: Mapping[str, Any], where: str = "") -> T:
    """A config dataclass from a (YAML) mapping: unknown keys and wrong types are ValueErrors."""
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = [k for k in data if k not in names]
    if unknown:
        prefix = f"{where}." if where else ""
        raise ValueError(f"unknown config key {prefix}{unknown[0]!r}; valid keys{' of ' + where if where else ''}: {names}")
    values = {k: _coerce(v, hints[k], f"{where}.{k}" if where else k) for k, v in data.items()}
    return cls(**values)


def apply_overrides(cfg: T, overrides: Sequence[str]) -> T:
    """``a.b=value`` overrides (a leading ``--`` is allowed); value parsed by literal_eval."""
    data = asdict(cfg)
    for item in overrides:
        key, sep, raw = item.removeprefix("--").partition("=")
        if not sep or not key:
            raise ValueError(f"override {item!r} must look like key=value")
        cls, node, parts = type(cfg), data, key.split(".")
        for depth, part in enumerate(parts):
            hints = {k: v for k, v in typing.get_type_hints(cls).items() if typing.get_origin(v) is not typing.ClassVar}
            if part not in hints:
                raise ValueError(f"unknown config key {'.'.join(parts[:depth + 1])!r}; valid keys: {sorted(hints)}")
            tp = hints[part]
            if depth < len(parts) - 1:
                if not dataclasses.is_dataclass(tp):
                    raise ValueError(f"unknown config key {key!r}: {'.'.join(parts[:depth + 1])} has no fields")
                cls, node = tp, node[part]
        if dataclasses.is_dataclass(tp):
            raise ValueError(f"override {key!r} names a section; override its fields (e.g. {key}.<field>=...)")
        try:
            value = ast.literal_eval(raw)
        except (ValueError, SyntaxError):
            value = raw  # a bare string such as out_dir=/tmp/run
        if tp is str:
            value = raw  # strings are taken verbatim (out_dir=123 is the folder '123')
        node[parts[-1]] = _coerce(value, tp, key)
    return from_dict(type(cfg), data)


def load_config(cls: type[T], path: str | Path | None, overrides: Sequence[str] = ()) -> T:
    """Defaults of ``cls``, then the YAML file (if any), then ``a.b=value`` overrides."""
    cfg = cls()
    if path is not None:
        path = resolve(path)  # a file, or a package:// URI of a shipped config
        try:
            raw = yaml.safe_load(path.read_text())
        except (OSError, yaml.YAMLError) as e:
            raise NavqInputError(f"cannot read config: {e}", path) from e
        if not isinstance(raw, dict) or not raw:
            # An empty file would silently train with the defaults: say so instead.
            what = "is empty" if raw is None or raw == {} else f"holds a {type(raw).__name__}"
            raise NavqInputError(f"a config file must be a non-empty mapping of keys; this one {what}", path)
        try:
            cfg = from_dict(cls, raw)
        except (ValueError, TypeError) as e:
            raise NavqInputError(str(e), path) from e
    try:
        return apply_overrides(cfg, overrides)
    except (ValueError, TypeError) as e:
        raise NavqInputError(str(e), "overrides") from e
