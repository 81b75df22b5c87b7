"""``navq bench flood``: does a running system keep serving its episode under a flood?

The flood (issue #33): messages that are not the episode's, as fast as one process sends them,
on the topics the nodes read. Half are observations for agent_node and qmodel_node (odd:
malformed ones naming the running episode, one view where the space has 36; even: of an
ended, stale episode), half decisions for sim_node (odd: from a stranger for the running
episode; even: for the stale episode under the agent's name). A node must reject each, keep
its memory flat and answer the real episode in time.

The benchmark brings sim_node, qmodel_node and agent_node up (as ``navq bench ros`` does, its
driver reading neither observations nor decisions: the flood reaches the system's nodes only,
not the harness) and a flooder process beside them, then runs each episode twice, alone and under a flood of
``messages`` observations and ``messages`` decisions, one right after the other so both
sample the same machine. It reports sim_node's median observation -> decision round trip
alone and under the flood (``lone_ms``, ``flood_ms``, ``flood_ratio``; the target is at most
``FLOOD_RATIO_TARGET``), the per-step paired difference, whether the flooded episodes walked
as the lone ones, the flooder's send rates, each node's RSS before and after and its rejected
messages (from /diagnostics).

The flooder is this module's ``main`` (a process of its own: in the driver's it would slow the
driver, not the nodes)::

    python -m navq_ros.flood serve N [OBS_READERS DEC_READERS]   # stdin: "CURRENT STALE" per flood
    python -m navq_ros.flood burst N [TOPIC]                      # stdin: a line; one real decision, then N foreign ones
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

FLOOD_MESSAGES = 10_000  # per kind and flood (the number)
FLOOD_RATIO_TARGET = 2.0  # decisions under the flood: at most this times the lone median
DEFAULT_EPISODES = 3  # timed pairs (alone, flooded), after one warm-up pair
READY_S = 60.0  # the flooder waits this long for the nodes' subscriptions
RESEND_S = 5.0  # a flooder stays up this long after a burst: a full reader's refused samples are sent again
DRAIN_S = 120.0  # the nodes must have worked off a flood within this (a flood of 10,000 takes them ~2 s here)
STRANGER = "/stranger"  # the flood's decisions for the running episode come from this node name
REAL = "/real"  # burst: the one decision that is not foreign


# ----------------------------------------------------------------------------- the flooder
def flood(obs_pub, dec_pub, current: str, stale: str, n: int) -> dict[str, float]:
    """``n`` observations then ``n`` decisions as fast as this process sends them; their rates."""
    from navq_msgs.msg import Decision, Observation
    from std_msgs.msg import Header

    rates = {}
    t0 = time.perf_counter()
    for i in range(n):
        obs_pub.publish(Observation(header=Header(frame_id="map"), episode_id=current if i % 2 else stale, step=i, node_id="v0",
                                    num_views=1 if i % 2 else 36, dim=384))
    rates["observation_per_s"] = n / (time.perf_counter() - t0)
    t0 = time.perf_counter()
    for i in range(n):
        dec_pub.publish(Decision(episode_id=current if i % 2 else stale, step=i, source=STRANGER if i % 2 else "/agent_node"))
    rates["decision_per_s"] = n / (time.perf_counter() - t0)
    return rates


def _wait_matched(pubs_and_counts, timeout: float) -> bool:
    """Whether every publisher has its ``k`` matched readers within ``timeout``."""
    end = time.monotonic() + timeout
    while any(pub.get_subscription_count() < k for pub, k in pubs_and_counts):
        if time.monotonic() > end:
            return False
        time.sleep(0.05)
    return True


def serve(n: int, observation_readers: int, decision_readers: int) -> None:
    """Print ``ready`` once the readers are matched; then per stdin line ``CURRENT STALE`` one
    flood, answered by its rates as one JSON line; leave at end of input."""
    from rclpy.node import Node

    from navq_msgs.msg import Decision, Observation

    from navq_ros import qos, topics

    node = Node("flooder")
    obs_pub = node.create_publisher(Observation, topics.OBSERVATION, qos.STEP)
    dec_pub = node.create_publisher(Decision, topics.DECISION, qos.STEP)
    if not _wait_matched(((obs_pub, observation_readers), (dec_pub, decision_readers)), READY_S):
        print(f"unmatched: {obs_pub.get_subscription_count()} of {observation_readers} observation readers, "
              f"{dec_pub.get_subscription_count()} of {decision_readers} decision readers after {READY_S:g} s", flush=True)
        return
    print("ready", flush=True)
    for line in sys.stdin:
        words = line.split()
        if len(words) != 2:
            print(f"expected 'CURRENT STALE', got {line.strip()!r}", file=sys.stderr, flush=True)
            continue
        print(json.dumps(flood(obs_pub, dec_pub, words[0], words[1], n)), flush=True)
    node.destroy_node()


def burst(n: int, topic: str = "") -> None:
    """Prints ``matched`` once a reader of ``topic`` (default: decision) is matched; on a line of
    stdin, one real decision (source REAL), then ``n`` foreign ones, as fast as they go; prints
    ``sent``. (The writer can see the reader before the reader has matched the writer: the reader
    says when it has.)"""
    from rclpy.node import Node

    from navq_msgs.msg import Decision

    from navq_ros import qos, topics

    node = Node("burst")
    dec_pub = node.create_publisher(Decision, topic or topics.DECISION, qos.STEP)
    if not _wait_matched(((dec_pub, 1),), READY_S):
        print(f"unmatched: no reader of {dec_pub.topic_name} after {READY_S:g} s", flush=True)
        return
    print("matched", flush=True)
    sys.stdin.readline()
    dec_pub.publish(Decision(episode_id="real", step=0, source=REAL))
    for i in range(n):
        dec_pub.publish(Decision(episode_id="foreign", step=i, source=STRANGER))
    print("sent", flush=True)
    time.sleep(RESEND_S)
    node.destroy_node()


def main(argv: list[str] | None = None) -> int:
    import rclpy

    args = list(sys.argv[1:] if argv is None else argv)
    serve_ok = len(args) in (2, 4) and all(a.isdigit() for a in args[1:])
    burst_ok = len(args) in (2, 3) and args[1].isdigit()
    if not args or not ((args[0] == "serve" and serve_ok) or (args[0] == "burst" and burst_ok)):
        print("usage:" + __doc__.rsplit("::", 1)[1].rstrip(), file=sys.stderr)
        return 2
    rclpy.init()
    try:
        if args[0] == "serve":
            readers = [int(a) for a in args[2:4]] or [2, 2]  # agent + Q-model; sim_node + a driver
            serve(int(args[1]), *readers)
        else:
            burst(int(args[1]), args[2] if len(args) > 2 else "")
    finally:
        rclpy.try_shutdown()
    return 0


class Flooder:
    """The flooder process (``serve``) in the environment of this one (its ROS domain)."""

    def __init__(self, n: int, observation_readers: int, decision_readers: int) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "navq_ros.flood", "serve", str(n), str(observation_readers),
                                      str(decision_readers)], env=dict(os.environ), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     text=True)

    def ready(self) -> None:
        """Raises RuntimeError where the flooder's readers did not all match (it says which)."""
        line = self.proc.stdout.readline().strip()
        if line != "ready":
            raise RuntimeError(f"the flooder did not start: {line or 'no answer'} (exit {self.proc.poll()})")

    def start(self, current: str, stale: str) -> None:
        """Flood now (returns at once: the flood runs while the caller spins)."""
        self.proc.stdin.write(f"{current} {stale}\n")
        self.proc.stdin.flush()

    def rates(self) -> dict[str, float]:
        """The last flood's send rates (waits for it to end)."""
        return json.loads(self.proc.stdout.readline())

    def close(self) -> None:
        """End of input: the flooder leaves (killed after 10 s); both pipes closed."""
        try:
            self.proc.stdin.close()
        except OSError:  # it has gone already (a broken pipe)
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.proc.stdout.close()


# ----------------------------------------------------------------------------- the benchmark
@dataclass(frozen=True)
class FloodPair:
    """One episode alone and then under a flood."""

    lone_ms: list[float]  # sim_node's round trip per step
    flood_ms: list[float]
    same: bool  # the flooded run walked the lone run's viewpoints
    outcome: str  # the flooded run's (a timeout is a failure to serve)
    rates: dict[str, float]


def _worked_off(driver, timeout_s: float = DRAIN_S) -> None:
    """Wait until the nodes have worked off a flood: their rejection counts (/diagnostics) stand
    still over a diagnostics period (the flooder has long finished sending by then)."""
    last = driver.rejected_counts()
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        now = driver.rejected_counts()
        if now == last:
            return
        last = now
    raise TimeoutError(f"the nodes were still rejecting the flood after {timeout_s:g} s: {last}")


def bench_flood(checkpoint: Path | None = None, episodes: int = DEFAULT_EPISODES, messages: int = FLOOD_MESSAGES,
                params: Path | None = None, reverie_dir: Path | None = None) -> dict:
    """The flood benchmark (see the module docstring)."""
    from navq_core.errors import NavqInputError
    from navq_ros.bench import RANDOM_LABEL, bench_checkpoint, episode_source, rounded_median, rounded_p90, system
    from navq_ros.demo import needs_q_model
    from navq_ros.launcher import checkpoint_observations
    from navq_ros.soak import rss_bytes

    if episodes < 1:
        raise NavqInputError(f"must be >= 1, got {episodes}", "--ros-episodes")
    if messages < 1:
        raise NavqInputError(f"must be >= 1, got {messages}", "--flood-messages")
    total = episodes + 1  # the first pair is a warm-up
    pairs: list[FloodPair] = []
    with tempfile.TemporaryDirectory(prefix="navq-bench-flood-") as tmp:
        ckpt, label = bench_checkpoint(checkpoint, Path(tmp))
        observations = checkpoint_observations(ckpt)[1]
        source, source_args = episode_source(total, reverie_dir, observations)
        with_q = needs_q_model(ckpt)
        nodes = ("sim_node", "qmodel_node", "agent_node") if with_q else ("sim_node", "agent_node")
        with system(ckpt, source_args, with_q, params, Path(tmp), watch_decisions=False) as (driver, bringup):
            flooder = Flooder(messages, observation_readers=len(nodes) - 1, decision_readers=1)  # sim_node
            try:
                flooder.ready()
                rss0: dict[str, int] = {}
                for k in range(total):
                    lone = driver.run_episode(index=k, timeout=120.0, check=bringup.check)
                    driver.forget(lone.episode_id)  # its stale messages in the flood are no longer this driver's
                    if k == 1:  # after the warm-up pair: the nodes' working size
                        rss0 = {n: rss_bytes(bringup.children[n].proc.pid) for n in nodes}
                    start = driver.start_episode(index=k, timeout=120.0, check=bringup.check)
                    flooder.start(start.episode_id, lone.episode_id)
                    trace = driver.trace(start.episode_id)
                    if not driver.spin_until(lambda: trace.result is not None, 180.0, bringup.check):
                        raise TimeoutError(f"flooded episode {start.episode_id} did not end within 180 s")
                    rates = flooder.rates()
                    _worked_off(driver)  # the next lone run must not run in this flood's tail
                    pairs.append(FloodPair(list(lone.result.round_trip_ms), list(trace.result.round_trip_ms),
                                           tuple(trace.result.trajectory) == tuple(lone.result.trajectory), trace.result.outcome, rates))
                    driver.forget(start.episode_id)
                rss1 = {n: rss_bytes(bringup.children[n].proc.pid) for n in nodes}
                rejected = driver.rejected_counts()
            finally:
                flooder.close()
    timed = pairs[1:]
    lone = [ms for p in timed for ms in p.lone_ms]
    flooded = [ms for p in timed for ms in p.flood_ms]
    paired = [f - a for p in timed if p.same for a, f in zip(p.lone_ms, p.flood_ms)]
    lone_ms, flood_ms = rounded_median(lone), rounded_median(flooded)
    ratio = round(flood_ms / lone_ms, 3) if lone and flooded else None
    return {
        "checkpoint": label or RANDOM_LABEL,
        "scenes": source.name,
        "episodes": episodes,
        "messages_per_flood": {"observation": messages, "decision": messages},
        "observation_per_s": rounded_median([p.rates["observation_per_s"] for p in timed]),  # the flooder's send rate
        "decision_per_s": rounded_median([p.rates["decision_per_s"] for p in timed]),
        "steps": len(flooded),
        "lone_ms": lone_ms,
        "flood_ms": flood_ms,
        "flood_ratio": ratio,
        "target_ratio": FLOOD_RATIO_TARGET,
        "within_target": ratio is not None and ratio <= FLOOD_RATIO_TARGET,
        "paired_ms": rounded_median(paired),  # median over steps of (flooded - alone) for the same step
        "lone_p90_ms": rounded_p90(lone),
        "flood_p90_ms": rounded_p90(flooded),
        "same_trajectories": all(p.same for p in timed),  # of the timed pairs, as every number here
        "outcomes": [p.outcome for p in timed],  # the flooded runs'
        "warmup_outcome": pairs[0].outcome,
        "rss_mb": {n: [round(rss0[n] / 2**20, 1), round(rss1[n] / 2**20, 1)] for n in rss0},  # after the warm-up, at the end
        "rejected_messages": rejected,
    }


if __name__ == "__main__":
    sys.exit(main())


__all__ = ["FLOOD_MESSAGES", "FLOOD_RATIO_TARGET", "Flooder", "bench_flood", "burst", "flood", "main", "serve"]
