"""Parameter tables: every node declares its parameters from one table of :class:`Param`.

A table gives each parameter its type (from the default), a description, a range or a set
of choices and an optional semantic check. :func:`declare_all` registers the on-set
validation callback *before* declaring, so a bad value in the params file is refused at
start-up with the same reason a later ``set_parameters`` call gets; ranges are also put in
the :class:`~rcl_interfaces.msg.ParameterDescriptor` so tools can show them.
:func:`help_text` renders a table for ``<node> --help``.

A node reads its parameters through one typed dataclass: :class:`TypedParams` declares the
table, builds the dataclass once (a parameter ``a.b`` is the field ``a_b``) and rebuilds it
after every accepted ``set_parameters``, so callbacks read ``self.params.current.a_b``
instead of looking names up as strings::

    @dataclass(frozen=True)
    class SimParams:
        encoder: str
        decision_timeout_s: float

    self.params = TypedParams(self, PARAMS, SimParams)
    timeout = self.params.current.decision_timeout_s
"""

from __future__ import annotations

import math
import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter

Value = bool | int | float | str | tuple[str, ...]
Check = Callable[[Any], str]  # returns "" when the value is fine, else the reason
T = TypeVar("T")

_TYPES: dict[type, int] = {
    bool: ParameterType.PARAMETER_BOOL,
    int: ParameterType.PARAMETER_INTEGER,
    float: ParameterType.PARAMETER_DOUBLE,
    str: ParameterType.PARAMETER_STRING,
    tuple: ParameterType.PARAMETER_STRING_ARRAY,
}
_TYPE_NAMES = {bool: "bool", int: "int", float: "double", str: "string", tuple: "string[]"}


@dataclass(frozen=True)
class Param:
    """One parameter: name, default (its type is the parameter's type), description, limits."""

    name: str
    default: Value
    description: str
    read_only: bool = False
    low: float | None = None  # inclusive range (ints and doubles); both or neither
    high: float | None = None
    choices: tuple[str, ...] = ()  # allowed string values
    check: Check | None = None

    def __post_init__(self) -> None:
        assert type(self.default) in _TYPES, f"{self.name}: unsupported default type {type(self.default).__name__}"
        assert (self.low is None) == (self.high is None), f"{self.name}: give both ends of the range"

    @property
    def py_type(self) -> type:
        return type(self.default)

    def descriptor(self) -> ParameterDescriptor:
        d = ParameterDescriptor(
            name=self.name, type=_TYPES[self.py_type], description=self.description, read_only=self.read_only
        )
        if self.choices:
            d.additional_constraints = "one of: " + ", ".join(self.choices)
        if self.low is not None and self.py_type is int:
            d.integer_range = [IntegerRange(from_value=int(self.low), to_value=int(self.high), step=1)]
        elif self.low is not None and self.py_type is float:
            d.floating_point_range = [FloatingPointRange(from_value=float(self.low), to_value=float(self.high), step=0.0)]
        return d

    def reason(self, value: Any) -> str:
        """Why ``value`` is not acceptable ("" when it is)."""
        if value is None:
            return "" if self.py_type is tuple else f"{self.name} must be set"
        if isinstance(value, float) and not math.isfinite(value):
            return f"{self.name} must be finite, got {value}"
        if self.low is not None and not self.low <= value <= self.high:
            return f"{self.name} must be in [{self.low}, {self.high}], got {value}"
        if self.choices and value not in self.choices:
            return f"{self.name} must be one of {list(self.choices)}, got {value!r}"
        return self.check(value) if self.check is not None else ""


def validate(table: Sequence[Param], parameters: Sequence[Parameter]) -> SetParametersResult:
    """The on-set callback's verdict for a batch of parameters (unknown names pass)."""
    by_name = {p.name: p for p in table}
    for parameter in parameters:
        spec = by_name.get(parameter.name)
        if spec is None:
            continue
        reason = spec.reason(parameter.value)
        if reason:
            return SetParametersResult(successful=False, reason=reason)
    return SetParametersResult(successful=True)


def declare_all(node: Node, table: Sequence[Param]) -> None:
    """Register the validation callback, then declare every parameter of ``table``.

    Raises:
        rclpy.exceptions.InvalidParameterValueException: a value given at start-up (params
            file or ``-p``) is out of range or fails its check; the message holds the reason.
    """
    node.add_on_set_parameters_callback(lambda params: validate(table, params))
    for p in table:
        # An empty list has no element type: declare string arrays statically typed instead.
        default = Parameter.Type.STRING_ARRAY if p.py_type is tuple and not p.default else (list(p.default) if p.py_type is tuple else p.default)
        node.declare_parameter(p.name, default, p.descriptor())


def value(node: Node, name: str) -> Any:
    """A declared parameter's value (an unset string array reads as [])."""
    try:
        v = node.get_parameter(name).value
    except ParameterUninitializedException:
        return []
    return list(v) if isinstance(v, (list, tuple)) else v


def values(node: Node, table: Sequence[Param]) -> dict[str, Any]:
    return {p.name: value(node, p.name) for p in table}


def field_name(param_name: str) -> str:
    """The dataclass field of a parameter: ``synthetic.split`` -> ``synthetic_split``."""
    return param_name.replace(".", "_")


class TypedParams(Generic[T]):
    """A node's parameters as one frozen dataclass of type ``cls``, kept current.

    Declares ``table`` (:func:`declare_all`), checks that ``cls`` has exactly one field per
    parameter (a programming error otherwise: ``TypeError`` at construction), builds
    :attr:`current` once and rebuilds it from the post-set callback, i.e. only after a
    ``set_parameters`` call was accepted by the validation callback.
    """

    def __init__(self, node: Node, table: Sequence[Param], cls: type[T]) -> None:
        fields = {f.name for f in dataclasses.fields(cls)}
        names = {field_name(p.name) for p in table}
        if fields != names:
            raise TypeError(f"{cls.__name__} does not match the parameter table: fields without a parameter "
                            f"{sorted(fields - names)}, parameters without a field {sorted(names - fields)}")
        self._node, self._table, self._cls = node, tuple(table), cls
        declare_all(node, table)
        self.current: T = self._build()
        node.add_post_set_parameters_callback(self._on_set)

    def _build(self) -> T:
        raw = values(self._node, self._table)
        return self._cls(**{field_name(p.name): tuple(raw[p.name]) if p.py_type is tuple else raw[p.name] for p in self._table})

    def _on_set(self, parameters: Sequence[Parameter]) -> None:
        if any(field_name(p.name) in {f.name for f in dataclasses.fields(self._cls)} for p in parameters):
            self.current = self._build()


def help_text(node_name: str, summary: str, table: Sequence[Param]) -> str:
    """``<node> --help``: what the node does and its parameters."""
    lines = [f"usage: {node_name} [--help] [--ros-args --params-file FILE -p NAME:=VALUE ...]", "", summary, "", "parameters:"]
    width = max(len(p.name) for p in table)
    for p in table:
        limits = []
        if p.low is not None:
            limits.append(f"[{p.low:g}, {p.high:g}]")
        if p.choices:
            limits.append("{" + ", ".join(p.choices) + "}")
        if p.read_only:
            limits.append("read-only")
        default = list(p.default) if p.py_type is tuple else p.default
        extra = f" ({'; '.join(limits)})" if limits else ""
        lines.append(f"  {p.name:<{width}}  {_TYPE_NAMES[p.py_type]:<8} default {default!r}{extra}")
        lines.append(f"  {'':<{width}}  {p.description}")
    return "\n".join(lines)


DIAGNOSTICS_PERIOD = Param("diagnostics_period_s", 1.0, "period of the /diagnostics status", read_only=True, low=0.1, high=3600.0)
"""The /diagnostics period of every node (one row in each table)."""

__all__ = ["DIAGNOSTICS_PERIOD", "Param", "TypedParams", "declare_all", "field_name", "help_text", "validate", "value", "values"]
