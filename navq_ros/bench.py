"""``navq bench ros``: observation -> decision latency through the three ROS processes vs in process.

ROS: sim_node times each step from publishing the observation to receiving its decision
(``EpisodeResult.round_trip_ms``, its own clock, where the loop closes): one step through
observation -> qmodel_node -> q_features -> agent_node -> decision, serialization and DDS
included (agent_node runs its history branch while qmodel_node computes). The driver node in
this process, a fourth reader of the decisions, sees them a little later (``observer_ms``,
from sim_node's stamp). In process: the same episodes through run_batch (the in-process
evaluator, batch 1, one thread), a step timed as its Q-model predict plus its
NavQAgent.observe and act (step 0 also encoding the instruction), each episode right after it went
through the systems (they idle meanwhile), so both sample the same machine. The first episode
is a warm-up and not counted. Reports medians (``ros_ms``, ``inprocess_ms``,
``overhead_ms``), the median of the per-step differences (``paired_overhead_ms``: each ROS
step minus the same step in process) and whether both runs walked the same trajectories;
and the history-only agent (``baseline.pt`` beside the checkpoint) through sim_node +
agent_node: ``baseline_ros_ms`` and ``ros_ratio``, what the future branch costs a decision
in the ROS system. qmodel_node runs FE beside the Q-model (its ``future_beside``, the
default: ``fe_beside_steps`` counts the decisions fused from its FE outputs); a third system with
``future_beside`` false, FE in agent_node, gives ``fe_here_ros_ms`` and ``ros_ratio_fe_here``
(the placement before FE beside existed).

Side by side: the three systems are up at once, each in its own namespace of the benchmark's
domain (``/navq``, ``/history_only``, ``/fe_here``), and episode k goes through each in turn, the
order rotating with k. This machine's speed drifts ~30 % over tens of seconds; three runs one
after the other compared those levels, not the agents."""

from __future__ import annotations

import logging
import math
import statistics
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from navq_core.agent.batch_runner import EpisodeSpec, RolloutMode, run_batch
from navq_core.agent.inputs import encode_instruction
from navq_core.agent.navq_agent import NavQAgent
from navq_core.agent.qsource import ModelQSource
from navq_core.bench import TimedAgent, TimedQSource
from navq_core.checkpoints import load_agent, save_agent
from navq_core.constants import REVERIE_MAX_STEPS
from navq_core.encoders import default_cache_dir, make_text_encoder
from navq_core.encoders.hashing import HashTextEncoder
from navq_core.errors import NavqInputError
from navq_core.models.navq import NavQConfig, NavQModel
from navq_core.models.qmodel import QModel, QModelConfig
from navq_core.observations import BBOX
from navq_core.sim.scenes import EpisodeSource, reverie_source, synthetic_source
from navq_core.paths import resolve

log = logging.getLogger(__name__)

DEFAULT_EPISODES = 6  # plus one warm-up episode
BENCH_Q_DEADLINE_MS = 60_000.0  # never decide history-only in the benchmark: time the full NavQ step
STARTUP_TIMEOUT_S = 180.0
REVERIE_BENCH_SPLIT = "val_seen"  # the REVERIE split a user's clone and ../shared both have, on the train scans
# A node sleeps between its messages, and a step that starts from sleep runs slower than one
# right after the last (caches, CPU given away): on a busy machine that alone costs several ms.
# The in-process run is repeated with this much sleep before each step to show that share.
IDLE_S = 0.01


RANDOM_LABEL = "random-init (hash encoder)"  # a benchmark's "checkpoint" where no agent is installed


def random_checkpoint(path: Path, future: bool = True) -> Path:
    """A random-init agent of the default (CPU) size (with its Q-model), hash-encoder features."""
    torch.manual_seed(0)
    encoder = HashTextEncoder()
    if not future:
        return save_agent(path, NavQModel(NavQConfig(future=False)), encoder="hash", observation_space=f"text:{encoder.name}", q_source="none")
    return save_agent(path, NavQModel(NavQConfig()), encoder="hash", observation_space=f"text:{encoder.name}",
                      q_source="model", qmodel=QModel(QModelConfig()))


def rounded_median(xs: list[float]) -> float:
    return round(statistics.median(xs), 3) if xs else math.nan


def rounded_p90(xs: list[float]) -> float:
    return round(float(np.percentile(xs, 90)), 3) if xs else math.nan


@dataclass(frozen=True)
class Arm:
    """One system a benchmark times: an agent, with qmodel_node or not, in its own namespace."""

    ckpt: Path
    with_q: bool
    namespace: str = ""  # "" = the root (a lone system)
    qmodel: dict | None = None  # qmodel_node parameter overrides

    @property
    def nodes(self) -> list[str]:
        return ["sim_node", "qmodel_node", "agent_node"] if self.with_q else ["sim_node", "agent_node"]


@contextmanager
def systems(arms: Sequence[Arm], source_args: dict, params: Path | None, tmp: Path,
            watch_decisions: bool = True) -> Iterator[list[tuple]]:
    """Each arm's sim_node, agent_node (and qmodel_node) up at once, in its namespace, with a
    driver that sees no observations (a fourth reader would skew the timing): yields one
    ``(driver, bringup)`` per arm; ``watch_decisions=False``: nor decisions (a driver then has
    each episode's result only)."""
    from navq_ros.driver import EpisodeDriver, ros_session
    from navq_core.process import Bringup
    from navq_ros.launcher import launch_specs

    with ros_session() as own, ExitStack() as stack:  # the bring-ups stop before the session ends
        up = []
        for i, arm in enumerate(arms):
            overrides = {"sim_node": {**source_args, "min_listeners": len(arm.nodes) - 1},  # agent (+ Q-model); the driver skips them
                         "agent_node": {"q_deadline_ms": BENCH_Q_DEADLINE_MS}, "qmodel_node": dict(arm.qmodel or {})}
            specs = launch_specs(params, str(arm.ckpt), arm.nodes, tmp / f"arm{i}", overrides, namespace=arm.namespace)
            bringup = stack.enter_context(Bringup(specs, sink=None))
            where = {"namespace": f"/{arm.namespace}"} if arm.namespace else {}
            up.append((own(EpisodeDriver("navq_bench_driver", watch_observations=False, watch_decisions=watch_decisions, **where)),
                       bringup))
        for arm, (driver, bringup) in zip(arms, up):
            driver.wait_ready(arm.with_q, STARTUP_TIMEOUT_S, bringup.check)
        yield up


@contextmanager
def system(ckpt: Path, source_args: dict, with_q: bool, params: Path | None, tmp: Path,
           qmodel: dict | None = None, watch_decisions: bool = True) -> Iterator[tuple]:
    """One system at the root (:func:`systems` with one arm): yields ``(driver, bringup)``."""
    with systems([Arm(ckpt, with_q, qmodel=qmodel)], source_args, params, tmp, watch_decisions) as up:
        yield up[0]


def ros_runs(arms: Sequence[Arm], source_args: dict, episodes: int, params: Path | None, tmp: Path,
             between: Callable[[int], None] | None = None) -> list[list]:
    """The episodes through every arm, side by side: all arms up at once, episode k through each
    in turn (the order rotating with k, so no arm always follows another), then ``between(k)``
    with the nodes up and idle. Returns each arm's traces."""
    traces: list[list] = [[] for _ in arms]
    with systems(arms, source_args, params, tmp) as up:
        for k in range(episodes):
            for j in [(i + k) % len(arms) for i in range(len(arms))]:
                driver, bringup = up[j]
                traces[j].append(driver.run_episode(index=k, timeout=120.0, check=bringup.check))
            if between is not None:
                between(k)
    return traces


def bench_checkpoint(checkpoint: Path | None, tmp: Path) -> tuple[Path, str | None]:
    """The agent a ROS benchmark times and how to name it in the JSON: ``checkpoint`` (as given),
    else the shipped one where installed, else a random-init one written to ``tmp`` (name None).

    Raises:
        NavqInputError: ``checkpoint`` is not a file.
    """
    from navq_ros.demo import resolve_checkpoint

    if checkpoint is None:
        try:
            checkpoint = resolve_checkpoint(None)  # the shipped agent, where it is installed
        except NavqInputError:
            return random_checkpoint(tmp / "random_navq.pt"), None
    ckpt = resolve(checkpoint)
    if not ckpt.is_file():
        raise NavqInputError("checkpoint file not found", ckpt)
    return ckpt, str(checkpoint)


@dataclass(frozen=True)
class InProcessEpisode:
    step_ms: list[float]  # per step: Q-model predict + NavQAgent observe + act (+ the instruction's encoding at step 0)
    q_ms: list[float]  # the Q-model's share of each step (empty for a history-only agent)
    trajectory: tuple[str, ...]


class InProcess:
    """The same episodes through run_batch (the in-process evaluator, batch 1, one thread).

    A step's time is its Q-model predict plus its NavQAgent observe and act (the argmax
    included); step 0 also counts encoding the instruction (tokens and text encoder), as
    agent_node does it when the instruction arrives just before the first observation.
    ``episode(k, idle_s)`` sleeps ``idle_s`` before each step (untimed), as a node sleeps
    between its messages.
    """

    def __init__(self, ckpt: Path, source: EpisodeSource) -> None:
        torch.set_num_threads(1)
        bundle = load_agent(ckpt)
        self.source = source
        self.encoder = make_text_encoder(bundle.encoder, cache_dir=default_cache_dir())
        self.agent = NavQAgent(bundle.model)
        self.q_source = TimedQSource(ModelQSource(bundle.qmodel)) if self.agent.uses_future else None
        self.max_len = bundle.model.config.max_text_len

    def episode(self, k: int, idle_s: float = 0.0) -> InProcessEpisode:
        """Episode k, timed."""
        episode = self.source.episodes[k]
        t0 = time.perf_counter()
        instruction = encode_instruction(self.encoder, episode.instruction, self.max_len)
        text_ms = 1e3 * (time.perf_counter() - t0)
        spec = EpisodeSpec(self.source.scene(episode.scan), self.source.features(episode.scan, self.encoder), episode,
                           instruction.tokens, instruction.goal)
        agent = TimedAgent(self.agent, idle_s)
        if self.q_source is not None:
            self.q_source.seconds = []
        with torch.no_grad():
            run = run_batch(agent, [spec], self.q_source, self.encoder, RolloutMode.GREEDY, REVERIE_MAX_STEPS)[0][0]
        q_ms = [1e3 * s for s in self.q_source.seconds] if self.q_source is not None else []
        steps = [1e3 * s + (q_ms[j] if q_ms else 0.0) for j, s in enumerate(agent.step_s)]
        steps[0] += text_ms + 1e3 * agent.reset_s  # the instruction, encoded before step 0 (see the class docstring)
        return InProcessEpisode(steps, q_ms, tuple(run.trajectory))


def episode_source(total: int, reverie_dir: Path | None, observations: str, split: str = "val_unseen",
                   episodes_per_house: int = 2) -> tuple[EpisodeSource, dict]:
    """The benchmark's episodes and sim_node's parameters for the same ones: ``total`` synthetic
    unseen episodes, or, with ``reverie_dir``, a seeded ``total`` of REVERIE's val_seen episodes
    observed through ``observations`` (the checkpoint's: a sightline agent's longer view texts)."""
    if reverie_dir is None:
        if observations != BBOX:
            raise NavqInputError(f"this checkpoint was trained on {observations} observations of Matterport3D scans: "
                                 "give --reverie-dir (a REVERIE-layout folder)", "--reverie-dir")
        houses = math.ceil(total / episodes_per_house)
        source_args = {"scene_source": "synthetic", "synthetic.split": split, "synthetic.house_offset": 0,
                       "synthetic.num_houses": houses, "synthetic.episodes_per_house": episodes_per_house}
        return synthetic_source(split, 0, houses, episodes_per_house), source_args
    source_args = {"scene_source": "reverie", "reverie.data_dir": str(Path(reverie_dir).resolve()), "reverie.split": REVERIE_BENCH_SPLIT,
                   "reverie.max_episodes": total, "reverie.observations": observations}
    return reverie_source(reverie_dir, REVERIE_BENCH_SPLIT, max_episodes=total, observations=observations), source_args


def decision_field(traces: Sequence, name: str) -> list[float]:
    """One field of every Decision of the timed episodes (the first, a warm-up, left out)."""
    return [getattr(s.decision, name) for t in traces[1:] for s in t.steps if s.decision is not None]


def bench_ros(checkpoint: Path | None = None, episodes: int = DEFAULT_EPISODES, params: Path | None = None,
              split: str = "val_unseen", episodes_per_house: int = 2, reverie_dir: Path | None = None) -> dict:
    """The ROS-overhead benchmark (see the module docstring)."""
    from navq_ros.demo import needs_q_model
    from navq_ros.launcher import checkpoint_observations

    if episodes < 1:
        raise NavqInputError(f"must be >= 1, got {episodes}", "--ros-episodes")
    total = episodes + 1  # the first is a warm-up
    with tempfile.TemporaryDirectory(prefix="navq-bench-ros-") as tmp:
        ckpt, label = bench_checkpoint(checkpoint, Path(tmp))
        given = label is not None  # else a random-init one
        observations = checkpoint_observations(ckpt)[1]
        source, source_args = episode_source(total, reverie_dir, observations, split, episodes_per_house)
        with_q = needs_q_model(ckpt)
        # Interleaved: each ROS episode is followed by the same episode in process (the nodes idle
        # meanwhile), so both sample the same machine. This machine's speed drifts between two
        # levels ~30% apart over tens of seconds; two runs one after the other compare those levels.
        runner = InProcess(ckpt, source)
        times, walks, idle_times, q_times = [], [], [], []

        def in_process(k: int) -> None:
            run = runner.episode(k)
            times.append(run.step_ms)
            q_times.append(run.q_ms)
            walks.append(run.trajectory)
            idle_times.append(runner.episode(k, IDLE_S).step_ms)

        arms = [Arm(ckpt, with_q, "navq")]
        if with_q:
            # The history-only agent (sim_node + agent_node): NavQ's cost in ROS; and NavQ again with FE in
            # agent_node (qmodel_node sends Q-features only): what FE beside saves. All up at once, side by
            # side, so every ratio compares episodes seconds apart, not runs minutes apart.
            base = ckpt.with_name("baseline.pt") if given else random_checkpoint(Path(tmp) / "baseline.pt", future=False)
            if base.is_file():
                arms.append(Arm(base, False, "history_only"))
            arms.append(Arm(ckpt, True, "fe_here", qmodel={"future_beside": False}))
        traces, *others = ros_runs(arms, source_args, total, params, Path(tmp), in_process)
        by_name = {arm.namespace: t for arm, t in zip(arms[1:], others)}
        base_traces, here_traces = by_name.get("history_only", []), by_name.get("fe_here", [])
    ros = [ms for t in traces[1:] for ms in t.result.round_trip_ms]
    observer = [s.latency_ms for t in traces[1:] for s in t.steps if s.latency_ms is not None]
    inproc = [ms for ep in times[1:] for ms in ep]
    inproc_idle = [ms for ep in idle_times[1:] for ms in ep]
    agent_ms, q_wait = decision_field(traces, "inference_ms"), decision_field(traces, "q_wait_ms")
    base_agent_ms = decision_field(base_traces, "inference_ms")
    q_ms = [s.q_features.inference_ms for t in traces[1:] for s in t.steps if s.q_features is not None]
    same = [tuple(t.result.trajectory) for t in traces] == walks
    # Paired: each step's ROS latency minus the same step in process, seconds apart (robust to the drift).
    paired = [r - ms for t, w, ep in zip(traces[1:], walks[1:], times[1:]) if tuple(t.result.trajectory) == w
              for r, ms in zip(t.result.round_trip_ms, ep)]
    ros_ms, in_ms = rounded_median(ros), rounded_median(inproc)
    base_ros = rounded_median([ms for t in base_traces[1:] for ms in t.result.round_trip_ms]) if base_traces else None
    here_ros = rounded_median([ms for t in here_traces[1:] for ms in t.result.round_trip_ms]) if here_traces else None
    beside_steps = sum(bool(s.decision and s.decision.future_beside) for t in traces[1:] for s in t.steps)
    return {
        "checkpoint": label or RANDOM_LABEL,
        "episodes": episodes,
        "scenes": source.name,  # synthetic:val_unseen, or reverie:val_seen
        "observations": observations,
        "steps": len(ros),
        "ros_ms": ros_ms,
        "inprocess_ms": in_ms,
        "overhead_ms": round(ros_ms - in_ms, 3),
        "paired_overhead_ms": rounded_median(paired),  # median over steps of (ROS - in process) for the same step
        "ros_p90_ms": rounded_p90(ros),
        "observer_ms": rounded_median(observer),  # the same steps as the driver (a fourth process) received the decisions
        "inprocess_p90_ms": rounded_p90(inproc),
        "inprocess_after_idle_ms": rounded_median(inproc_idle),  # the same, each step after IDLE_S asleep (see IDLE_S)
        "agent_inference_ms": rounded_median(agent_ms),
        "q_wait_ms": rounded_median(q_wait),  # agent_node idle for the Q-features after its history branch (0: they came first)
        "q_wait_mean_ms": round(sum(q_wait) / len(q_wait), 3) if q_wait else None,
        "qmodel_inference_ms": rounded_median(q_ms),
        "inprocess_qmodel_ms": rounded_median([ms for ep in q_times[1:] for ms in ep]),  # in series there, beside GE + LE in ROS
        "same_trajectories": same,
        "side_by_side": [f"/{arm.namespace}" for arm in arms],  # the systems up at once, episode k through each in turn
        # the history-only agent (baseline.pt next to the checkpoint) through sim_node + agent_node
        "baseline_checkpoint": str(base) if base_traces else None,
        "baseline_ros_ms": base_ros,
        "baseline_agent_inference_ms": rounded_median(base_agent_ms) if base_agent_ms else None,
        "ros_ratio": round(ros_ms / base_ros, 3) if base_ros else None,
        "fe_beside_steps": beside_steps,  # decisions fused from qmodel_node's FE outputs (of "steps")
        # NavQ with FE in agent_node (qmodel_node's future_beside false)
        "fe_here_ros_ms": here_ros,
        "ros_ratio_fe_here": round(here_ros / base_ros, 3) if here_ros and base_ros else None,
        "fe_here_same_trajectories": [tuple(t.result.trajectory) for t in here_traces] == walks if here_traces else None,
    }


__all__ = ["RANDOM_LABEL", "Arm", "rounded_median", "rounded_p90", "InProcess", "InProcessEpisode", "bench_checkpoint", "bench_ros",
           "random_checkpoint", "ros_runs", "system", "systems"]
