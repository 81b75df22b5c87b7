"""Configs as dataclasses: defaults, then a YAML file, then ``a.b=value`` overrides.

Unknown keys and wrongly typed values are errors (nanoGPT's configurator habits, without
its exec): ``load_config(Stage1Config, "config/qmodel_small.yaml", ["iters=100"])``.

Each field states what it allows once, next to it, and every construction checks it::

    @dataclass
    class TrainConfig:
        batch_size: int = allowed(16, ge=1)
        gamma: float = allowed(0.5, ge=0.0, le=1.0)
        mode: str = allowed("rollout", choices=("rollout", "offline"))

        def __post_init__(self) -> None:
            check_fields(self)  # then the cross-field rules, raising ConfigError(key, value, allowed)

A bad value is one line before any work, e.g. ``config/agent_synthetic.yaml: batch_size=0
(--set): must be >= 1`` (exit 2 in the CLI).
"""

from __future__ import annotations

import ast
import dataclasses
import math
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, TypeVar

import yaml

from navq_core.errors import NavqInputError
from navq_core.paths import resolve

T = TypeVar("T")
ALLOWED = "allowed"  # the dataclass field metadata key of an Allowed


class ConfigError(ValueError):
    """A config value its field does not allow: names the key, the value and what is allowed."""

    def __init__(self, key: str, value: Any, allowed: str) -> None:
        self.key, self.value, self.allowed = key, value, allowed
        super().__init__(f"{key}={value!r}: {allowed}")

    def under(self, prefix: str) -> ConfigError:
        """The same error for the key inside section ``prefix`` (``model`` -> ``model.hidden``)."""
        return ConfigError(f"{prefix}.{self.key}" if prefix else self.key, self.value, self.allowed)


@dataclass(frozen=True)
class Allowed:
    """What a config field allows: a range (inclusive ``ge`` / ``le``, exclusive ``gt`` / ``lt``),
    a set of ``choices``, or a ``check`` returning why a value is wrong ("" when fine) with
    ``says`` for what it allows; ``says`` alone documents a free field (a path, a name). A
    tuple field's rule holds for each element."""

    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    choices: tuple = ()
    check: Callable[[Any], str] | None = None
    says: str = ""

    @property
    def bounds(self) -> bool:
        """Whether some value is refused (a rule of ``says`` alone documents a free field: a path, a name)."""
        return bool(self.choices) or self.check is not None or any(b is not None for b in (self.ge, self.gt, self.le, self.lt))

    def describe(self) -> str:
        if self.choices:
            return f"one of {', '.join(map(str, self.choices))}"
        if self.check is not None or not self.bounds:
            return self.says
        low = f">= {self.ge:g}" if self.ge is not None else f"> {self.gt:g}" if self.gt is not None else ""
        high = f"<= {self.le:g}" if self.le is not None else f"< {self.lt:g}" if self.lt is not None else ""
        if low and high:
            left, right = ("[" if self.ge is not None else "("), ("]" if self.le is not None else ")")
            lo, hi = (self.ge if self.ge is not None else self.gt), (self.le if self.le is not None else self.lt)
            return f"must lie in {left}{lo:g}, {hi:g}{right}"
        return f"must be {low or high}"

    def problem(self, value: Any) -> str:
        """"" when ``value`` is allowed, else what is (plus the check's reason)."""
        if self.choices:
            return "" if value in self.choices else self.describe()
        if self.check is not None:
            why = self.check(value)
            return f"{self.says} ({why})" if why else ""
        if isinstance(value, float) and not math.isfinite(value):
            return self.describe()
        ok = ((self.ge is None or value >= self.ge) and (self.gt is None or value > self.gt)
              and (self.le is None or value <= self.le) and (self.lt is None or value < self.lt))
        return "" if ok else self.describe()


def allowed(default: Any = dataclasses.MISSING, **rule: Any) -> Any:
    """A dataclass field with ``default`` (none: a required field) whose values :class:`Allowed` ``(**rule)`` bounds."""
    return dataclasses.field(default=default, metadata={ALLOWED: Allowed(**rule)})


def field_rule(f: dataclasses.Field) -> Allowed | None:
    return f.metadata.get(ALLOWED)


def check_fields(cfg: Any) -> None:
    """ConfigError for the first field of dataclass ``cfg`` outside its :class:`Allowed`."""
    for f in dataclasses.fields(cfg):
        rule = field_rule(f)
        if rule is None:
            continue
        value = getattr(cfg, f.name)
        for v in value if isinstance(value, tuple) else (value,):
            if why := rule.problem(v):
                raise ConfigError(f.name, value, why)


def check_range(key: str, value: tuple[int, int]) -> None:
    """ConfigError unless ``value`` is a non-empty [start, stop) range."""
    if not value[0] < value[1]:
        raise ConfigError(key, value, "must be a non-empty range [start, stop)")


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
    try:
        return cls(**values)
    except ConfigError as e:
        raise e.under(where) from None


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


def _overridden(overrides: Sequence[str]) -> set[str]:
    return {item.removeprefix("--").partition("=")[0] for item in overrides}


def load_config(cls: type[T], path: str | Path | None, overrides: Sequence[str] = ()) -> T:
    """Defaults of ``cls``, then the YAML file (if any), then ``a.b=value`` overrides.

    Raises:
        NavqInputError: naming the file (and ``--set`` for an override), the key, the value and
            what the field allows; nothing else has run.
    """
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
    except ConfigError as e:
        source = f"{path} --set" if path is not None and e.key in _overridden(overrides) else (path or "--set")
        raise NavqInputError(str(e), source) from e
    except (ValueError, TypeError) as e:  # an unknown key, a wrong type: an override's fault
        raise NavqInputError(str(e), f"{path} --set" if path is not None else "--set") from e
