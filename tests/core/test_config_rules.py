"""Every config field states what it allows, and loading refuses anything else before any work.

The walk: for every field of every config dataclass that users load from YAML (agent, Q-model,
ablation, with their sections), a value outside the field's rule, given as ``--set``, is one
NavqInputError naming the file, the key, the value and what is allowed. Node parameters have
their own tables (navq_ros/params.py); tests/ros/test_params.py walks those.
"""

from __future__ import annotations

import dataclasses
import re
import typing
from pathlib import Path

import pytest

from navq_core.config import Allowed, ConfigError, check_fields, field_rule, load_config
from navq_core.errors import NavqInputError
from navq_core.eval.ablation import AblationConfig, AblationRow
from navq_core.models.navq import NavQConfig
from navq_core.models.qmodel import QModelConfig
from navq_core.train.agent_train import AgentDataConfig, AgentTrainConfig
from navq_core.train.stage1 import DataConfig, Stage1Config

REPO = Path(__file__).resolve().parents[2]
# (root config class, a shipped file it loads, {section: its class})
ROOTS = [
    (AgentTrainConfig, REPO / "config/agent_synthetic.yaml", {"": AgentTrainConfig, "model": NavQConfig, "data": AgentDataConfig}),
    (Stage1Config, REPO / "config/qmodel_small.yaml", {"": Stage1Config, "model": QModelConfig, "data": DataConfig}),
    (AblationConfig, REPO / "config/ablate_synthetic.yaml", {"": AblationConfig}),
]


def outside(rule: Allowed, tp: type) -> list:
    """Values the rule refuses (one past each bound, a non-choice, a non-finite float)."""
    bad: list = []
    step = 1 if tp is int else 0.5
    if rule.ge is not None:
        bad.append(rule.ge - step)
    if rule.gt is not None:
        bad.append(rule.gt)
    if rule.le is not None:
        bad.append(rule.le + step)
    if rule.lt is not None:
        bad.append(rule.lt)
    if rule.choices or rule.check is not None:
        bad.append("no-such-value")
    return bad


def element_type(tp):
    return typing.get_args(tp)[0] if typing.get_origin(tp) is tuple else tp


def fields_of(sections: dict[str, type]):
    for prefix, cls in sections.items():
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            tp = hints[f.name]
            if not dataclasses.is_dataclass(tp) and not dataclasses.is_dataclass(element_type(tp)):  # sections: walked as their own
                yield prefix, cls, f, tp


CASES = [(root, path, f"{prefix + '.' if prefix else ''}{f.name}", field_rule(f), tp)
         for root, path, sections in ROOTS for prefix, cls, f, tp in fields_of(sections)]


@pytest.mark.parametrize(("root", "path", "key", "rule", "tp"), CASES, ids=[f"{c[0].__name__}.{c[2]}" for c in CASES])
def test_every_field_states_what_it_allows(root, path, key, rule, tp) -> None:
    if tp is bool:
        assert rule is None, f"{key}: a bool needs no rule"
        return
    assert rule is not None, f"{key}: no allowed(...) rule next to the field"
    if element_type(tp) in (int, float):
        assert rule.bounds, f"{key}: a number needs a range"
    assert rule.describe(), f"{key}: the rule says nothing"


@pytest.mark.parametrize(("root", "path", "key", "rule", "tp"), [c for c in CASES if c[3] is not None and c[3].bounds],
                         ids=[f"{c[0].__name__}.{c[2]}" for c in CASES if c[3] is not None and c[3].bounds])
def test_a_value_outside_a_fields_rule_is_one_line_naming_file_key_value_and_rule(root, path, key, rule, tp) -> None:
    elem = element_type(tp)
    for bad in outside(rule, elem):
        value = [bad] if typing.get_origin(tp) is tuple and len(typing.get_args(tp)) == 2 and typing.get_args(tp)[1] is Ellipsis else bad
        if typing.get_origin(tp) is tuple and len(typing.get_args(tp)) == 2 and typing.get_args(tp)[1] is not Ellipsis:
            value = [bad, bad]  # a (start, stop) pair
        raw = repr(value) if not isinstance(value, str) else value
        with pytest.raises(NavqInputError) as err:
            load_config(root, path, [f"{key}={raw}"])
        message = str(err.value)
        assert message.startswith(f"{path} --set: {key}="), message
        assert rule.describe() in message, message
        assert "\n" not in message


def test_cross_field_rules() -> None:
    cases = [
        (AgentTrainConfig, ["pretrain_iters=0", "dagger_iters=0"], "pretrain_iters=0: nothing to train"),
        (AgentTrainConfig, ["model.hidden=130"], "model.hidden=130: must be divisible by n_head (4)"),
        (AgentTrainConfig, ["q_source=none"], "q_source='none': the agent's future branch needs Q-features"),
        (AgentTrainConfig, ["room_weight=0.3"], "model.room_classes=0: room_weight > 0 needs 29"),
        (AgentTrainConfig, ["data.train_seeds=(5, 5)"], "data.train_seeds=(5, 5): must be a non-empty range"),
        (Stage1Config, ["mae_iters=0", "iters=0"], "iters=0: nothing to train"),
        (Stage1Config, ["model.d_model=130"], "model.d_model=130: must be a multiple of n_head (4)"),
        (AblationConfig, ["gammas=(0.1, 0.7)"], "rows=[]: the gamma table needs a row named 'full'"),
    ]
    for root, overrides, message in cases:
        with pytest.raises(NavqInputError, match="^" + re.escape(f"--set: {message}")):
            load_config(root, None, overrides)


def test_a_non_finite_number_in_the_yaml_file_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "agent.yaml"
    path.write_text("lr: .nan\n")
    with pytest.raises(NavqInputError, match=r"agent\.yaml: lr=nan: must be > 0"):
        load_config(AgentTrainConfig, path)


def test_a_bad_value_in_the_yaml_file_names_the_file_not_set(tmp_path: Path) -> None:
    path = tmp_path / "agent.yaml"
    path.write_text("batch_size: 4\nmodel:\n  dropout: 1.5\n")
    with pytest.raises(NavqInputError) as err:
        load_config(AgentTrainConfig, path)
    assert str(err.value) == f"{path}: model.dropout=1.5: must lie in [0, 1)"


@pytest.mark.parametrize("name", [f.name for f in dataclasses.fields(AblationRow)])
def test_every_ablation_row_field_states_what_it_allows(name: str) -> None:
    assert field_rule(next(f for f in dataclasses.fields(AblationRow) if f.name == name)) is not None


def test_an_ablation_row_is_checked_with_its_index(tmp_path: Path) -> None:
    path = tmp_path / "ablate.yaml"
    path.write_text("rows:\n  - {name: baseline, label: History only}\n  - {name: ../up, label: Escapes}\n")
    with pytest.raises(NavqInputError, match=r"rows\[1\]\.name='\.\./up': a folder name"):
        load_config(AblationConfig, path)


def test_rules_hold_for_programmatic_construction_too() -> None:
    with pytest.raises(ConfigError, match="n_layer=0"):
        QModelConfig(n_layer=0)
    with pytest.raises(ConfigError, match=r"name='a b'"):
        AblationRow(name="a b", label="x")
    check_fields(NavQConfig())  # the defaults are allowed
