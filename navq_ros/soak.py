"""``navq soak``: many episodes through sim_node, qmodel_node and agent_node, watching for leaks and losses.

Brings up the three processes (``navq demo``'s bring-up, no recording), runs N episodes
on synthetic houses of a split, cycling over them (``houses`` x ``episodes_per_house``
episodes, started by index ``k mod`` that), and checks that every accepted
``start_episode`` is answered by exactly one ``episode_result``: ``lost`` counts those
that are not, and the starts refused for as long as an episode may take. After every
episode it samples each node's resident memory (psutil, else ``/proc/<pid>/status``);
``rss_growth_pct`` compares the mean of the last 10% of the episodes after the warm-up
with the first 10%. The warm-up is two passes over the houses (at most half the episodes):
a node's memory grows while it first meets the scenes and fills its caches (sim_node keeps
the features of 8 scenes; it loads its text encoder's model only at the first text missing
from the embedding cache, ~0.9 GB more here), and that is not a leak.
"""

from __future__ import annotations

import json
import logging
import math
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

from navq_msgs.msg import EpisodeResult

from navq_core.errors import CommandInterrupted, NavqInputError
from navq_core.process import Bringup
from navq_core.synth import split_seeds
from navq_ros import qos, topics
from navq_ros.demo import EPISODE_TIMEOUT_S, STARTUP_TIMEOUT_S, _sink, agent_nodes, needs_q_model, resolve_checkpoint, synthetic_sim
from navq_ros.driver import LATE_S, EpisodeDriver, ros_session
from navq_ros.launcher import launch_specs

log = logging.getLogger(__name__)

MAX_HOUSES = 50  # sim_node generates its houses at start-up (~0.1 s each here); episodes cycle over them
CYCLES = 5  # by default the episodes pass over the houses this often (fewer houses for a short soak)
WARMUP_PASSES = 2  # default warm-up, at most half the episodes: sim_node's RSS levels off in the 2nd pass (8-scene feature cache)
WINDOW = 0.1  # the share of the episodes (after the warm-up) averaged at each end for rss_growth_pct


def rss_bytes(pid: int) -> int:
    """Resident set size of a process: psutil if installed, else VmRSS of /proc/<pid>/status."""
    try:
        import psutil
    except ImportError:
        psutil = None
    if psutil is not None:
        return int(psutil.Process(pid).memory_info().rss)
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024  # kB
    raise RuntimeError(f"no VmRSS for pid {pid}")


def growth_pct(samples: list[float], warmup: int) -> float | None:
    """Mean of the last WINDOW of ``samples[warmup:]`` vs the mean of its first WINDOW, in percent."""
    after = samples[warmup:]
    if len(after) < 2:
        return None
    w = max(1, math.ceil(WINDOW * len(after)))
    first, last = sum(after[:w]) / w, sum(after[-w:]) / w
    return round(100.0 * (last - first) / first, 2)


def run_soak(episodes: int, checkpoint: Path | None = None, split: str = "val_unseen", houses: int | None = None,
             episodes_per_house: int = 2, warmup: int | None = None, params: Path | None = None,
             metrics: Path | None = None, verbose: bool = False, tags: dict | None = None) -> dict:
    """Run the soak (see the module docstring); return the summary (``--metrics`` also gets the RSS samples).
    ``tags`` join the summary (the run's ROS domain: navq_ros.isolation)."""
    from tqdm import tqdm

    if episodes < 1:
        raise NavqInputError(f"must be >= 1, got {episodes}", "--episodes")
    available = len(split_seeds(split))
    if houses is None:
        houses = max(1, min(math.ceil(episodes / (episodes_per_house * CYCLES)), MAX_HOUSES, available))
    if not 1 <= houses <= available:
        raise NavqInputError(f"split {split!r} has {available} houses, got {houses}", "--houses")
    cycle = houses * episodes_per_house
    if warmup is None:  # every text encoded once, every lazily loaded model loaded, the caches full
        warmup = min(WARMUP_PASSES * cycle, episodes // 2)
    if not 0 <= warmup < episodes:
        raise NavqInputError(f"must be in [0, {episodes - 1}], got {warmup}", "--warmup")
    ckpt = resolve_checkpoint(checkpoint)
    with_q = needs_q_model(ckpt)
    nodes = agent_nodes(with_q)
    sim = synthetic_sim(split, houses, episodes_per_house, len(nodes) - 1)  # agent (+ Q-model); the driver skips the observations
    started: list[str] = []  # episode ids of the accepted starts
    results: Counter[str] = Counter()  # episode_result messages per episode id
    outcomes: Counter[str] = Counter()
    refused = 0  # start_episode calls refused for EPISODE_TIMEOUT_S
    timeouts = 0  # accepted starts with no result within EPISODE_TIMEOUT_S (lost, unless one comes later)
    rss: dict[str, list[float]] = {name: [] for name in nodes}  # MB after each episode
    done, t0, elapsed, interrupted = 0, None, 0.0, False
    with tempfile.TemporaryDirectory(prefix="navq-soak-") as tmp:
        specs = launch_specs(params, str(ckpt), nodes, Path(tmp), {"sim_node": sim})
        with ros_session() as own:
            try:
                with Bringup(specs, sink=_sink(verbose)) as bringup:
                    check = bringup.check
                    driver = own(EpisodeDriver("navq_soak_driver", watch_observations=False))
                    driver.create_subscription(EpisodeResult, topics.EPISODE_RESULT, lambda m: results.update([m.episode_id]), qos.STEP)
                    print(f"navq soak: starting {', '.join(nodes)} ({ckpt}), {episodes} episodes on {houses} {split} houses ...",
                          file=sys.stderr, flush=True)
                    driver.wait_ready(with_q, STARTUP_TIMEOUT_S, check)
                    t0 = time.monotonic()
                    bar = tqdm(range(episodes), desc="soak", unit="ep", file=sys.stderr)
                    for k in bar:
                        try:
                            response = driver.start_episode(index=k % cycle, timeout=EPISODE_TIMEOUT_S, check=check)
                        except TimeoutError as err:  # refused all along: a start without a result
                            refused += 1
                            log.error("episode %d: %s", k, err)
                        else:
                            started.append(response.episode_id)
                            trace = driver.trace(response.episode_id)
                            if driver.spin_until(lambda: trace.result is not None, EPISODE_TIMEOUT_S, check):
                                outcomes[trace.result.outcome] += 1
                                driver.spin_until(lambda: results[response.episode_id] > 0, LATE_S)  # the counter's copy of it
                            else:
                                timeouts += 1
                                log.error("episode %d (%s) did not end within %g s", k, response.episode_id, EPISODE_TIMEOUT_S)
                            driver.forget(response.episode_id)  # a thousand traces would grow this process, not the nodes
                        for name in nodes:
                            rss[name].append(rss_bytes(bringup.children[name].proc.pid) / 2**20)
                        done = k + 1
                        lost = refused + sum(results[e] != 1 for e in started)
                        bar.set_postfix({n.removesuffix("_node"): f"{v[-1]:.0f}MB" for n, v in rss.items()} | {"lost": lost})
                    elapsed = time.monotonic() - t0
                    driver.spin_for(LATE_S)  # a duplicate result would come now
            except KeyboardInterrupt:  # Ctrl-C: the episodes that ended are still reported
                interrupted = True
                elapsed = time.monotonic() - t0 if t0 is not None else 0.0
            # The nodes have stopped: report before the session's teardown (see ros_session).
            lost = refused + sum(1 for eid in started if results[eid] != 1)
            ours = set(started)
            summary: dict = {
                "command": "soak", "checkpoint": str(ckpt), "split": split, "houses": houses, "episodes": done, "warmup": warmup,
                "lost": lost, "refused": refused, "timeouts": timeouts,
                "unexpected_results": sum(n for eid, n in results.items() if eid not in ours),  # ids this soak never started
                "outcomes": dict(sorted(outcomes.items())),
                "rss_growth_pct": {name: growth_pct(v, warmup) for name, v in rss.items()},
                "rss_mb": {name: round(v[-1], 1) if v else None for name, v in rss.items()},
                "episodes_per_min": round(60.0 * done / elapsed, 2) if elapsed > 0 else None,
                **(tags or {}),
            }
            if metrics is not None:
                metrics.parent.mkdir(parents=True, exist_ok=True)
                metrics.write_text(json.dumps({**summary, "rss_samples_mb": {n: [round(x, 2) for x in v] for n, v in rss.items()}}, indent=1))
            if interrupted:
                print(f"interrupted after {done} of {episodes} episodes", file=sys.stderr, flush=True)
                raise CommandInterrupted(summary)  # ros_session leaves as after Ctrl-C; navq prints it and exits 130
    return summary


__all__ = ["growth_pct", "rss_bytes", "run_soak"]
