"""agent_node and qmodel_node reject malformed and stale messages with a logged reason, and keep working.

This process plays sim_node (and, for the agent, the Q-model: qmodel_node's output is
remapped away so only this test's Q-features reach agent_node).
"""

from __future__ import annotations

import array
from collections.abc import Iterator
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("navq_msgs", reason="navq_msgs is not built into this environment (run `make setup`)")

import rclpy  # noqa: E402
from navq_msgs.msg import Decision, EpisodeResult, Instruction, Observation, QFeatures  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from conftest import SPLIT, STARTUP_S, LineLog  # noqa: E402
from navq_ros import qos, topics  # noqa: E402
from navq_ros.conversions import q_to_msg, step_to_msg  # noqa: E402
from navq_ros.driver import EpisodeDriver  # noqa: E402
from navq_core.process import Bringup  # noqa: E402
from navq_ros.launcher import default_params_file, node_specs, overlay_params  # noqa: E402

QMODEL_OUT = "q_features_from_qmodel"  # where qmodel_node publishes in this test
WAIT_S = 15.0


@pytest.fixture(scope="module")
def pair(ros_env, checkpoints, overlay_dir) -> Iterator[SimpleNamespace]:
    overlay = overlay_params(overlay_dir / "malformed.yaml", {
        "agent_node": {"checkpoint": str(checkpoints.navq), "q_deadline_ms": 30_000.0},
        "qmodel_node": {"checkpoint": str(checkpoints.navq)},
    })
    files = [default_params_file(), overlay]
    # qmodel_node on its multi-threaded executor here (the default, single, runs everywhere else).
    qmodel_args = ["-r", f"{topics.Q_FEATURES}:={QMODEL_OUT}", "-p", "executor:=multi"]
    specs = node_specs(["agent_node"], files) + node_specs(["qmodel_node"], files, qmodel_args)
    log = LineLog()
    bringup = Bringup(specs, sink=log, env=ros_env).start()
    rclpy.init()
    node = EpisodeDriver("test_fake_sim")
    got = SimpleNamespace(decisions=[], q=[])
    pubs = SimpleNamespace(
        instruction=node.create_publisher(Instruction, topics.INSTRUCTION, qos.LATCHED),
        observation=node.create_publisher(Observation, topics.OBSERVATION, qos.STEP),
        q=node.create_publisher(QFeatures, topics.Q_FEATURES, qos.STEP),
        result=node.create_publisher(EpisodeResult, topics.EPISODE_RESULT, qos.STEP),
    )
    subs = [node.create_subscription(Decision, topics.DECISION, got.decisions.append, qos.STEP),
            node.create_subscription(QFeatures, QMODEL_OUT, got.q.append, qos.STEP)]
    try:
        def ready() -> bool:  # every pair matched: agent, qmodel and this node's own subscriptions
            assert bringup.failed() is None, bringup.failed()
            counts = [pubs.observation.get_subscription_count(), pubs.q.get_subscription_count(),
                      pubs.result.get_subscription_count(), pubs.instruction.get_subscription_count()]
            return all(c >= n for c, n in zip(counts, [3, 2, 3, 1])) and \
                all(sub.get_publisher_count() >= 1 for sub in subs)  # noqa: E127
        assert node.spin_until(ready, STARTUP_S), "agent_node / qmodel_node did not come up"
        node.spin_for(1.0)
        yield SimpleNamespace(bringup=bringup, node=node, pubs=pubs, got=got, log=log)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        codes = bringup.stop()
    assert codes == {name: 0 for name in codes}, f"not every node exited 0 on SIGINT: {codes}"


@pytest.fixture(scope="module")
def episode():
    """A real first step of a synthetic episode, as features."""
    from navq_core.agent.inputs import featurize
    from navq_core.encoders import make_text_encoder
    from navq_core.features import encode_scene
    from navq_core.sim.env import NavEnv
    from navq_core.sim.scenes import synthetic_source

    source = synthetic_source(SPLIT, 0, 1, 1)
    ep = source.episodes[0]
    encoder = make_text_encoder("hash")
    obs = NavEnv(source.scene(ep.scan), ep).reset()
    step = featurize(obs, encode_scene(source.scene(ep.scan), encoder), encoder)
    return SimpleNamespace(episode=ep, step=step, names=[o.name for o in obs.view.objects])


def _logged(pair, node: str, text: str) -> bool:
    return pair.node.spin_until(lambda: any(text in ln for ln in pair.log.of(node)), WAIT_S)


def _obs(episode, episode_id: str, step: int = 0) -> Observation:
    msg = step_to_msg(episode.step, episode_id, object_names=episode.names)
    msg.step = step
    return msg


def test_malformed_and_stale_messages_are_rejected(pair, episode) -> None:
    node, pubs, got = pair.node, pair.pubs, pair.got
    eid = "test-episode#1"
    pubs.instruction.publish(Instruction(episode_id=eid, instr_id="test", scan=episode.episode.scan,
                                         text=episode.episode.instruction, feature_space="hash-384", max_steps=15,
                                         source="/sim_node"))  # this test stands in for sim_node (agent_node's episode_sources)
    assert _logged(pair, "agent_node", f"episode {eid}:")

    wrong_dim = _obs(episode, eid)
    wrong_dim.dim, wrong_dim.data = 100, array.array("f", np.zeros(36 * 100, np.float32).tobytes())
    pubs.observation.publish(wrong_dim)
    assert _logged(pair, "agent_node", "wrong dimension: features are 100-d, the model takes 384-d")
    assert _logged(pair, "qmodel_node", "wrong dimension: features are 100-d")

    nan = _obs(episode, eid)
    nan.data[7] = float("nan")
    pubs.observation.publish(nan)
    assert _logged(pair, "agent_node", "view features contains NaN")
    assert _logged(pair, "qmodel_node", "view features contains NaN")
    assert not got.decisions and not got.q  # nothing was answered

    pubs.observation.publish(_obs(episode, eid))  # the real step 0
    assert node.spin_until(lambda: len(got.q) == 1, WAIT_S), "qmodel_node gave no Q-features"
    real_q = got.q[0]
    assert real_q.step == 0 and real_q.history_nodes == 1 and list(real_q.candidate_ids) == [c.node_id for c in episode.step.candidates]

    q = np.frombuffer(real_q.data, np.float32).reshape(len(real_q.candidate_ids), real_q.dim)
    unknown = q_to_msg(eid, 0, ["not-a-candidate", *real_q.candidate_ids[1:]], q, history_nodes=1, inference_ms=0.0)
    pubs.q.publish(unknown)
    assert _logged(pair, "agent_node", "unknown candidate id(s) ['not-a-candidate']")
    bad_q = q_to_msg(eid, 0, real_q.candidate_ids, np.where(np.arange(q.size).reshape(q.shape) == 3, np.nan, q), history_nodes=1, inference_ms=0.0)
    pubs.q.publish(bad_q)
    assert _logged(pair, "agent_node", "Q-features contains NaN")
    assert not got.decisions  # still waiting for usable Q-features

    # qmodel_node ran FE beside the Q-model (it got the instruction first): over the agent's map of step 0.
    assert real_q.fe_model and real_q.fe_dim > 0 and list(real_q.map_node_ids) == ["", episode.step.node_id, *real_q.candidate_ids]
    assert len(real_q.fe_data) == len(real_q.map_node_ids) * real_q.fe_dim
    forged = q_to_msg(eid, 0, real_q.candidate_ids, q, history_nodes=1, inference_ms=0.0)
    forged.fe_model, forged.map_node_ids, forged.fe_dim = real_q.fe_model, real_q.map_node_ids, real_q.fe_dim
    forged.fe_data = array.array("f", real_q.fe_data)
    forged.fe_data[5] = float("nan")
    pubs.q.publish(forged)  # good Q-features, broken FE outputs: FE runs in agent_node on the Q-features
    assert node.spin_until(lambda: len(got.decisions) == 1, WAIT_S), "agent_node did not decide"
    assert _logged(pair, "agent_node", "FE outputs contains NaN")
    d = got.decisions[0]
    assert d.episode_id == eid and d.step == 0 and not d.history_only and not d.future_beside

    pubs.q.publish(real_q)  # its step is decided: nothing happens
    node.spin_for(0.5)
    assert len(got.decisions) == 1

    pubs.observation.publish(_obs(episode, eid, step=0))  # the same step again
    assert _logged(pair, "agent_node", "stale step 0")
    assert _logged(pair, "qmodel_node", "step 0 again")

    pubs.result.publish(EpisodeResult(episode_id=eid, outcome="stopped"))
    node.spin_for(0.5)
    pubs.observation.publish(_obs(episode, eid, step=1))  # an ended episode
    assert _logged(pair, "agent_node", f"stale episode id '{eid}'")
    assert _logged(pair, "qmodel_node", f"stale episode id '{eid}'")

    other = "test-episode#other-space"  # features from another encoder than the checkpoint's: refused
    pubs.instruction.publish(Instruction(episode_id=other, text="go to the sink", feature_space="minilm-l6-v2", max_steps=15,
                                         source="/sim_node"))
    assert _logged(pair, "agent_node", "the observations are in space minilm-l6-v2, this checkpoint was trained in text:hash-384")
    pubs.observation.publish(_obs(episode, other))
    assert _logged(pair, "agent_node", f"episode {other} was refused")

    # Both keep working: a new episode, this time without Q-features for the agent.
    client = node.create_client(SetParameters, "/agent_node/set_parameters")
    assert node.spin_until(client.service_is_ready, WAIT_S)
    future = client.call_async(SetParameters.Request(parameters=[Parameter("q_deadline_ms", value=300.0).to_parameter_msg()]))
    assert node.spin_until(future.done, WAIT_S) and future.result().results[0].successful
    eid2 = "test-episode#2"
    pubs.instruction.publish(Instruction(episode_id=eid2, instr_id="test", scan=episode.episode.scan,
                                         text=episode.episode.instruction, feature_space="hash-384", max_steps=15,
                                         source="/sim_node"))
    pubs.observation.publish(_obs(episode, eid2))
    assert node.spin_until(lambda: len(got.decisions) == 2 and len([q for q in got.q if q.episode_id == eid2]) == 1, WAIT_S)
    assert got.decisions[1].episode_id == eid2 and got.decisions[1].history_only
    assert [q.history_nodes for q in got.q if q.episode_id == eid2] == [1]
    assert _logged(pair, "agent_node", "deciding history-only")

    # An observation before its instruction: qmodel_node sends its Q-features without FE and holds
    # the step; the instruction then replays it into FE beside's map, so later steps have FE outputs
    # over the agent's map. Here this test hands qmodel_node's messages on to the agent.
    future = client.call_async(SetParameters.Request(parameters=[Parameter("q_deadline_ms", value=30_000.0).to_parameter_msg()]))
    assert node.spin_until(future.done, WAIT_S) and future.result().results[0].successful
    eid3 = "test-episode#3"

    def from_qmodel(k: int) -> QFeatures:
        assert node.spin_until(lambda: len([q for q in got.q if q.episode_id == eid3]) > k, WAIT_S), f"no Q-features for step {k}"
        return [q for q in got.q if q.episode_id == eid3][k]

    def decided(k: int) -> Decision:
        assert node.spin_until(lambda: any(d.episode_id == eid3 and d.step == k for d in got.decisions), WAIT_S), f"step {k} undecided"
        return next(d for d in got.decisions if d.episode_id == eid3 and d.step == k)

    pubs.observation.publish(_obs(episode, eid3))
    first = from_qmodel(0)
    assert not first.fe_model and not first.fe_data  # no instruction yet: no FE beside
    pubs.instruction.publish(Instruction(episode_id=eid3, instr_id="test", scan=episode.episode.scan,
                                         text=episode.episode.instruction, feature_space="hash-384", max_steps=15,
                                         source="/sim_node"))
    assert _logged(pair, "agent_node", f"episode {eid3}:")
    pubs.q.publish(first)
    d0 = decided(0)
    assert not d0.history_only and not d0.future_beside  # FE ran in agent_node

    pubs.observation.publish(_obs(episode, eid3, step=1))  # the same viewpoint again
    second = from_qmodel(1)
    assert second.fe_model == real_q.fe_model and list(second.map_node_ids) == list(d0.slot_ids)
    other_model = QFeatures()
    for field in QFeatures.get_fields_and_field_types():
        setattr(other_model, field, getattr(second, field))
    other_model.fe_model = "0" * len(second.fe_model)  # FE outputs of another checkpoint: not used
    pubs.q.publish(other_model)
    d1 = decided(1)
    assert not d1.history_only and not d1.future_beside
    assert _logged(pair, "agent_node", "FE outputs from another model")

    pubs.observation.publish(_obs(episode, eid3, step=2))
    third = from_qmodel(2)
    pubs.q.publish(third)
    d2 = decided(2)
    assert d2.future_beside and not d2.history_only  # the replayed map is the agent's: FE beside is used
    assert pair.bringup.failed() is None
