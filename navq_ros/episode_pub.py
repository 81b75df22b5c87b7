"""What an episode source publishes: sim_node's and map_bridge_node's one way.

Each episode's latched ``instruction`` (stamped with the source's fully-qualified name, which
agent_node checks against its ``episode_sources``) and each step's ``observation``, stamped
just before it goes out: the latency clock (the ledger's ``sent``, the agent's round trip)
starts there, after the conversion.
"""

from __future__ import annotations

import time

from rclpy.node import Node

from navq_msgs.msg import Instruction, Observation
from std_msgs.msg import Header

from navq_core.agent.inputs import StepInput
from navq_core.episode import EpisodeLedger
from navq_ros import qos, topics
from navq_ros.conversions import step_to_msg


class EpisodePublisher:
    """The instruction and observation publishers of an episode source node."""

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


__all__ = ["EpisodePublisher"]
