"""``navq demo``: the trained agent on synthetic unseen houses, through the three ROS nodes.

Brings up sim_node, qmodel_node and agent_node as separate processes (navq launch's
bring-up), runs N episodes from a driver node in this process through the
``start_episode`` service, prints the metrics table (the REVERIE scorer's), and writes
the metrics JSON and a Rerun recording of every step (``rerun demo.rrd`` shows it).

Ctrl-C stops the run: the nodes shut down, the episodes that ended are reported, recorded
and written to the metrics JSON as usual, and then the command exits 130.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import re
import tempfile
from pathlib import Path

from navq_core.episode import NORMAL_OUTCOMES
from navq_core.errors import CommandInterrupted, NavqInputError
from navq_core.graph.navgraph import NavGraph
from navq_core.types import Episode
from navq_core.eval.metrics import EpisodeResult as ScoredEpisode
from navq_core.eval.metrics import format_metrics, score_episode, summarize
from navq_core.process import Bringup
from navq_core.sim.scenes import EpisodeSource, synthetic_source
from navq_core.paths import resolve
from navq_ros.driver import EpisodeDriver, EpisodeTrace, ros_session
from navq_ros.launcher import launch_specs

log = logging.getLogger(__name__)

DEFAULT_CHECKPOINT = "package://navq_ros/checkpoints/synthetic/navq.pt"  # the shipped agent (navq_ros.share)
TRAIN_HINT = ("train one first (README, 'Training and evaluation'): `navq train qmodel --config config/qmodel_small.yaml`, "
              "then `navq train agent --config config/agent_synthetic.yaml --set qmodel=<its best.pt>`, and copy the agent's "
              "best.pt to checkpoints/synthetic/navq.pt (make installs it); or pass --checkpoint PATH")
STARTUP_TIMEOUT_S = 180.0  # three processes importing torch and loading encoders on 2 busy cores
EPISODE_TIMEOUT_S = 120.0
_NOTEWORTHY = re.compile(r"\[(WARN|ERROR|FATAL)\]|Traceback|Error")


def resolve_checkpoint(checkpoint: Path | None) -> Path:
    """--checkpoint (relative to the cwd), else the shipped agent; a clear error when it is not there."""
    try:
        path = resolve(checkpoint if checkpoint is not None else DEFAULT_CHECKPOINT)
    except NavqInputError as err:
        raise NavqInputError(f"no trained agent ({err}); {TRAIN_HINT}") from None
    if not path.is_file():
        raise NavqInputError(f"no checkpoint at {path}; {TRAIN_HINT}")
    return path


def needs_q_model(checkpoint: Path) -> bool:
    """Whether the agent takes Q-features from an embedded Q-model (then qmodel_node runs)."""
    from navq_core.checkpoints import AGENT_KIND, load_checkpoint

    ckpt = load_checkpoint(checkpoint, AGENT_KIND)
    future = bool(ckpt.config.get("future") or ckpt.config.get("q_into_ge"))
    return future and (ckpt.extra or {}).get("q_source") == "model"


def agent_nodes(with_q: bool) -> list[str]:
    """The bring-up of a synthetic run: sim_node, the agent, and qmodel_node when the agent needs it."""
    return ["sim_node", "qmodel_node", "agent_node"] if with_q else ["sim_node", "agent_node"]


def synthetic_sim(split: str, houses: int, episodes_per_house: int, min_listeners: int) -> dict[str, object]:
    """sim_node's overrides for the first ``houses`` houses of a synthetic split."""
    return {"scene_source": "synthetic", "synthetic.split": split, "synthetic.house_offset": 0, "synthetic.num_houses": houses,
            "synthetic.episodes_per_house": episodes_per_house, "min_listeners": min_listeners}


def score_trace(trace: EpisodeTrace, episode: Episode, graph: NavGraph) -> ScoredEpisode:
    """The REVERIE scorer's result of a traced run of ``episode`` (a rejected / timed-out one fails)."""
    r = trace.result
    result = score_episode(episode, graph, list(r.trajectory), r.pred_object_id or None)
    if r.outcome not in NORMAL_OUTCOMES:
        result = dataclasses.replace(result, success=False, spl=0.0, rgs=False, rgspl=0.0)
    return result


def scored(trace: EpisodeTrace, source: EpisodeSource) -> ScoredEpisode:
    """:func:`score_trace` of a traced sim_node episode (its index into ``source``)."""
    episode = source.episodes[trace.index]
    return score_trace(trace, episode, source.graph(episode.scan))


def record(recorder, k: int, trace: EpisodeTrace, source: EpisodeSource) -> None:
    """Log one traced episode to an EpisodeRecorder (navq_core.viz)."""
    from navq_core.viz import CandidateScore, EpisodeInfo, EpisodeSummary, FusionWeights, StepInfo
    from navq_ros.conversions import candidate_scores

    episode = source.episodes[trace.index]
    graph = source.graph(episode.scan)
    recorder.begin_episode(EpisodeInfo.from_episode(k, episode, graph))
    walked = list(trace.result.trajectory)
    pos, moved = 0, False
    for st in trace.steps:
        d = st.decision
        if d is None:
            continue
        start = pos + 1 if moved else pos  # a move back to a node seen before must not match its old visit
        hit = next((i for i in range(start, len(walked)) if walked[i] == st.node_id), None)
        pos = hit if hit is not None else pos
        prefix = walked[: pos + 1] if walked[pos] == st.node_id else [*walked[: pos + 1], st.node_id]
        visited = set(prefix)
        # The action space: every map node the fused scores allow (neighbours and farther frontier nodes).
        allowed = [s for s, f in zip(d.slot_ids[1:], d.fused_scores[1:]) if math.isfinite(f)]
        scores = [CandidateScore(c, fused, ge, le, fe) for c, fused, ge, le, fe in candidate_scores(d, allowed)]
        recorder.log_step(StepInfo(
            step=st.step, node_id=st.node_id, trajectory=prefix, visited=visited,
            frontier={s for s in d.slot_ids[1:] if s not in visited}, candidates=scores,
            chosen=None if d.stop else d.waypoint_id, grounded_obj_id=d.object_id or None,
            fusion_weights=FusionWeights(*(float(w) for w in d.fusion_weights)), history_only=d.history_only,
            ros_time_ns=st.obs_stamp_ns))
        moved = not d.stop and d.waypoint_id != st.node_id
    r = trace.result
    recorder.end_episode(EpisodeSummary(success=r.success, spl=r.spl, rgs=r.rgs,
                                        trajectory_length=0.0 if math.isnan(r.tl) else r.tl, stopped=r.stopped))


def _sink(verbose: bool):
    def sink(name: str, line: str) -> None:
        if verbose or _NOTEWORTHY.search(line):
            print(f"[{name}] {line}", flush=True)
    return sink


def run_demo(episodes: int, checkpoint: Path | None = None, rrd: Path | None = None, metrics: Path | None = None,
             params: Path | None = None, split: str = "val_unseen", episodes_per_house: int = 2, verbose: bool = False,
             tags: dict | None = None) -> dict:
    """Bring up the nodes, run ``episodes`` episodes, print and return the metrics summary (``tags`` join it: the
    run's ROS domain, navq_ros.isolation)."""
    if episodes < 1:
        raise NavqInputError(f"must be >= 1, got {episodes}", "--episodes")
    ckpt = resolve_checkpoint(checkpoint)
    with_q = needs_q_model(ckpt)
    houses = math.ceil(episodes / episodes_per_house)
    source = synthetic_source(split, 0, houses, episodes_per_house)  # the sim's episodes, for scoring and the recording
    nodes = agent_nodes(with_q)
    sim = synthetic_sim(split, houses, episodes_per_house, len(nodes))  # the agent, the Q-model and this driver get every observation
    traces: list[EpisodeTrace] = []
    rejected: dict[str, int] | None = None  # per node, from /diagnostics (None: interrupted before the count)
    interrupted = False
    with tempfile.TemporaryDirectory(prefix="navq-demo-") as tmp:
        specs = launch_specs(params, str(ckpt), nodes, Path(tmp), {"sim_node": sim})
        with ros_session() as own:
            try:
                with Bringup(specs, sink=_sink(verbose)) as bringup:
                    check = bringup.check
                    driver = own(EpisodeDriver("navq_demo_driver"))
                    print(f"navq demo: starting {', '.join(nodes)} ({ckpt}) ...", flush=True)
                    driver.wait_ready(with_q, STARTUP_TIMEOUT_S, check)
                    for k in range(episodes):
                        trace = driver.run_episode(index=k, timeout=EPISODE_TIMEOUT_S, check=check)
                        r = trace.result
                        hist = trace.history_only_steps
                        print(f"episode {k + 1}/{episodes} {r.instr_id}: {r.outcome}, success {int(r.success)}, "
                              f"SPL {r.spl:.2f}, {len(r.trajectory)} viewpoints"
                              + (f", {hist} history-only steps" if hist else ""), flush=True)
                        traces.append(trace)
                    rejected = driver.rejected_counts()
            except KeyboardInterrupt:  # Ctrl-C (the driver says so however rclpy saw it): what ended is still reported
                interrupted = True
            # The nodes have stopped: report before the session's teardown (see ros_session).
            if interrupted and not traces:
                raise CommandInterrupted({"command": "demo", "split": split, "episodes": 0, "checkpoint": str(ckpt)})
            summary = _report(traces, source, ckpt, split, rrd, metrics, rejected, tags)
            if interrupted:
                print(f"interrupted after {len(traces)} of {episodes} episodes", flush=True)
                raise CommandInterrupted(summary)  # ros_session leaves as after Ctrl-C; navq prints it and exits 130
    return summary


def _report(traces: list[EpisodeTrace], source: EpisodeSource, ckpt: Path, split: str, rrd: Path | None, metrics: Path | None,
            rejected: dict[str, int] | None = None, tags: dict | None = None) -> dict:
    """Print the metrics of the ended episodes and the nodes' rejected messages; write the recording and the metrics file."""
    report = summarize([scored(t, source) for t in traces])
    print(f"\nNavQ agent ({ckpt}) on {len(traces)} {split} synthetic episodes, through ROS 2\n{format_metrics(report)}")
    latencies = sorted(s.latency_ms for t in traces for s in t.steps if s.latency_ms is not None)
    summary: dict = {"command": "demo", "split": split, "episodes": len(traces), "checkpoint": str(ckpt),
                     "navq": report.as_dict(),
                     "outcomes": {o: sum(t.result.outcome == o for t in traces) for o in sorted({t.result.outcome for t in traces})},
                     "history_only_steps": sum(t.history_only_steps for t in traces),
                     "median_step_latency_ms": round(latencies[len(latencies) // 2], 3) if latencies else None,
                     "rejected_messages": rejected, **(tags or {})}
    if rejected is not None:
        print("rejected messages: " + (", ".join(f"{node} {n}" for node, n in rejected.items()) or "no node reported"))
    if rrd is not None:
        from navq_core.viz import EpisodeRecorder

        # LE scores only neighbours (-inf elsewhere): the recorder draws those masked scores as 0, at INFO.
        with EpisodeRecorder(rrd) as recorder:
            for k, trace in enumerate(traces):
                record(recorder, k, trace, source)
        summary["rrd"] = str(rrd)
        print(f"recording: {rrd} (view it with `rerun {rrd}`)")
    if metrics is not None:
        metrics.parent.mkdir(parents=True, exist_ok=True)
        metrics.write_text(json.dumps(summary, indent=1))
    return summary


__all__ = ["DEFAULT_CHECKPOINT", "needs_q_model", "record", "resolve_checkpoint", "run_demo", "score_trace", "scored"]
