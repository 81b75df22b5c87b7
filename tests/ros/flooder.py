"""A process that floods navq's topics (tests/ros/test_isolation.py): ``python flooder.py STALE N``.

Prints ``ready`` once agent_node, qmodel_node (observation) and sim_node (decision) are matched,
waits for a line on stdin (CURRENT, the running episode's id), then publishes as fast as it can: N observations to agent_node and
qmodel_node (odd: malformed ones of the running episode CURRENT; even: of the ended episode
STALE) and N decisions to sim_node (odd: from a stranger for CURRENT; even: for a stale episode
under the trusted name). Prints the rates as JSON and exits.
"""

from __future__ import annotations

import json
import sys
import time

import rclpy
from rclpy.node import Node

from navq_msgs.msg import Decision, Observation
from std_msgs.msg import Header

from navq_ros import qos, topics


def main() -> None:
    stale, n = sys.argv[1], int(sys.argv[2])
    rclpy.init()
    node = Node("flooder")
    obs_pub = node.create_publisher(Observation, topics.OBSERVATION, qos.STEP)
    dec_pub = node.create_publisher(Decision, topics.DECISION, qos.STEP)
    end = time.monotonic() + 60
    while (obs_pub.get_subscription_count() < 3 or dec_pub.get_subscription_count() < 2) and time.monotonic() < end:
        time.sleep(0.05)
    print("ready", flush=True)
    current = sys.stdin.readline().strip()
    rates = {}
    t0 = time.perf_counter()
    for i in range(n):
        obs_pub.publish(Observation(header=Header(frame_id="map"), episode_id=current if i % 2 else stale, step=i, node_id="v0",
                                    num_views=1 if i % 2 else 36, dim=384))
    rates["observation_per_s"] = n / (time.perf_counter() - t0)
    t0 = time.perf_counter()
    for i in range(n):
        dec_pub.publish(Decision(episode_id=current if i % 2 else "stale#1", step=i, source="/stranger" if i % 2 else "/agent_node"))
    rates["decision_per_s"] = n / (time.perf_counter() - t0)
    print(json.dumps(rates), flush=True)
    time.sleep(1.0)  # let the last samples go out
    node.destroy_node()
    rclpy.try_shutdown()


if __name__ == "__main__":
    main()
