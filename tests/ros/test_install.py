"""The installed layout that ``ros2 run navq_ros <node>`` resolves, and the executables themselves.

What ``ros2 run PKG EXE`` does: find PKG's prefix through the ament index and exec
``<prefix>/lib/PKG/EXE``. ros2cli is not installable here, so this checks those two steps
and runs the installed executables (without this checkout on PYTHONPATH, from a temporary
directory: the installed package and its share directory are what run). The install under
test is the one ``ros2 run`` would find: the venv's (``make``), or a workspace sourced
before pytest starts (``AMENT_PREFIX_PATH`` and ``PYTHONPATH`` from its setup script).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("navq_msgs", reason="navq_msgs is not built into this environment (run `make setup`)")

from conftest import OUTER_AMENT_PREFIX_PATH, REPO, LineLog, default_sigint, descendants, kill_tree  # noqa: E402
from navq_core.process import Bringup, NodeSpec  # noqa: E402

NODES = ("sim_node", "qmodel_node", "agent_node", "map_bridge_node", "fake_robot_node")
SHIPPED = sorted(str(p.relative_to(REPO)) for d in ("synthetic", "reverie_text", "reverie_sightline") for p in (REPO / "checkpoints" / d).iterdir()
                 if p.suffix == ".pt" or p.name == "MANIFEST.md")


@pytest.fixture(scope="module")
def prefix(ros_env) -> Path:
    from ament_index_python.packages import get_package_prefix

    return Path(get_package_prefix("navq_ros"))


@pytest.fixture(scope="module")
def installed_env(ros_env) -> dict[str, str]:
    env = {**os.environ, **ros_env}
    # without this checkout (what a sourced workspace put there stays)
    env["PYTHONPATH"] = os.pathsep.join(p for p in env["PYTHONPATH"].split(os.pathsep) if p and Path(p).resolve() != REPO)
    return env


def test_ament_layout(prefix: Path) -> None:
    if not OUTER_AMENT_PREFIX_PATH:
        assert prefix == Path(sys.prefix)  # make's `pip install .` into the venv, which is the ROS prefix
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / "navq_ros").is_file()
    share = prefix / "share" / "navq_ros"
    assert "<name>navq_ros</name>" in (share / "package.xml").read_text()
    assert "agent_node:" in (share / "config" / "navq.yaml").read_text()
    assert (share / "launch" / "navq.launch.py").is_file() and (share / "launch" / "robot.launch.py").is_file()
    # {navq, baseline, qmodel, qmodel_gamma0p3}.pt and MANIFEST.md of synthetic/ and reverie_text/, {navq, baseline, qmodel}.pt
    # and MANIFEST.md of reverie_sightline/
    assert len(SHIPPED) == 14, SHIPPED
    for name in SHIPPED:  # the shipped models are package data
        assert (share / name).is_file() and (share / name).stat().st_size == (REPO / name).stat().st_size, name
    for name in NODES:
        exe = prefix / "lib" / "navq_ros" / name
        assert exe.is_file() and os.access(exe, os.X_OK), exe
        shebang = exe.read_text().splitlines()[0]
        assert shebang.startswith("#!") and Path(shebang[2:]).exists(), shebang


def test_installed_executables_start_and_stop(prefix: Path, installed_env: dict[str, str]) -> None:
    exe = prefix / "lib" / "navq_ros"
    helped = subprocess.run([exe / "agent_node", "--help"], capture_output=True, text=True, env=installed_env, timeout=60)
    assert helped.returncode == 0 and "q_deadline_ms" in helped.stdout and "[0, 600000]" in helped.stdout

    params = prefix / "share" / "navq_ros" / "config" / "navq.yaml"
    log = LineLog()
    ros_args = ["--ros-args", "--params-file", str(params), "-p", "encoder:=hash", "-p", "synthetic.num_houses:=1"]
    good = NodeSpec("sim_node", (str(exe / "sim_node"), *ros_args))
    bad = NodeSpec("bad_sim_node", (str(exe / "sim_node"), *ros_args, "-p", "max_steps:=0"))
    b = Bringup([good, bad], sink=log, env=installed_env).start()
    try:
        b.wait_for_line("sim_node", r"ready: 2 episodes", 60)
        assert b.wait() == ("bad_sim_node", 1)  # refused at start-up, with the reason
        b.wait_for_line("bad_sim_node", r"cannot start: .*max_steps", 10)  # and why
    finally:
        codes = b.stop()
    assert codes["sim_node"] == 0  # SIGINT: the Jazzy shutdown path, exit 0


@pytest.mark.slow
def test_installed_model_nodes_load_the_shipped_checkpoints_from_any_directory(prefix: Path, installed_env: dict[str, str],
                                                                               tmp_path: Path) -> None:
    """No arguments, cwd a temporary directory: the package://navq_ros/... defaults find the installed checkpoints."""
    exe = prefix / "lib" / "navq_ros"
    log = LineLog()
    specs = [NodeSpec("agent_node", (str(exe / "agent_node"),)), NodeSpec("qmodel_node", (str(exe / "qmodel_node"),))]
    b = Bringup(specs, sink=log, env=installed_env, cwd=tmp_path).start()
    try:
        agent = b.wait_for_line("agent_node", r"loaded NavQ \(future branch\) agent from ", 180)
        qmodel = b.wait_for_line("qmodel_node", r"loaded Q-model from ", 120)
        b.wait_for_line("agent_node", r"\]: active$", 60)
        b.wait_for_line("qmodel_node", r"\]: active$", 60)
    finally:
        codes = b.stop()
    shipped = prefix / "share" / "navq_ros" / "checkpoints" / "synthetic" / "navq.pt"
    assert f"agent from {shipped};" in agent and f"Q-model from {shipped} (" in qmodel
    assert codes == {"agent_node": 0, "qmodel_node": 0}  # SIGINT: the Jazzy shutdown path


@pytest.mark.slow
def test_the_installed_cli_finds_the_shipped_configs_and_checkpoints_from_any_directory(prefix: Path, installed_env: dict[str, str],
                                                                                         tmp_path: Path, reverie_dir: Path) -> None:
    """The README's checkout paths (config/..., checkpoints/...) from a user's directory: the installed copies
    (navq_core.paths through navq_ros's resolvers); a user's own file of that name would win."""
    def navq(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "navq_core.cli", *args], capture_output=True, text=True, env=installed_env,
                              cwd=tmp_path, timeout=600)

    share = prefix / "share" / "navq_ros"
    aug = navq("augment", "--data-dir", str(reverie_dir), "--scans", "17DRP5sb8fy", "--out", "aug.json")  # default --exclude-scans-from
    assert aug.returncode == 0, aug.stderr[-2000:]
    assert f"using the installed {share / 'config' / 'agent_reverie.yaml'}" in aug.stderr
    ev = navq("eval", "--synthetic", "test_unseen", "--houses", "1", "--episodes-per-house", "1", "--checkpoint",
              "checkpoints/synthetic/baseline.pt", "--out", "p.json")
    assert ev.returncode == 0, ev.stderr[-2000:]
    assert f"using the installed {share / 'checkpoints' / 'synthetic' / 'baseline.pt'}" in ev.stderr
    uri = "package://navq_ros/checkpoints/synthetic/baseline.pt"
    by_uri = navq("eval", "--synthetic", "test_unseen", "--houses", "1", "--episodes-per-house", "1", "--checkpoint", uri, "--out", "p.json")
    assert by_uri.returncode == 0, by_uri.stderr[-2000:]
    assert json.loads(by_uri.stdout.strip().splitlines()[-1])["checkpoint"] == uri  # echoed as typed, "//" kept
    bench = subprocess.run([sys.executable, "-c", "from navq_core.bench import reverie_bench_files as f; print(*f(), sep='\\n')"],
                           capture_output=True, text=True, env=installed_env, cwd=tmp_path, timeout=120)  # `navq bench train --reverie-dir`'s
    assert bench.returncode == 0, bench.stderr[-2000:]
    assert bench.stdout.split() == [str(share / "config" / "agent_reverie.yaml"), str(share / "checkpoints" / "reverie_text" / "qmodel.pt")]
    missing = navq("eval", "--synthetic", "test_unseen", "--checkpoint", "checkpoints/synthetic/nothing.pt", "--out", "p.json")
    assert missing.returncode != 0 and "checkpoints/synthetic/nothing.pt: checkpoint file not found" in missing.stderr


@pytest.mark.slow
def test_ros_commands_take_checkout_paths_from_any_directory(prefix: Path, installed_env: dict[str, str], tmp_path: Path) -> None:
    """navq_core.paths' one rule in every ROS command: a checkout path (config/..., checkpoints/...)
    that the working directory lacks is the installed copy, the nodes get that file, and the log says so."""
    import signal
    import time

    share = prefix / "share" / "navq_ros"
    navq = str(Path(sys.prefix) / "bin" / "navq")  # the installed entry point, as a user runs it
    ckpt, params = "checkpoints/synthetic/baseline.pt", "config/navq.yaml"
    used = (f"using the installed {share / 'checkpoints' / 'synthetic' / 'baseline.pt'}", f"using the installed {share / 'config' / 'navq.yaml'}")

    def run(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([navq, *args], capture_output=True, text=True, env=installed_env, cwd=tmp_path, timeout=600)

    for args in (("demo", "--episodes", "1", "--no-rrd", "--checkpoint", ckpt, "--params", params),
                 ("soak", "--episodes", "2", "--houses", "1", "--warmup", "0", "--checkpoint", ckpt, "--params", params),
                 ("robot-demo", "--episodes", "1", "--speed", "20", "--checkpoint", ckpt, "--params", params),
                 ("bench", "ros", "--ros-episodes", "1", "--checkpoint", ckpt)):
        proc = run(*args)
        assert proc.returncode == 0, (args, proc.stdout[-2000:], proc.stderr[-3000:])
        assert used[0] in proc.stderr, (args, proc.stderr[-3000:])
        if "--params" in args:
            assert used[1] in proc.stderr, (args, proc.stderr[-3000:])
    # navq launch hands the nodes the installed file, not the relative path
    proc = subprocess.Popen([navq, "launch", "--nodes", "agent_node", "--checkpoint", ckpt, "--params", params], env=installed_env,
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=default_sigint)
    family: list = []
    try:
        out = []
        reader = __import__("threading").Thread(target=lambda: out.extend(proc.stdout), daemon=True)
        reader.start()
        deadline = time.monotonic() + 180
        while not any("]: active" in ln for ln in out):
            assert proc.poll() is None and time.monotonic() < deadline, ("".join(out)[-3000:], proc.stderr.read() if proc.poll() is not None else "")
            time.sleep(0.2)
        family = descendants(proc)  # its nodes, killed too should it die first
        proc.send_signal(signal.SIGINT)
        proc.wait(60)
    finally:
        kill_tree(proc, family)  # a failed test leaves no launch behind (its agent would answer the next test's episodes)
    reader.join(5)
    err = proc.stderr.read()
    assert used[0] in err and used[1] in err, err[-3000:]
    assert any(f"agent from {share / 'checkpoints' / 'synthetic' / 'baseline.pt'}" in ln for ln in out), "".join(out)[-3000:]
