"""The robot path over real DDS: fake_robot_node + map_bridge_node + qmodel_node + agent_node.

Labels mode with the shipped synthetic checkpoints must walk the same episodes exactly like
sim_node; clip mode runs end to end with random open_clip weights; a robot that never moves
ends every episode through the arrival timeout; bad maps stop the bridge with a clear error.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

pytest.importorskip("navq_msgs", reason="navq_msgs is not built into this environment (run `make setup`)")

from conftest import REPO  # noqa: E402

SHIPPED = REPO / "checkpoints" / "synthetic" / "navq.pt"


def _navq(args: list[str], env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "navq_ros.cli", *args], cwd=REPO, env=env, capture_output=True, text=True,
                          timeout=900)


def _summary(proc: subprocess.CompletedProcess) -> dict:
    # Exit 0 also says every node exited 0 on SIGINT: leaving a Bringup block fails the command otherwise.
    assert proc.returncode == 0, proc.stderr[-3000:] + proc.stdout[-3000:]
    print(proc.stdout[-6000:])  # shown when an assertion fails
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _runs(metrics: Path) -> list[dict]:
    """Every episode of a run: in the --metrics file, not in the short last line."""
    return json.loads(metrics.read_text())["runs"]


def _params(path: Path, **nodes: dict) -> Path:
    path.write_text(yaml.safe_dump({name: {"ros__parameters": values} for name, values in nodes.items()}))
    return path


@pytest.fixture(scope="module")
def env(ros_env) -> dict[str, str]:
    return {**os.environ, **ros_env}


@pytest.mark.slow
@pytest.mark.skipif(not SHIPPED.is_file(), reason="the shipped synthetic checkpoint is not in this checkout")
def test_labels_mode_walks_like_sim_node_with_the_shipped_agent(env, tmp_path: Path) -> None:
    metrics = tmp_path / "robot.json"
    summary = _summary(_navq(["robot-demo", "--episodes", "4", "--speed", "20", "--compare-sim", "--metrics", str(metrics)], env))
    details = json.loads(metrics.read_text())
    assert {k: v for k, v in details.items() if k not in ("runs", "sim_runs")} == summary  # the last line, short
    runs = details["runs"]
    assert summary["episodes"] == 4 and summary["robot"]["n"] == 4 and summary["robot"]["invalid"] == 0
    assert summary["same_trajectories"] == 4, (runs, details["sim_runs"])
    assert summary["robot"]["sr"] == summary["sim"]["sr"] and summary["robot"]["spl"] == pytest.approx(summary["sim"]["spl"])
    assert [r["object"] for r in runs] == [r["object"] for r in details["sim_runs"]]
    assert all(r["outcome"] in ("stopped", "budget") for r in runs)
    # map_bridge_node times every decision it applied: observation out -> decision in.
    assert all(len(r["round_trip_ms"]) == r["decisions"] > 0 and min(r["round_trip_ms"]) > 0 for r in runs)
    assert any(r["outcome"] == "stopped" and r["object"] for r in runs)  # a stop grounds an object
    # One goal_pose per waypoint driven (far moves go waypoint by waypoint), every one reached.
    assert summary["goal_poses"] >= sum(len(r["trajectory"]) - 1 for r in runs) > 0


@pytest.mark.slow
def test_clip_mode_runs_end_to_end_with_random_weights(env, tmp_path: Path) -> None:
    import torch

    from navq_core.checkpoints import save_agent
    from navq_core.agent.spaces import IMAGE_SPACE, observation_space
    from navq_core.encoders import ClipEncoder
    from navq_core.models.navq import NavQConfig, NavQModel
    from navq_core.models.qmodel import QModel, QModelConfig

    dim = 512  # ViT-B-32's embedding
    torch.manual_seed(0)
    space = observation_space(IMAGE_SPACE, ClipEncoder("ViT-B-32", allow_random=True).name)
    # Instructions through a 512-d hash encoder: the instruction-match features compare them with the views.
    ckpt = save_agent(tmp_path / "clip_agent.pt", NavQModel(NavQConfig(text_dim=dim, view_dim=dim, q_dim=dim)), encoder=f"hash:{dim}",
                      observation_space=space, q_source="model", qmodel=QModel(QModelConfig(in_dim=dim, q_dim=dim)))
    params = _params(tmp_path / "p.yaml", map_bridge_node={"max_steps": 3, "decision_timeout_s": 120.0})
    summary = _summary(_navq(["robot-demo", "--mode", "clip", "--clip-random", "--checkpoint", str(ckpt), "--episodes", "1",
                              "--speed", "20", "--params", str(params), "--metrics", str(tmp_path / "m.json")], env))
    (run,) = _runs(tmp_path / "m.json")
    assert summary["mode"] == "clip" and run["outcome"] in ("stopped", "budget")
    assert summary["goal_poses"] >= len(run["trajectory"]) - 1


def _image_agent(path: Path, view_model: str, width: int = 512) -> Path:
    """A random-init image agent on DUET-layout rows of ``view_model``, MiniLM text space, the shipped text Q-model."""
    import torch

    from navq_core.agent.spaces import image_space
    from navq_core.checkpoints import load_qmodel, save_agent
    from navq_core.models.navq import NavQConfig, NavQModel

    torch.manual_seed(0)
    rows = f"duet:{view_model}:{width}"
    return save_agent(path, NavQModel(NavQConfig(view_dim=width, hidden=32, n_head=2, text_layers=1, pano_layers=1, ge_layers=1, le_layers=1,
                                                 fe_layers=1, max_text_len=64)).eval(),
                      encoder="minilm", observation_space=image_space(rows, "text:minilm-l6-v2"), q_source="model",
                      qmodel=load_qmodel(REPO / "checkpoints/reverie_text/qmodel.pt"), image_observations=rows)


@pytest.mark.slow
def test_an_image_agent_runs_behind_clip_mode_with_its_clip(env, tmp_path: Path) -> None:
    """Trained on DUET-layout rows of CLIP ViT-B-32: the bridge's clip mode with ViT-B-32 sends those rows and the labels' texts (q_data)."""
    ckpt = _image_agent(tmp_path / "image_agent.pt", "clip-ViT-B-32")
    params = _params(tmp_path / "p.yaml", map_bridge_node={"max_steps": 3, "decision_timeout_s": 120.0})
    proc = _navq(["robot-demo", "--mode", "clip", "--clip-random", "--checkpoint", str(ckpt), "--episodes", "1",
                  "--speed", "20", "--params", str(params), "--metrics", str(tmp_path / "m.json")], env)
    summary = _summary(proc)
    (run,) = _runs(tmp_path / "m.json")
    assert summary["mode"] == "clip" and run["outcome"] in ("stopped", "budget"), proc.stdout[-3000:]
    assert summary["history_only_steps"] == 0, "a decision went without Q-features: qmodel_node did not read q_data"
    assert "refused" not in proc.stdout and "wrong dimension" not in proc.stdout, proc.stdout[-3000:]


@pytest.mark.slow
def test_an_image_agent_refuses_another_clip_and_names_the_one_it_needs(env, tmp_path: Path) -> None:
    ckpt = _image_agent(tmp_path / "image_agent.pt", "clip-ViT-B-32", 768)  # ViT-B-32's image embedding is 512-d
    params = _params(tmp_path / "p.yaml", map_bridge_node={"decision_timeout_s": 5.0})
    proc = _navq(["robot-demo", "--mode", "clip", "--clip-random", "--checkpoint", str(ckpt), "--episodes", "1",
                  "--speed", "20", "--params", str(params), "--metrics", str(tmp_path / "m.json")], env)
    _summary(proc)
    assert _runs(tmp_path / "m.json")[0]["outcome"] == "timeout"
    assert ("it needs 768-d rows of clip-ViT-B-32 (open_clip ViT-B-32: map_bridge_node clip.model), "
            "the source sends 512-d rows of clip-ViT-B-32") in proc.stdout


@pytest.mark.slow
def test_a_text_agent_refuses_a_clip_bridge(env, checkpoints, tmp_path: Path) -> None:
    params = _params(tmp_path / "p.yaml", map_bridge_node={"decision_timeout_s": 5.0})
    proc = _navq(["robot-demo", "--mode", "clip", "--clip-random", "--checkpoint", str(checkpoints.navq), "--episodes", "1",
                  "--speed", "20", "--params", str(params), "--metrics", str(tmp_path / "m.json")], env)
    _summary(proc)
    assert _runs(tmp_path / "m.json")[0]["outcome"] == "timeout"  # nobody answers: the bridge ends the episode, nothing hangs
    assert "the observations are in space image:open_clip:ViT-B-32:random-s0, this checkpoint was trained in text:hash-384" in proc.stdout


@pytest.mark.slow
def test_a_robot_that_never_arrives_times_out_blocks_edges_and_ends(env, checkpoints, tmp_path: Path) -> None:
    params = _params(tmp_path / "p.yaml", map_bridge_node={"max_steps": 3, "arrival_timeout_s": 1.0, "encoder": "hash"})
    proc = _navq(["robot-demo", "--checkpoint", str(checkpoints.navq), "--episodes", "4", "--speed", "0", "--params", str(params),
                  "--metrics", str(tmp_path / "m.json")], env)
    _summary(proc)
    runs = _runs(tmp_path / "m.json")
    moved = [ref.trajectory for ref, _ in checkpoints.reference if len(ref.trajectory) > 1]
    assert moved, "the test checkpoint moves in at least one episode"
    assert all(r["trajectory"] == r["trajectory"][:1] for r in runs)  # it never left its start
    assert all(r["outcome"] in ("stopped", "budget") for r in runs)
    assert "blocked" in proc.stdout and "the agent replans" in proc.stdout


@pytest.mark.slow
def test_a_refused_edge_is_blocked_and_the_agent_replans_around_it(env, checkpoints, tmp_path: Path) -> None:
    k, walked = next((k, run.trajectory) for k, (run, _) in enumerate(checkpoints.reference) if len(run.trajectory) > 1)
    door = (walked[0], walked[1])  # the agent's first move in this episode (in process): the robot will not take it
    params = _params(tmp_path / "p.yaml", map_bridge_node={"arrival_timeout_s": 2.0, "encoder": "hash"},
                     fake_robot_node={"refuse_edges": [f"{door[0]}>{door[1]}"]})
    proc = _navq(["robot-demo", "--checkpoint", str(checkpoints.navq), "--episodes", str(k + 1), "--speed", "20",
                  "--params", str(params), "--metrics", str(tmp_path / "m.json")], env)
    _summary(proc)
    run = _runs(tmp_path / "m.json")[k]
    assert run["outcome"] in ("stopped", "budget")
    assert all({a, b} != set(door) for a, b in zip(run["trajectory"], run["trajectory"][1:]))  # never through the door
    assert f"edge {door[0]} -> {door[1]} blocked" in proc.stdout and "the agent replans" in proc.stdout


BAD_MAPS = {
    "duplicate.geojson": ({"type": "FeatureCollection", "features": [
        {"type": "Feature", "geometry": {"type": "Point", "coordinates": [0, 0]}, "properties": {"id": 1}},
        {"type": "Feature", "geometry": {"type": "Point", "coordinates": [1, 0]}, "properties": {"id": 1}}]},
        "duplicate node id '1'"),
    "unknown.geojson": ({"type": "FeatureCollection", "features": [
        {"type": "Feature", "geometry": {"type": "Point", "coordinates": [0, 0]}, "properties": {"id": 1}},
        {"type": "Feature", "geometry": {"type": "LineString", "coordinates": [[0, 0], [1, 0]]},
         "properties": {"id": 9, "startid": 1, "endid": 7}}]}, "endid 7 is not a node of this map"),
    "coords.geojson": ({"type": "FeatureCollection", "features": [
        {"type": "Feature", "geometry": {"type": "Point", "coordinates": ["a", 0]}, "properties": {"id": 1}}]},
        "Point coordinates must be 2 or 3 finite numbers"),
    "missing.tmap2": ({"meta": {}, "nodes": [{"meta": {"node": "A"}, "node": {
        "name": "A", "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0}},
        "edges": [{"edge_id": "A_B", "node": "B"}]}}]}, "'B'"),
}


@pytest.mark.parametrize("name", sorted(BAD_MAPS))
def test_bad_maps_stop_the_bridge_with_a_clear_error(env, tmp_path: Path, name: str) -> None:
    content, message = BAD_MAPS[name]
    path = tmp_path / name
    path.write_text(yaml.safe_dump(content) if name.endswith(".tmap2") else json.dumps(content))
    proc = subprocess.run([sys.executable, "-m", "navq_ros.nodes.map_bridge_node", "--ros-args", "-p", f"map:={path}"],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 1, out
    assert "cannot start" in out and message in out and name in out


def test_distance_words_without_a_sight_range_stop_the_bridge_naming_both(env, tmp_path: Path) -> None:
    path = tmp_path / "two.geojson"
    path.write_text(json.dumps({"type": "FeatureCollection", "features": [
        {"type": "Feature", "geometry": {"type": "Point", "coordinates": [0, 0]}, "properties": {"id": 1}},
        {"type": "Feature", "geometry": {"type": "Point", "coordinates": [1, 0]}, "properties": {"id": 2}},
        {"type": "Feature", "geometry": {"type": "LineString", "coordinates": [[0, 0], [1, 0]]},
         "properties": {"id": 3, "startid": 1, "endid": 2}}]}))
    proc = subprocess.run([sys.executable, "-m", "navq_ros.nodes.map_bridge_node", "--ros-args", "-p", f"map:={path}",
                           "-p", "encoder:=hash", "-p", "distance_words:=true"],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 1, out
    assert "cannot start" in out and "distance_words is a sightline option: set sight_range_m" in out


@pytest.mark.slow
def test_start_episode_by_text_on_a_house_exported_by_navq_synth(env, checkpoints, tmp_path: Path) -> None:
    """The bring-up a robot user runs without ros2cli: `navq synth --geojson` writes the map,
    the nodes come up on it, `navq start-episode --text` starts an episode and prints its result."""
    from navq_core.graph.loaders import load_graph
    from navq_core.process import Bringup
    from navq_core.synth import generate_house
    from navq_ros.launcher import launch_specs

    seed, house_map = 100_000, tmp_path / "house.geojson"
    made = _navq(["synth", "--seed", str(seed), "--geojson", str(house_map)], env)
    assert made.returncode == 0 and json.loads(made.stdout.strip().splitlines()[-1])["geojson"] == str(house_map), made.stderr
    house = generate_house(seed)
    graph = load_graph(house_map)
    assert sorted(graph.ids) == sorted(house.graph.ids)
    start = house.graph.ids[0]
    overrides = {"map_bridge_node": {"map": str(house_map), "encoder": "hash", "match_z": True, "min_listeners": 1},
                 "fake_robot_node": {"map": str(house_map), "house_seed": seed, "start_node": start, "speed_mps": 20.0}}
    specs = launch_specs(None, str(checkpoints.baseline), ["fake_robot_node", "map_bridge_node", "agent_node"], tmp_path, overrides)
    with Bringup(specs, sink=None, env=env) as bringup:
        bringup.wait_for_line("agent_node", r"\]: active$", 180)
        proc = subprocess.run([sys.executable, "-m", "navq_ros.cli", "start-episode", "--text", "go to the kitchen and find the sink",
                               "--timeout", "120", "--episode-timeout", "300"], cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["command"] == "start-episode" and result["outcome"] in ("stopped", "budget"), result
    assert result["trajectory"][0] == start and all(graph.has_edge(a, b) or a == b for a, b in zip(result["trajectory"], result["trajectory"][1:]))
