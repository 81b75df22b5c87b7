"""A colcon workspace, built and run the way a ROS developer does (README, "colcon").

``colcon build --paths <repo>/msgs_spec <repo>`` with the venv as the ROS underlay
(``AMENT_PREFIX_PATH``), then ``source install/setup.bash`` (its environment taken with
``env -0``) and an episode through the installed sim_node and agent_node, started from a
temporary directory with this checkout nowhere on PYTHONPATH: the code, the params and the
shipped history-only checkpoint (``package://navq_ros/...``) all come from ``install/``.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

pytest.importorskip("navq_msgs", reason="navq_msgs is not built into this environment (run `make setup`)")


from conftest import REPO, STARTUP_S, LineLog  # noqa: E402
from navq_core.process import Bringup, NodeSpec  # noqa: E402
from navq_ros.driver import EpisodeDriver, ros_session  # noqa: E402

VENV_BIN = Path(sys.prefix) / "bin"
BUILD_TIMEOUT_S = 600
SITE = Path("lib") / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
CHECKPOINT = "package://navq_ros/checkpoints/synthetic/baseline.pt"  # shipped; history-only (q_source none)

pytestmark = [pytest.mark.slow, pytest.mark.skipif(not (VENV_BIN / "colcon").is_file(), reason="colcon is not installed (requirements/dev.txt)")]


def _outside_repo(env: dict[str, str]) -> dict[str, str]:
    """``env`` without this checkout on PYTHONPATH; the venv alone as the ROS underlay, its bin first on PATH."""
    env = {**env, "AMENT_PREFIX_PATH": sys.prefix, "PATH": f"{VENV_BIN}{os.pathsep}{env.get('PATH', '')}"}
    env.pop("PYTHONPATH", None)
    return env


@pytest.fixture(scope="module")
def workspace(ros_env, tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, dict[str, str]]]:
    """(workspace, the environment of ``source install/setup.bash``) after a colcon build of both packages."""
    ws = tmp_path_factory.mktemp("navq_ws")
    base = _outside_repo({**os.environ, **ros_env, "COLCON_HOME": str(ws / ".colcon")})
    build = subprocess.run(
        ["colcon", "build", "--paths", str(REPO / "msgs_spec"), str(REPO),
         "--cmake-args", "-DBUILD_TESTING=OFF", f"-DPython3_EXECUTABLE={sys.executable}"],
        cwd=ws, env=base, capture_output=True, text=True, timeout=BUILD_TIMEOUT_S)
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    assert "2 packages finished" in build.stdout, build.stdout[-2000:]
    sourced = subprocess.run(["bash", "-c", "source install/setup.bash && env -0"], cwd=ws, env=base, capture_output=True, timeout=60)
    assert sourced.returncode == 0, sourced.stderr.decode(errors="replace")
    env = dict(line.split("=", 1) for line in sourced.stdout.decode().split("\0") if "=" in line)
    yield ws, env


def test_the_sourced_environment_is_the_install(workspace) -> None:
    ws, env = workspace
    install = ws / "install"
    paths = [Path(p) for p in env["PYTHONPATH"].split(os.pathsep) if p]
    assert install / "navq_ros" / SITE in paths and install / "navq_msgs" / SITE in paths
    assert all(REPO not in (p, *p.parents) for p in paths), paths  # this checkout is not on it
    assert env["AMENT_PREFIX_PATH"].split(os.pathsep)[:1] == [str(install / "navq_ros")]
    share = install / "navq_ros" / "share" / "navq_ros"
    assert (share / "config" / "navq.yaml").is_file() and (share / "checkpoints" / "synthetic" / "baseline.pt").is_file()
    probe = subprocess.run([sys.executable, "-c", "import navq_core, navq_ros, navq_ros.share as s; print(navq_ros.__file__); "
                            "print(navq_core.__file__); print(s.resolve('package://navq_ros/config/navq.yaml'))"],
                           cwd=ws.parent, env=env, capture_output=True, text=True, timeout=60)
    assert probe.returncode == 0, probe.stderr
    ros_file, core_file, params = (Path(line) for line in probe.stdout.split())
    assert install / "navq_ros" / SITE in ros_file.parents and install / "navq_ros" / SITE in core_file.parents
    assert params == share / "config" / "navq.yaml"


def test_an_episode_runs_through_the_colcon_install(workspace, tmp_path: Path) -> None:
    ws, env = workspace
    exe = ws / "install" / "navq_ros" / "lib" / "navq_ros"
    log = LineLog()
    specs = [NodeSpec("sim_node", (str(exe / "sim_node"), "--ros-args", "-p", "synthetic.num_houses:=1")),
             NodeSpec("agent_node", (str(exe / "agent_node"), "--ros-args", "-p", f"checkpoint:={CHECKPOINT}"))]
    bringup = Bringup(specs, sink=log, env=env, cwd=tmp_path).start()  # cwd: nothing of navq here
    try:
        with ros_session() as own:
            driver = own(EpisodeDriver("colcon_test_driver"))
            driver.wait_ready(False, STARTUP_S, check=_alive(bringup))
            trace = driver.run_episode(index=0, timeout=120.0, check=_alive(bringup))
    finally:
        codes = bringup.stop()
    shipped = ws / "install" / "navq_ros" / "share" / "navq_ros" / "checkpoints" / "synthetic" / "baseline.pt"
    assert any(f"loaded history-only agent from {shipped};" in line for line in log.of("agent_node")), log.of("agent_node")[-5:]
    result = trace.result
    assert result.outcome in ("stopped", "budget") and len(result.trajectory) >= 1 and result.step >= 1
    assert all(s.decision is not None for s in trace.steps[: result.step])  # every applied step was agent_node's
    assert codes == {"sim_node": 0, "agent_node": 0}


def _alive(bringup: Bringup):
    def check() -> None:
        dead = bringup.failed()
        assert dead is None, f"{dead[0]} exited ({dead[1]}): {bringup.output(dead[0])[-5:]}"
    return check


def test_colcon_is_where_the_readme_says() -> None:
    """The README's colcon section runs what this file runs."""
    text = (REPO / "README.md").read_text()
    section = text[text.index("### colcon"):]
    section = section[: section.index("\n#", 1)]
    for fragment in ("colcon build --paths <repo>/msgs_spec <repo> --cmake-args -DBUILD_TESTING=OFF -DPython3_EXECUTABLE=",
                     "AMENT_PREFIX_PATH=", "source install/setup.bash", "synthetic.num_houses:=1", f"checkpoint:={CHECKPOINT}",
                     "lib/navq_ros/sim_node", "lib/navq_ros/agent_node"):
        assert fragment in section, fragment
