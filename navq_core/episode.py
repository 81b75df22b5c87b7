"""The episode ledger of an episode server (sim_node, map_bridge_node), pure Python.

A node that serves ``start_episode`` keeps the same books whatever walks the episode:
unique episode ids, the refusal of a start while one runs or while too few listen, the
checks of each decision (its episode, its step, its form, its waypoint on the agent's
map), the observation -> decision round trips, how episodes ended (:class:`Outcome`) and
the result. :class:`EpisodeLedger` keeps them; the nodes only convert messages::

    ledger = EpisodeLedger()
    run = ledger.begin("instr_1", walk, now, ground_truth=episode)   # walk: a KnownMapWalk
    ledger.sent(now)                      # the observation went out: the round-trip clock starts
    verdict = ledger.check(decision, now)  # rejected (maybe ending the episode) or accepted
    end = ledger.end(Outcome.STOPPED, now)  # counted; the EpisodeResult's fields
"""

from __future__ import annotations

import enum
import math
import secrets
from collections import Counter
from dataclasses import dataclass, field

from navq_core.errors import NavqInputError
from navq_core.eval.metrics import score_episode
from navq_core.types import Action, Episode
from navq_core.walk import KnownMapWalk

ROBOT_NOT_SCORED = "not scored: a robot map has no ground truth (score the trajectory with navq_core.eval)"


class Outcome(enum.StrEnum):
    """How an episode ended; the value is ``EpisodeResult.outcome`` on the wire."""

    STOPPED = "stopped"  # the agent chose stop
    BUDGET = "budget"  # the step budget ran out (the agent's fallback applied)
    REJECTED = "rejected"  # an invalid decision (see the reason)
    TIMEOUT = "timeout"  # no decision in time (on a robot also: no camera image in time)
    ABORTED = "aborted"  # the node shut down, or the robot side failed

    @property
    def normal(self) -> bool:
        """The agent ended it (stop or budget): scored; every other outcome is a failure."""
        return self in NORMAL_OUTCOMES


NORMAL_OUTCOMES = frozenset({Outcome.STOPPED, Outcome.BUDGET})  # equal to their strings: `msg.outcome in NORMAL_OUTCOMES`


@dataclass(frozen=True)
class AgentDecision:
    """A decision as an episode server received it (converted from the ROS message by the node)."""

    episode_id: str
    step: int
    action: Action
    fallback: Action = Action()  # where to end if the budget runs out (target None: stay) and what to ground
    malformed: str = ""  # why the message is malformed ("" when it is well formed)


@dataclass(frozen=True)
class Verdict:
    """The ledger's answer to a decision: accepted, or rejected with a reason (maybe ending the episode)."""

    accepted: bool
    reason: str = ""  # why it was rejected (for the log)
    ends: bool = False  # the rejection ends the episode as REJECTED, with end_reason
    end_reason: str = ""
    round_trip_ms: float | None = None  # observation out -> this decision, when it was for the current step


@dataclass
class Running:
    """The running episode's entry."""

    episode_id: str
    instr_id: str
    scan: str
    walk: KnownMapWalk
    ground_truth: Episode | None  # scored against it; None: a robot's map (path length only)
    started: float  # monotonic seconds
    sent_at: float = math.nan  # when the current observation went out
    awaiting: bool = False  # an observation is out and its decision has not come
    round_trips: list[float] = field(default_factory=list)  # ms, observation out -> decision in, per decision applied


@dataclass(frozen=True)
class EpisodeEnd:
    """An ended episode: ``EpisodeResult``'s fields (NaN where nothing was measured)."""

    episode_id: str
    instr_id: str
    scan: str
    step: int
    trajectory: tuple[str, ...]
    pred_obj_id: str  # "" = none (always "" unless the outcome is normal)
    outcome: Outcome
    reason: str
    elapsed_s: float
    round_trip_ms: tuple[float, ...] = ()
    success: bool = False  # False unless the outcome is normal
    oracle_success: bool = False
    rgs: bool = False
    spl: float = 0.0
    rgspl: float = 0.0
    tl: float = math.nan
    ne: float = math.nan
    shortest: float = math.nan

    @property
    def stopped(self) -> bool:
        return self.outcome is Outcome.STOPPED


class EpisodeLedger:
    """One episode server's books: ids, start refusals, decision checks, round trips, outcomes."""

    def __init__(self, session: str | None = None) -> None:
        self.session = session or secrets.token_hex(3)  # with the run count, makes ids unique across restarts too
        self.runs = 0  # episodes started
        self.rejected = 0  # decisions rejected
        self.outcomes: Counter[Outcome] = Counter()
        self.running: Running | None = None

    # ------------------------------------------------------------------ start
    def refusal(self, listeners: int, needed: int, topic: str) -> str:
        """Why a start must be refused now ("" when it may go ahead)."""
        if self.running is not None:
            return f"episode {self.running.episode_id} is running (step {self.running.walk.steps})"
        if listeners < needed:
            return f"{listeners} of {needed} subscribers of '{topic}' are up (is agent_node?)"
        return ""

    def begin(self, instr_id: str, walk: KnownMapWalk, now: float, ground_truth: Episode | None = None) -> Running:
        """Open the books of a new episode (walked by ``walk``; scored against ``ground_truth`` if given)."""
        assert self.running is None, f"episode {self.running.episode_id} is still running"
        self.runs += 1
        scan = ground_truth.scan if ground_truth is not None else walk.graph.name
        self.running = Running(f"{instr_id}#{self.runs}.{self.session}", instr_id, scan, walk, ground_truth, now)
        return self.running

    def discard(self) -> None:
        """Forget an episode that never got going (it failed while starting): no outcome, no result."""
        self.running = None

    # ------------------------------------------------------------------ steps
    def sent(self, now: float) -> None:
        """The current step's observation went out: its decision is awaited from now."""
        assert self.running is not None, "no episode is running"
        self.running.sent_at, self.running.awaiting = now, True

    def screen(self, episode_id: str, step: int) -> Verdict | None:
        """The rejection of a decision for ``step`` of ``episode_id`` that is not the one awaited
        (another episode, another step; counted), or None: it may be (:meth:`check` decides)."""
        run = self.running
        if run is None or episode_id != run.episode_id:
            current = "none is running" if run is None else f"the running one is {run.episode_id}"
            return self._reject(f"stale episode id {episode_id!r} ({current})")
        walk = run.walk
        if step != walk.steps or not run.awaiting:
            why = "" if run.awaiting else " (no observation of it is out)"
            return self._reject(f"episode {run.episode_id}: decision for step {step}, the current step is {walk.steps}{why}")
        return None

    def check(self, decision: AgentDecision, now: float) -> Verdict:
        """Validate and time a decision; an accepted one is recorded (the caller then applies it)."""
        refused = self.screen(decision.episode_id, decision.step)
        if refused is not None:
            return refused
        run = self.running
        walk = run.walk
        round_trip = 1e3 * (now - run.sent_at)
        if decision.malformed:
            return self._reject(decision.malformed, ends=True, end_reason=decision.malformed, round_trip_ms=round_trip)
        target = decision.action.target
        if target is not None and target not in walk.known_nodes():
            reason = f"unknown waypoint {target!r}: not on the agent's map of {run.scan}"
            return self._reject(f"episode {run.episode_id} step {decision.step}: {reason}", ends=True, end_reason=reason,
                                round_trip_ms=round_trip)
        run.round_trips.append(round_trip)
        run.awaiting = False
        return Verdict(True, round_trip_ms=round_trip)

    def overdue(self, now: float, limit_s: float) -> str:
        """Why the running episode must end as TIMEOUT ("" while its decision may still come; 0 = wait forever)."""
        run = self.running
        if run is None or not run.awaiting or limit_s <= 0.0 or now - run.sent_at < limit_s:
            return ""
        return f"no decision for step {run.walk.steps} within {limit_s:g} s"

    def _reject(self, reason: str, **kwargs) -> Verdict:
        self.rejected += 1
        return Verdict(False, reason, **kwargs)

    # ------------------------------------------------------------------ end
    def end(self, outcome: Outcome, now: float, reason: str = "") -> EpisodeEnd:
        """Close the running episode: count its outcome and build its result."""
        run = self.running
        assert run is not None, "no episode is running"
        self.running = None
        self.outcomes[outcome] += 1
        return _result(run, outcome, reason, now)

    def outcome_values(self) -> dict[str, str]:
        """The outcome counts for /diagnostics: ``outcome_<name>``, by name."""
        return {f"outcome_{o.value}": str(n) for o, n in sorted(self.outcomes.items(), key=lambda kv: kv[0].value)}


def _result(run: Running, outcome: Outcome, reason: str, now: float) -> EpisodeEnd:
    walk = run.walk
    fields = dict(episode_id=run.episode_id, instr_id=run.instr_id, scan=run.scan, step=walk.steps,
                  trajectory=tuple(walk.trajectory), pred_obj_id=(walk.pred_obj_id or "") if outcome.normal else "",
                  outcome=outcome, reason=reason, elapsed_s=now - run.started, round_trip_ms=tuple(run.round_trips))
    if run.ground_truth is None:  # a robot's map: the path length is all there is to measure
        fields.update(reason=reason or ROBOT_NOT_SCORED, tl=walk.path_length(), spl=math.nan, rgspl=math.nan)
        return EpisodeEnd(**fields)
    try:
        scored = score_episode(run.ground_truth, walk.graph, walk.trajectory, walk.pred_obj_id)
    except NavqInputError as err:  # e.g. a test split without ground truth
        fields.update(reason=reason or f"not scored: {err}")
        return EpisodeEnd(**fields)
    fields.update(oracle_success=scored.oracle_success, shortest=scored.shortest,
                  tl=math.nan if scored.tl is None else scored.tl, ne=math.nan if scored.ne is None else scored.ne)
    if outcome.normal:  # a rejected / timed-out / aborted episode is a failure
        fields.update(success=scored.success, rgs=scored.rgs, spl=scored.spl, rgspl=scored.rgspl)
    return EpisodeEnd(**fields)


__all__ = ["AgentDecision", "EpisodeEnd", "EpisodeLedger", "NORMAL_OUTCOMES", "Outcome", "ROBOT_NOT_SCORED", "Running", "Verdict"]
