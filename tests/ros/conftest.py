"""Fixtures of the ROS tests: an isolated DDS domain, small random-init checkpoints, bring-ups.

Every test here drives real processes over real DDS on loopback. The checkpoints are
random-init models of the default (CPU) size with the hash text encoder, so nothing needs
a model download or a trained file.
"""

from __future__ import annotations

import os
import sys
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import pytest

from navq_core.process import LineLog  # noqa: F401  (the ROS tests import it from here)
from navq_ros.isolation import claim_free_domain

REPO = Path(__file__).resolve().parents[2]
SPLIT = "val_unseen"
HOUSES = 2
EPISODES_PER_HOUSE = 2
MAX_SEEDS = 16  # random inits tried for a checkpoint whose episodes end both ways
LONG_EPISODE = 8  # viewpoints: the Q-model kill test needs an episode that goes on for a while
STARTUP_S = 120.0  # three processes importing torch on 2 busy cores
# A sourced workspace (or a test install) goes before the venv, which is the ROS prefix itself.
OUTER_AMENT_PREFIX_PATH = os.environ.get("AMENT_PREFIX_PATH", "")


def default_sigint() -> None:
    """A child's ``preexec_fn``: SIGINT as a terminal leaves it, for a test's Ctrl-C. A shell's
    background job (``make test &``) starts with SIGINT ignored, and children inherit that
    (Python then never raises KeyboardInterrupt: measured, a `navq launch` that ignored Ctrl-C
    and outlived its test, on the next test's DDS domain)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)


def kill_tree(proc, family: list | None = None) -> None:
    """SIGKILL ``proc`` and every process under it, now or in ``family`` (the descendants taken
    while it ran: a `navq launch` that died leaves its nodes, in sessions of their own, behind),
    so that a failed test leaves nothing on its DDS domain. Never raises."""
    import psutil

    procs = list(family or [])
    try:
        parent = psutil.Process(proc.pid)
        procs += [*parent.children(recursive=True), parent]
    except psutil.NoSuchProcess:
        pass
    for p in procs:
        try:
            p.kill()
        except psutil.NoSuchProcess:
            pass
    try:
        proc.wait(10)
    except Exception:  # noqa: BLE001 (a finally's cleanup must not hide the test's failure)
        pass


def descendants(proc) -> list:
    """The processes under ``proc`` now (for :func:`kill_tree` after it is gone)."""
    import psutil

    try:
        return psutil.Process(proc.pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []


@pytest.fixture(scope="session")
def ros_env(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, str]]:
    """Environment of this process and of every node it starts: own domain, loopback, temp logs."""
    base = tmp_path_factory.mktemp("ros")
    domain, lock = claim_free_domain()  # navq_ros.isolation: one no other test session or navq run here holds
    env = {
        "ROS_DOMAIN_ID": str(domain),
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        "ROS_LOG_DIR": str(base / "ros-log"),
        "NAVQ_CACHE_DIR": str(base / "navq-cache"),
        # the venv is the ROS prefix (the bootstrapper does not set it), after what was sourced
        "AMENT_PREFIX_PATH": os.pathsep.join(p for p in (OUTER_AMENT_PREFIX_PATH, sys.prefix) if p),
        "RCUTILS_COLORIZED_OUTPUT": "0",
        "OMP_NUM_THREADS": "1",
        "PYTHONPATH": os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH", "")) if p),
    }
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    yield env
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v
    lock.close()  # the domain is free for the next session


@dataclass(frozen=True)
class Checkpoints:
    navq: Path  # NavQ agent with its Q-model embedded
    baseline: Path  # history-only agent
    reference: list  # [(EpisodeRun, scored EpisodeResult)] of navq.pt by the in-process evaluator


# Fast DDS's shared-memory transport may not recover when a process dies by SIGKILL and a new
# one takes its place: the restarted node's topics match but nothing arrives
# (eProsima/Fast-DDS#5053, #5469; seen here as a restarted fake_robot_node that never got its
# initialpose in 30 s). The tests that kill nodes on purpose talk over UDP only: rmw_fastrtps
# adds shared memory whenever the discovery range is LOCALHOST (whatever
# FASTDDS_BUILTIN_TRANSPORTS says), so the range is SUBNET and the nodes' profile whitelists
# 127.0.0.1. This process may have loaded Fast DDS's profiles already (an earlier module's
# participants), so its driver gets UDP from FASTDDS_BUILTIN_TRANSPORTS, read per participant.
UDP_ONLY = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET",
            "FASTRTPS_DEFAULT_PROFILES_FILE": str(Path(__file__).with_name("fastdds_udp_loopback.xml")),
            "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"}


@pytest.fixture(scope="module")
def fault_env(ros_env: dict[str, str]) -> Iterator[dict[str, str]]:
    """ros_env plus UDP-only Fast DDS, for the nodes a module starts and for its own driver."""
    with pytest.MonkeyPatch.context() as mp:  # restores this process's environment afterwards
        for k, v in UDP_ONLY.items():
            mp.setenv(k, v)  # read by every participant created from now on (the driver's)
        yield {**ros_env, **UDP_ONLY}


def evaluate_inprocess(path: Path) -> list:
    """run_batch (greedy, batch 1: agent_node's batch size) on the test episodes, scored."""
    import torch

    from navq_core.agent.batch_runner import RolloutMode, run_batch
    from navq_core.checkpoints import load_agent
    from navq_core.agent.navq_agent import NavQAgent
    from navq_core.agent.qsource import ModelQSource
    from navq_core.encoders import make_text_encoder
    from navq_core.eval.metrics import score_episode
    from navq_core.synth import split_seeds
    from navq_core.synth.episodes import SPLIT_EPISODE_SEEDS
    from navq_core.train.agent_data import synthetic_pool

    torch.set_num_threads(1)
    bundle = load_agent(path)
    encoder = make_text_encoder(bundle.encoder)
    pool = synthetic_pool(split_seeds(SPLIT)[:HOUSES], EPISODES_PER_HOUSE, SPLIT_EPISODE_SEEDS[SPLIT], encoder, bundle.model.config.max_text_len)
    agent, q_source = NavQAgent(bundle.model), ModelQSource(bundle.qmodel)
    out = []
    with torch.no_grad():
        for spec in pool.specs():
            run = run_batch(agent, [spec], q_source, encoder, RolloutMode.GREEDY, 15)[0][0]
            out.append((run, score_episode(spec.episode, spec.scene.graph, run.trajectory, run.pred_obj_id)))
    return out


@pytest.fixture(scope="session")
def checkpoints(tmp_path_factory: pytest.TempPathFactory) -> Checkpoints:
    """Random-init checkpoints; navq.pt is the first seed whose episodes both stop and run out of budget."""
    import torch

    from navq_core.checkpoints import save_agent
    from navq_core.models.navq import NavQConfig, NavQModel
    from navq_core.models.qmodel import QModel, QModelConfig

    out = tmp_path_factory.mktemp("checkpoints")
    for seed in range(MAX_SEEDS):
        torch.manual_seed(seed)
        navq = save_agent(out / "navq.pt", NavQModel(NavQConfig()), encoder="hash", observation_space="text:hash-384",
                          q_source="model", qmodel=QModel(QModelConfig()))
        reference = evaluate_inprocess(navq)
        stops = [run.stopped for run, _ in reference]
        if any(stops) and not all(stops) and max(len(run.trajectory) for run, _ in reference) >= LONG_EPISODE:
            break
    baseline = save_agent(out / "baseline.pt", NavQModel(NavQConfig(future=False)), encoder="hash",
                          observation_space="text:hash-384", q_source="none")
    return Checkpoints(navq, baseline, reference)


def sim_overrides(**extra: object) -> dict[str, object]:
    """sim_node on the test houses with hash-encoded features."""
    return {"scene_source": "synthetic", "synthetic.split": SPLIT, "synthetic.house_offset": 0, "synthetic.num_houses": HOUSES,
            "synthetic.episodes_per_house": EPISODES_PER_HOUSE, "encoder": "hash", "decision_timeout_s": 60.0, **extra}


@pytest.fixture(scope="session")
def overlay_dir() -> Iterator[Path]:
    with tempfile.TemporaryDirectory(prefix="navq-ros-test-") as tmp:
        yield Path(tmp)




def assert_alive(*bringups) -> None:
    """Fail with the last lines of the first node that exited."""
    for bringup in bringups:
        dead = bringup.failed()
        assert dead is None, f"{dead[0]} exited ({dead[1]}): {bringup.output(dead[0])[-5:]}"


@contextmanager
def brought_up(specs, env: dict[str, str], driver_name: str, need_q_model: bool = True) -> Iterator[tuple]:
    """(bringup, driver, log) of nodes started from ``specs`` and a driver that saw them ready;
    on leaving, every node must exit 0 on SIGINT."""
    from navq_core.process import Bringup
    from navq_ros.driver import EpisodeDriver, ros_session

    log = LineLog()
    bringup = Bringup(specs, sink=log, env=env).start()
    try:
        with ros_session() as own:
            driver = own(EpisodeDriver(driver_name))
            driver.wait_ready(need_q_model, STARTUP_S, check=lambda: assert_alive(bringup))
            yield bringup, driver, log
    finally:
        codes = bringup.stop()
    assert codes == {name: 0 for name in codes}, f"not every node exited 0 on SIGINT: {codes}"
