"""navq_core.agent.episode_gate: the episode rules of agent_node and qmodel_node, without ROS."""

from __future__ import annotations

from navq_core.agent.episode_gate import ENDED_KEPT, HELD_KEPT, Admission, EpisodeGate


def test_one_episode_at_a_time_like_agent_node() -> None:
    gate: EpisodeGate[str] = EpisodeGate(max_open=1)
    assert gate.admit("a", 0).admission is Admission.NEW
    gate.hold("a", "obs a0")
    gate.start("a")
    assert gate.current == "a" and gate.take_held("a") == "obs a0" and gate.take_held("a") is None
    assert gate.admit("a", 0).admission is Admission.TAKE and gate.seen("a")
    gate.end(gate.current)
    gate.start("b")
    v = gate.admit("a", 3)
    assert v.admission is Admission.REJECT and v.reason == "stale episode id 'a': the episode has ended"
    gate.refuse("c", "another space")
    v = gate.admit("c", 0)
    assert v.admission is Admission.REJECT and v.reason == "episode c was refused: another space" and gate.seen("c")


def test_sessions_like_qmodel_node() -> None:
    gate: EpisodeGate[None] = EpisodeGate(max_open=2)
    for e in ("a", "b"):
        gate.start(e)
        gate.served(e, 0)
    v = gate.admit("a", 0)
    assert v.admission is Admission.REJECT and v.reason == "episode a: step 0 again (already served step 0)"
    gate.served("a", 1)  # a is the most recently served: b is closed first
    assert gate.start("c") == ["b"] and gate.open_episodes == ["a", "c"]
    assert gate.admit("b", 1).admission is Admission.NEW  # closed, not ended: a late join
    assert gate.end("a") and not gate.end("zz") and gate.ended("zz")


def test_memory_is_bounded() -> None:
    gate: EpisodeGate[int] = EpisodeGate(max_open=1)
    for k in range(1000):
        gate.hold(f"h{k}", k)
        gate.refuse(f"r{k}", "x")
        gate.end(f"e{k}")
    assert len(gate._held) == HELD_KEPT and len(gate._refused) == HELD_KEPT and len(gate._ended) == ENDED_KEPT
    assert gate.take_held("h999") == 999 and gate.take_held("h0") is None
