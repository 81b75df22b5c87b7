"""An episode source's side of the protocol: sim_node's and map_bridge_node's one way.

Each episode's latched ``instruction`` (stamped with the source's fully-qualified name, which
agent_node checks against its ``episode_sources``) and each step's ``observation``, stamped
just before it goes out: the latency clock (the ledger's ``sent``, the agent's round trip)
starts there, after the conversion. And each ``decision`` taken in: only from the node's
``decision_source`` (checked before the ledger, so a stranger can neither move the robot nor end
the episode), then the ledger's verdict; every refusal counted and logged throttled.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from rclpy.node import Node

from navq_msgs.msg import Decision, Instruction, Observation
from std_msgs.msg import Header

from navq_core.agent.inputs import StepInput
from navq_core.episode import AgentDecision, EpisodeLedger, Verdict
from navq_ros import qos, topics
from navq_ros.cdr import StepHead
from navq_ros.nodes.common import Screen
from navq_ros.conversions import decision_from_msg, step_to_msg
from navq_ros.diagnostics import RejectionLog
from navq_ros.sources import from_source


class EpisodePublisher:
    """The instruction and observation publishers of an episode source node, and its decision check."""

    def __init__(self, node: Node, ledger: EpisodeLedger) -> None:
        self._node, self._ledger = node, ledger
        self._instruction = node.create_publisher(Instruction, topics.INSTRUCTION, qos.LATCHED)
        self._observation = node.create_publisher(Observation, topics.OBSERVATION, qos.STEP)

    @property
    def listeners(self) -> int:
        """Subscribers of ``observation`` (start_episode waits for ``min_listeners`` of them)."""
        return self._observation.get_subscription_count()

    @property
    def observation_topic(self) -> str:
        return self._observation.topic_name

    def instruction(self, episode_id: str, instr_id: str, scan: str, text: str, feature_space: str, max_steps: int,
                    frame_id: str, stamp) -> None:
        self._instruction.publish(Instruction(
            header=Header(stamp=stamp, frame_id=frame_id), episode_id=episode_id, step=0, instr_id=instr_id, scan=scan,
            text=text, feature_space=feature_space, max_steps=max_steps, source=self._node.get_fully_qualified_name()))

    def observation(self, step: StepInput, episode_id: str, object_names: list[str], frame_id: str) -> None:
        msg = step_to_msg(step, episode_id, object_names=object_names, frame_id=frame_id)
        msg.header.stamp = self._node.get_clock().now().to_msg()  # the latency clock starts here
        self._ledger.sent(time.monotonic())
        self._observation.publish(msg)

    def decision_screen(self, decision_source: Callable[[], str], rejections: RejectionLog) -> Screen:
        """The screen of the node's decision subscription: a decision from another node than
        ``decision_source()``, or for another episode or step, is counted and logged throttled
        and never deserialized; the rest goes to :meth:`take_decision`."""
        return Screen(lambda head: self._may_be_awaited(head, decision_source(), rejections),
                      lambda why: rejections.reject("decision", why), with_source=True)

    def _may_be_awaited(self, head: StepHead, decision_source: str, rejections: RejectionLog) -> bool:
        if not from_source(head.source, decision_source, self._node.get_namespace()):
            rejections.reject("decision", f"from {head.source or 'an unnamed node'}, not from decision_source {decision_source!r}")
            return False
        refused = self._ledger.screen(head.episode_id, head.step)
        if refused is not None:
            rejections.reject("decision", refused.reason)
            return False
        return True

    def take_decision(self, msg: Decision, decision_source: str, rejections: RejectionLog) -> tuple[AgentDecision, Verdict] | None:
        """The decision and the ledger's verdict on it; None for a decision from another node than
        ``decision_source``. A refused one (stranger or verdict) is counted and logged throttled;
        the caller ends the episode where ``verdict.ends``."""
        if not from_source(msg.source, decision_source, self._node.get_namespace()):
            rejections.reject("decision", f"from {msg.source or 'an unnamed node'}, not from decision_source {decision_source!r}")
            return None
        decision = decision_from_msg(msg)
        verdict = self._ledger.check(decision, time.monotonic())
        if not verdict.accepted:
            rejections.reject("decision", verdict.reason)
        return decision, verdict


__all__ = ["EpisodePublisher"]
