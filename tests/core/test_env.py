"""NavEnv (the simulator core) and the training-free baseline agents."""

from __future__ import annotations

import pytest

from navq_core.agent import RandomWalkAgent, TextFrontierAgent, run_episode
from navq_core.encoders import HashTextEncoder
from navq_core.eval.metrics import score_results, trajectory_error
from navq_core.sim import NavEnv
from navq_core.types import Action
from navq_core.synth import generate_house, make_episodes


@pytest.fixture(scope="module")
def house():
    return generate_house(7)


def test_observation_lists_neighbours_with_view_indices(house) -> None:
    ep = make_episodes(house, 1)[0]
    env = NavEnv(house.scene, ep)
    obs = env.reset()
    g = house.graph
    assert obs.node_id == ep.start and obs.step == 0
    assert [c.node_id for c in obs.candidates] == g.neighbors(ep.start)
    for c in obs.candidates:
        assert c.view_index == g.view_index(ep.start, c.node_id)
        assert c.distance == pytest.approx(g.edge_length(ep.start, c.node_id))
    assert len(obs.view.view_texts) == 36


def test_far_moves_walk_the_agent_map(house) -> None:
    ep = make_episodes(house, 1)[0]
    env = NavEnv(house.scene, ep, max_steps=10)
    obs = env.reset()
    first = obs.candidates[0].node_id
    frontier_elsewhere = obs.candidates[-1].node_id
    obs = env.step(Action(first))
    obs = env.step(Action(frontier_elsewhere))  # back through the start: 2 moves in one step
    assert env.trajectory[:2] == [ep.start, first]
    assert env.trajectory[-1] == frontier_elsewhere
    assert trajectory_error(house.graph, ep.start, env.trajectory) == ""
    with pytest.raises(ValueError, match="not on the agent's map"):
        env.step(Action("synth_nowhere"))


def test_budget_ends_the_episode(house) -> None:
    ep = make_episodes(house, 1)[0]
    env = NavEnv(house.scene, ep, max_steps=3)
    run = run_episode(RandomWalkAgent(seed=1), env)
    assert not run.stopped and env.steps == 3
    assert trajectory_error(house.graph, ep.start, run.trajectory) == ""


def test_expert_replay_scores_full_marks(house) -> None:
    class Expert:
        def reset(self, episode):
            self.path = list(episode.path[1:])
            self.target = episode.target_obj_id

        def act(self, obs):
            return Action(self.path.pop(0)) if self.path else Action(None, self.target)

        def fallback(self):
            return Action(None, self.target)

    eps = make_episodes(house, 4)
    runs = [run_episode(Expert(), NavEnv(house.scene, ep)) for ep in eps]
    report = score_results([(e, r.trajectory, r.pred_obj_id) for e, r in zip(eps, runs)], {house.graph.name: house.graph})
    assert report.metrics.sr == 100 and report.metrics.spl == pytest.approx(100) and report.metrics.rgs == 100


def test_text_frontier_beats_random_walk_on_unseen_houses() -> None:
    enc = HashTextEncoder()
    houses = [generate_house(100_000 + k) for k in range(15)]
    eps = [(h, e) for h in houses for e in make_episodes(h, 3, seed=2)]
    graphs = {h.graph.name: h.graph for h in houses}

    def sr(agent) -> float:
        runs = [run_episode(agent, NavEnv(h.scene, e)) for h, e in eps]
        return score_results([(e, r.trajectory, r.pred_obj_id) for (_, e), r in zip(eps, runs)], graphs).metrics.sr

    assert sr(TextFrontierAgent(enc)) > sr(RandomWalkAgent(seed=0)) + 5


def test_text_frontier_stops_only_for_a_near_object_when_distances_are_known() -> None:
    """A far object that matches the instruction scores the frontier but is no reason to stop
    (sightline views, a detector with depth); unknown distances (0) always count."""
    from navq_core.types import Candidate, NodeObservation, Observation, SceneObject

    enc = HashTextEncoder()
    episode = make_episodes(generate_house(7), 1)[0]

    def step(distance: float) -> Action:
        agent = TextFrontierAgent(enc, stop_similarity=0.9)
        agent.reset(episode)
        sink = SceneObject("7", episode.instruction, (12,), 0.0, 0.0, distance=distance)  # the instruction itself: similarity 1
        view = NodeObservation("a", ("nothing",) * 36, (sink,))
        obs = Observation(episode.instr_id, 0, "a", (0.0, 0.0, 0.0), 0.0, view, (Candidate("b", (0.0, 2.0, 0.0), 0.0, 0.0, 12, 2.0),))
        return agent.act(obs)

    assert step(0.0) == Action(None, "7") and step(1.8) == Action(None, "7")
    assert step(6.0) == Action("b")
