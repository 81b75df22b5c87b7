"""QJoin: an observation joined with its Q-features (pending step, deadline, degraded mode), without ROS."""

from __future__ import annotations

from navq_core.agent.qjoin import Arrival, QJoin, StepKey

A0, A1, A2 = StepKey("a", 0), StepKey("a", 1), StepKey("a", 2)


def make(deadline_s: float = 0.5) -> QJoin[str, str]:
    join: QJoin[str, str] = QJoin(deadline_s, kept=4)
    join.start("a")
    return join


def test_pending_step_joins_its_q_features() -> None:
    join = make()
    assert join.take_early(A0) is None
    assert join.wait(A0, "obs 0", now=10.0) == ""
    assert join.pending == A0 and join.pending_item == "obs 0" and join.deadline_at == 10.5
    assert join.expire(now=10.2) is None  # not due yet
    assert join.arrival(A0) is Arrival.JOINED
    assert join.joined() == "obs 0"
    assert join.pending is None and join.deadline_at is None and not join.degraded


def test_deadline_expiry_decides_history_only_and_degrades() -> None:
    join = make()
    join.wait(A0, "obs 0", now=0.0)
    assert join.expire(now=0.5) == "obs 0"  # due: the caller decides it history-only
    assert join.pending is None and join.degraded
    join.decided(A0)
    # degraded: the next step does not wait, it is decided history-only at once
    assert join.wait(A1, "obs 1", now=1.0) == "Q-features missed before (degraded)"
    assert join.pending is None
    assert join.expire() is None  # nothing pending: a stray timer tick does nothing


def test_timer_expiry_without_a_clock() -> None:
    join = make()
    join.wait(A0, "obs 0", now=0.0)
    assert join.expire() == "obs 0" and join.degraded  # the node's timer fired


def test_late_q_features_are_dropped() -> None:
    join = make()
    join.wait(A0, "obs 0", now=0.0)
    join.expire(now=1.0)
    join.decided(A0)
    assert join.arrival(A0) is Arrival.LATE
    assert join.next_step == 1


def test_recovery_when_q_features_return() -> None:
    join = make()
    join.wait(A0, "obs 0", now=0.0)
    join.expire(now=1.0)
    join.decided(A0)
    assert join.arrival(A0) is Arrival.LATE and join.recover()  # valid Q-features again, even late ones
    assert not join.degraded and not join.recover()
    assert join.wait(A1, "obs 1", now=2.0) == ""  # waits with foresight again
    assert join.arrival(A1) is Arrival.JOINED and join.joined() == "obs 1"


def test_next_episode_ends_degraded_mode() -> None:
    join = make()
    join.wait(A0, "obs 0", now=0.0)
    join.expire(now=1.0)
    join.start("b")
    assert not join.degraded and join.pending is None and join.next_step == 0
    assert join.wait(StepKey("b", 0), "obs b0", now=2.0) == ""


def test_q_features_of_another_episode_or_step_are_ignored() -> None:
    join = make()
    join.wait(A1, "obs 1", now=0.0)
    for key in (StepKey("b", 1), A2, StepKey("a", 0)):
        assert join.arrival(key) is Arrival.EARLY  # (a 0 was never decided: it may still be observed)
        join.keep(key, f"q {key}")
    assert join.pending == A1  # still waiting for its own
    assert join.take_early(A2) == f"q {A2}" and join.take_early(A2) is None
    assert join.take_early(StepKey("b", 1)) == f"q {StepKey('b', 1)}"


def test_early_q_features_are_kept_for_their_observation_and_bounded() -> None:
    join = make()
    for k in range(6):
        join.keep(StepKey("a", k), f"q {k}")
    assert join.take_early(A0) is None and join.take_early(A1) is None  # the oldest dropped (kept=4)
    assert join.take_early(A2) == "q 2"


def test_zero_deadline_never_waits_and_a_new_step_supersedes() -> None:
    join = make(deadline_s=0.0)
    assert join.wait(A0, "obs 0", now=0.0) == "the Q-feature deadline is 0"
    assert join.pending is None and not join.degraded
    join.deadline_s = 1.0
    join.wait(A0, "obs 0", now=0.0)
    join.cancel()  # superseded by step 1
    assert join.wait(A1, "obs 1", now=0.1) == "" and join.arrival(A0) is Arrival.EARLY
    join.end()
    assert join.pending is None and join.episode_id is None
