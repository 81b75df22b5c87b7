"""Messages <-> StepInput / Q-features: exact round trips and the validation the nodes rely on (no processes)."""

from __future__ import annotations

import array
import math

import numpy as np
import pytest

pytest.importorskip("navq_msgs", reason="navq_msgs is not built into this environment (run `make setup`)")

from navq_msgs.msg import Decision  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

from navq_core.errors import NavqInputError  # noqa: E402
from navq_ros import conversions as cv  # noqa: E402
from navq_ros.nodes import agent_node, qmodel_node, sim_node  # noqa: E402
from navq_ros.params import Param, help_text, validate  # noqa: E402


@pytest.fixture(scope="module")
def step():
    from navq_core.agent.inputs import featurize
    from navq_core.encoders import make_text_encoder
    from navq_core.features import encode_scene
    from navq_core.sim.env import NavEnv
    from navq_core.sim.scenes import synthetic_source
    from navq_core.types import Action

    source = synthetic_source("val_unseen", 0, 1, 1)
    ep = source.episodes[0]
    encoder = make_text_encoder("hash")
    env = NavEnv(source.scene(ep.scan), ep)
    obs = env.reset()
    obs = env.step(Action(obs.candidates[0].node_id))  # step 1: the heading is along the edge walked
    return featurize(obs, encode_scene(source.scene(ep.scan), encoder), encoder), [o.name for o in obs.view.objects]


def _wire(msg):
    return deserialize_message(serialize_message(msg), type(msg))


def test_observation_round_trip_is_exact(step) -> None:
    s, names = step
    assert s.objects and len(s.candidates) >= 2 and s.step == 1
    back = cv.step_from_msg(_wire(cv.step_to_msg(s, "ep#1", object_names=names)), expected_dim=s.views.shape[1])
    assert back.step == s.step and back.node_id == s.node_id and back.heading == s.heading
    np.testing.assert_array_equal(back.views, s.views)
    np.testing.assert_array_equal(back.position, s.position)
    assert back.candidates == s.candidates  # float64 angles and positions: equal, not close
    assert [o.obj_id for o in back.objects] == [o.obj_id for o in s.objects]
    for a, b in zip(back.objects, s.objects):
        np.testing.assert_array_equal(a.feature, b.feature)
        assert (a.heading, a.elevation, a.size) == (b.heading, b.elevation, b.size)


def test_image_views_carry_their_text_features_and_each_reader_checks_its_space(step) -> None:
    """An image step's views (image rows) and q_views (their texts, the Q-model's space) both cross the wire."""
    import dataclasses

    s, names = step
    rng = np.random.default_rng(0)
    image = dataclasses.replace(s, views=rng.normal(size=(36, 768)).astype(np.float32), q_views=s.views,
                                objects=tuple(dataclasses.replace(o, feature=rng.normal(size=768).astype(np.float32)) for o in s.objects))
    msg = _wire(cv.step_to_msg(image, "ep#1", object_names=names))
    assert (msg.dim, msg.q_dim) == (768, s.views.shape[1])
    back = cv.step_from_msg(msg, expected_dim=768, expected_q_dim=s.views.shape[1])  # agent_node of an image agent
    np.testing.assert_array_equal(back.views, image.views)
    np.testing.assert_array_equal(back.q_views, s.views)
    np.testing.assert_array_equal(back.descriptor, s.descriptor)  # R(N) stays in the text space
    assert cv.step_from_msg(msg, expected_q_dim=s.views.shape[1]).q_views is not None  # qmodel_node reads the text space
    text = _wire(cv.step_to_msg(s, "ep#1", object_names=names))
    assert text.q_dim == 0 and len(text.q_data) == 0 and cv.step_from_msg(text).q_views is None
    with pytest.raises(NavqInputError, match=r"features are 768-d, the Q-model's text space is \d+-d \(no q_data"):
        cv.step_from_msg(_wire(cv.step_to_msg(dataclasses.replace(image, q_views=None), "ep#1", object_names=names)), 768,
                         expected_q_dim=s.views.shape[1])  # an image source that left its texts out
    with pytest.raises(NavqInputError, match=r"q_data \(the views' text features\) are"):
        cv.step_from_msg(msg, expected_q_dim=512)
    msg.q_data = msg.q_data[:-1]
    with pytest.raises(NavqInputError, match="wrong dimension: q_data has"):
        cv.step_from_msg(msg, 768)
    text.q_data = [0.0] * 4
    with pytest.raises(NavqInputError, match="q_data holds 4 values with q_dim 0"):
        cv.step_from_msg(text)


@pytest.mark.parametrize("breakage, reason", [
    (lambda m: setattr(m, "dim", 12), "wrong dimension"),
    (lambda m: setattr(m, "num_views", 12), "num_views is 12"),
    (lambda m: setattr(m, "data", m.data[:-1]), "wrong dimension: view features"),
    (lambda m: m.data.__setitem__(5, math.nan), "NaN"),
    (lambda m: setattr(m, "heading", math.inf), "heading must be finite"),
    (lambda m: setattr(m.candidates[0], "id", m.candidates[1].id), "duplicated"),
    (lambda m: setattr(m.candidates[0], "view_index", 36), "view_index 36"),
    (lambda m: setattr(m, "episode_id", ""), "empty episode_id"),
])
def test_malformed_observations_raise_a_reason(step, breakage, reason) -> None:
    s, names = step
    msg = _wire(cv.step_to_msg(s, "ep#1", object_names=names))
    assert len(msg.candidates) >= 2
    breakage(msg)
    with pytest.raises(NavqInputError, match=reason):
        cv.step_from_msg(msg, expected_dim=s.views.shape[1])


def test_q_features_follow_the_observation_order_and_are_checked(step) -> None:
    s, _ = step
    ids = [c.node_id for c in s.candidates]
    q = np.arange(len(ids) * 4, dtype=np.float32).reshape(len(ids), 4)
    msg = _wire(cv.q_to_msg("ep#1", 2, ids[::-1], q[::-1], history_nodes=3, inference_ms=1.0))
    np.testing.assert_array_equal(cv.q_from_msg(msg, ids, 4), q)  # reordered to the candidates
    with pytest.raises(NavqInputError, match="wrong dimension"):
        cv.q_from_msg(msg, ids, 8)
    with pytest.raises(NavqInputError, match=r"unknown candidate id\(s\) \['ghost'\]"):
        cv.q_from_msg(_wire(cv.q_to_msg("e", 2, ["ghost", *ids[1:]], q, history_nodes=1, inference_ms=0)), ids, 4)
    with pytest.raises(NavqInputError, match="no Q-feature for candidate"):
        cv.q_from_msg(_wire(cv.q_to_msg("e", 2, ids[1:], q[1:], history_nodes=1, inference_ms=0)), ids, 4)
    bad = q.copy()
    bad[0, 0] = math.nan
    with pytest.raises(NavqInputError, match="NaN"):
        cv.q_from_msg(_wire(cv.q_to_msg("e", 2, ids, bad, history_nodes=1, inference_ms=0)), ids, 4)


def test_fe_outputs_travel_exactly_and_are_checked(step) -> None:
    from navq_core.agent.future_beside import FutureOutputs

    s, _ = step
    ids = [c.node_id for c in s.candidates]
    slots = ["", s.node_id, *ids]
    fe = FutureOutputs(slots, np.random.default_rng(0).standard_normal((len(slots), 8)).astype(np.float32))
    q = np.zeros((len(ids), 4), np.float32)
    msg = _wire(cv.q_to_msg("ep#1", 2, ids, q, history_nodes=3, inference_ms=1.0, fe=fe, fe_model="abc", fe_ms=0.5))
    assert msg.fe_model == "abc" and msg.fe_ms == pytest.approx(0.5) and list(msg.map_node_ids) == slots
    np.testing.assert_array_equal(cv.fe_from_msg(msg, slots, 8), fe.fe_out)  # bit for bit
    with pytest.raises(NavqInputError, match="FE outputs are 8-d, the model's hidden size is 16"):
        cv.fe_from_msg(msg, slots, 16)
    with pytest.raises(NavqInputError, match="FE ran over another map"):
        cv.fe_from_msg(msg, slots[:-1], 8)
    msg.fe_data[3] = math.nan
    with pytest.raises(NavqInputError, match="FE outputs contains NaN"):
        cv.fe_from_msg(msg, slots, 8)
    plain = _wire(cv.q_to_msg("ep#1", 2, ids, q, history_nodes=3, inference_ms=1.0))
    assert not plain.fe_model and not plain.map_node_ids and not plain.fe_data  # no FE beside: nothing of it


def test_decision_checks_and_slot_scores() -> None:
    with pytest.raises(NavqInputError, match="neither stop nor a waypoint"):
        cv.check_decision(Decision(episode_id="e", step=0))
    with pytest.raises(NavqInputError, match="stop with a waypoint"):
        cv.check_decision(Decision(episode_id="e", step=0, stop=True, waypoint_id="a"))
    slots = np.array([0.5, 2.0, -math.inf, 1.0], np.float32)  # LE's stop and two candidates on 4 slots (StepResult.slot_scores)
    d = Decision(slot_ids=["", "a", "b", "c"], fused_scores=cv.floats(np.array([0, 1, 2, 3], np.float32)),
                 global_scores=cv.floats(np.zeros(4, np.float32)), local_scores=cv.floats(slots))
    assert cv.candidate_scores(d, ["c", "a"]) == [("c", 3.0, 0.0, 1.0, None), ("a", 1.0, 0.0, 2.0, None)]
    assert isinstance(d.fused_scores, array.array)


def test_parameter_tables_validate_with_reasons() -> None:
    table = (Param("rate", 1.0, "r", low=0.0, high=2.0), Param("mode", "a", "m", choices=("a", "b")),
             Param("name", "x", "n", check=lambda v: "" if v else "name must not be empty"))
    assert validate(table, [Parameter("rate", value=1.5)]).successful
    assert "rate must be in" in validate(table, [Parameter("rate", value=3.0)]).reason
    assert "one of ['a', 'b']" in validate(table, [Parameter("mode", value="c")]).reason
    assert validate(table, [Parameter("name", value="")]).reason == "name must not be empty"
    assert validate(table, [Parameter("unrelated", value=1)]).successful
    for module in (sim_node, qmodel_node, agent_node):  # every node: descriptors build, help lists every parameter
        for p in module.PARAMS:
            assert p.descriptor().description
            assert p.reason(p.default) == "", p.name
        text = help_text("x", "summary", module.PARAMS)
        assert all(p.name in text for p in module.PARAMS)
    assert sim_node.PARAMS[[p.name for p in sim_node.PARAMS].index("encoder")].reason("bogus").startswith("encoder must be")


def test_checkpoint_kinds_for_the_nodes(checkpoints, tmp_path) -> None:
    import dataclasses

    from navq_core.models.qmodel import QModel, QModelConfig
    from navq_core.checkpoints import QMODEL_KIND, Checkpoint, load_q_model, save_checkpoint
    from navq_ros.demo import needs_q_model
    from navq_ros.launcher import checkpoint_encoder

    assert needs_q_model(checkpoints.navq) and not needs_q_model(checkpoints.baseline)
    assert checkpoint_encoder(checkpoints.navq) == "hash"
    assert load_q_model(str(checkpoints.navq), "cpu").config.q_dim == 384  # the embedded Q-model
    q = QModel(QModelConfig(d_model=32, n_head=2, n_layer=1))
    path = save_checkpoint(tmp_path / "qmodel.pt", Checkpoint(QMODEL_KIND, dataclasses.asdict(q.config), q.state_dict()))
    assert load_q_model(str(path), "cpu").config.d_model == 32  # a Q-model checkpoint
    with pytest.raises(NavqInputError, match="embeds no Q-model"):
        load_q_model(str(checkpoints.baseline), "cpu")
    with pytest.raises(NavqInputError, match="not found"):
        load_q_model(str(tmp_path / "missing.pt"), "cpu")
    (tmp_path / "junk.pt").write_text("not a checkpoint")
    with pytest.raises(NavqInputError, match="not a readable navq checkpoint"):
        load_q_model(str(tmp_path / "junk.pt"), "cpu")


def test_blocked_edges_survive_the_round_trip(step) -> None:
    import dataclasses

    blocked = dataclasses.replace(step[0], blocked=(("a", "b"), ("c", "d")))
    back = cv.step_from_msg(_wire(cv.step_to_msg(blocked, "ep")))
    assert back.blocked == (("a", "b"), ("c", "d"))
    msg = cv.step_to_msg(blocked, "ep")
    msg.blocked[0].target_id = ""
    with pytest.raises(NavqInputError, match="blocked edge 0 has an empty node id"):
        cv.step_from_msg(msg)


def test_detections_are_validated_and_filtered_by_score() -> None:
    from navq_msgs.msg import LabelledDetection, ViewDetections

    good = LabelledDetection(id="3", label=" sink ", attributes=["white"], score=0.8, heading=1.0, elevation=0.0, distance=2.0, size=0.1)
    weak = LabelledDetection(id="4", label="cup", score=0.1)
    dets = cv.detections_from_msg(ViewDetections(view_heading=0.0, view_elevation=0.0, detections=[good, weak]), min_score=0.5)
    assert [(d.obj_id, d.label, d.attributes, d.phrase) for d in dets] == [("3", "sink", ("white",), "a white sink")]
    for bad, match in ((LabelledDetection(id="", label="x"), "empty id or label"),
                       (LabelledDetection(id="1", label="x", heading=math.nan), "heading must be finite"),
                       (LabelledDetection(id="1", label="x", size=2.0), "size in")):
        with pytest.raises(NavqInputError, match=match):
            cv.detections_from_msg(ViewDetections(detections=[bad]))
    with pytest.raises(NavqInputError, match="view_heading must be finite"):
        cv.detections_from_msg(ViewDetections(view_heading=math.inf))
    # sight_range_m: a known distance beyond it is dropped, an unknown one (0) kept
    far = LabelledDetection(id="5", label="bed", score=0.9, distance=9.5)
    near = LabelledDetection(id="6", label="lamp", score=0.9, distance=0.0)
    msg = ViewDetections(detections=[good, far, near])
    assert [d.obj_id for d in cv.detections_from_msg(msg, max_distance=8.0)] == ["3", "6"]
    assert [d.obj_id for d in cv.detections_from_msg(msg)] == ["3", "5", "6"]


def test_observation_spaces_match_and_legacy_names_are_text() -> None:
    from navq_core.agent.spaces import IMAGE_SPACE, TEXT_SPACE, observation_space, same_space

    text = observation_space(TEXT_SPACE, "minilm-l6-v2")
    assert same_space("text:minilm-l6-v2", text) and same_space("minilm-l6-v2", text)  # sim_node before the tag
    assert not same_space(observation_space(IMAGE_SPACE, "open_clip:ViT-B-32:random-s0"), text)
    assert not same_space("text:hash-384", text)
    with pytest.raises(ValueError, match="observation space kind"):
        observation_space("audio", "x")


def test_a_sightline_checkpoint_sets_the_simulator_and_bridge(tmp_path) -> None:
    """navq launch --checkpoint hands sim_node the checkpoint's observation model and the bridge its
    sight range; the spaces they then announce are the one the checkpoint records."""
    import yaml

    from navq_core.agent.spaces import observation_space, same_space
    from navq_core.checkpoints import load_agent, save_agent
    from navq_core.models.navq import NavQConfig, NavQModel
    from navq_ros.launcher import checkpoint_observations, launch_specs

    space = observation_space("text", "hash-384", "sightline:6")
    assert space == "text:hash-384+sightline:6" and observation_space("text", "hash-384") == "text:hash-384"
    path = save_agent(tmp_path / "a.pt", NavQModel(NavQConfig(hidden=32, n_head=2, text_layers=1, pano_layers=1, ge_layers=1, le_layers=1,
                                                                fe_layers=1, future=False)),
                      encoder="hash", observation_space=space, q_source="none", observations="sightline:6")
    assert load_agent(path).observations == "sightline:6" and checkpoint_observations(path) == ("hash", "sightline:6")
    launch_specs(None, str(path), ["sim_node", "agent_node"], tmp_path)
    overlay = yaml.safe_load((tmp_path / "navq_overrides.yaml").read_text())
    assert overlay["/**/sim_node"]["ros__parameters"]["reverie.observations"] == "sightline:6"
    assert overlay["/**/map_bridge_node"]["ros__parameters"]["sight_range_m"] == 6.0
    assert "distance_words" not in overlay["/**/map_bridge_node"]["ros__parameters"]
    assert not same_space("text:hash-384", space) and same_space(space, space)
    # a distance-words checkpoint: the bridge writes the phrase too
    words = observation_space("text", "hash-384", "sightline:6:distance-words")
    path = save_agent(tmp_path / "w.pt", NavQModel(NavQConfig(hidden=32, n_head=2, text_layers=1, pano_layers=1, ge_layers=1, le_layers=1,
                                                                fe_layers=1, future=False)),
                      encoder="hash", observation_space=words, q_source="none", observations="sightline:6:distance-words")
    launch_specs(None, str(path), ["sim_node", "agent_node"], tmp_path)
    bridge = yaml.safe_load((tmp_path / "navq_overrides.yaml").read_text())["/**/map_bridge_node"]["ros__parameters"]
    assert bridge["sight_range_m"] == 6.0 and bridge["distance_words"] is True
