"""navq_ros.params.TypedParams: one typed dataclass per node, rebuilt after an accepted set."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

pytest.importorskip("rclpy", reason="rclpy is not installed in this environment (run `make setup`)")

import rclpy  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from navq_ros.params import Param, TypedParams  # noqa: E402

TABLE = (
    Param("rate_hz", 2.0, "a rate", low=0.1, high=10.0),
    Param("synthetic.split", "val_unseen", "a split", choices=("val_unseen", "test_unseen")),
    Param("scans", ("a",), "scan ids"),
    Param("frozen", 3, "read-only", read_only=True),
)


@dataclass(frozen=True)
class Params:
    rate_hz: float
    synthetic_split: str
    scans: tuple[str, ...]
    frozen: int


@pytest.fixture()
def node(ros_env):
    rclpy.init()
    n = Node("typed_params_test")
    yield n
    n.destroy_node()
    rclpy.try_shutdown()


def test_typed_params_follow_accepted_sets_only(node: Node) -> None:
    params = TypedParams(node, TABLE, Params)
    assert params.current == Params(2.0, "val_unseen", ("a",), 3)
    assert node.set_parameters([Parameter("rate_hz", value=5.0), Parameter("scans", value=["x", "y"])])[0].successful
    assert params.current.rate_hz == 5.0 and params.current.scans == ("x", "y")
    result = node.set_parameters([Parameter("synthetic.split", value="bogus")])[0]
    assert not result.successful and "synthetic.split must be one of" in result.reason
    assert params.current.synthetic_split == "val_unseen"  # a refused value changes nothing
    assert not node.set_parameters([Parameter("frozen", value=4)])[0].successful
    assert params.current.frozen == 3


def test_a_dataclass_that_misses_a_parameter_is_refused(node: Node) -> None:
    @dataclass(frozen=True)
    class Short:
        rate_hz: float

    with pytest.raises(TypeError, match="parameters without a field"):
        TypedParams(node, TABLE, Short)


# ----------------------------------------------------------------------------- every node's table (issue #33)
def _node_tables():
    import importlib

    from navq_ros.entry_points import NODES

    return [(exe, p) for exe, module in NODES.items() for p in importlib.import_module(module).PARAMS]


@pytest.mark.parametrize(("exe", "param"), _node_tables(), ids=lambda x: x if isinstance(x, str) else x.name)
def test_every_node_parameter_states_what_it_allows_and_refuses_the_rest(exe: str, param: Param) -> None:
    """A number has a range; a value outside it (or outside the choices) is refused with a reason naming the parameter."""
    from navq_ros.params import validate

    if param.py_type in (int, float):
        assert param.low is not None or param.check is not None, f"{exe}.{param.name}: a number needs a range"
    bad = []
    if param.low is not None:
        step = 1 if param.py_type is int else 0.5
        bad += [param.py_type(param.low - step), param.py_type(param.high + step)]
    if param.py_type is float:
        bad.append(float("nan"))
    if param.choices:
        bad.append("no-such-choice")
    for value in bad:
        result = validate((param,), [Parameter(param.name, value=value)])
        assert not result.successful and param.name in result.reason, (exe, param.name, value, result.reason)
    assert validate((param,), [Parameter(param.name, value=list(param.default) if param.py_type is tuple else param.default)]).successful
