"""Bring-up without ros2 launch: the nodes as child processes, one params file.

:class:`Bringup` starts each node as its own process (``python -m navq_ros.nodes.<node>
--ros-args --params-file FILE ...``), streams every output line with a ``[node]`` prefix,
and stops them cleanly: SIGINT first (rclpy's shutdown path), SIGTERM after
``stop_timeout`` seconds, SIGKILL as the last resort. :func:`run` is ``navq launch``: it
returns when you press Ctrl-C (exit 0 once everything stopped) or when a node dies, in
which case it stops the others and reports the failure.

Children get their own session, so a terminal's Ctrl-C reaches only the launcher, which
then shuts the nodes down in order instead of all of them racing.

Example::

    with Bringup(node_specs(["sim_node", "qmodel_node", "agent_node"], [Path("config/navq.yaml")])) as b:
        b.wait_for_line("agent_node", "active", timeout=60)
        ...
"""

from __future__ import annotations

import logging
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from navq_core.errors import NavqInputError

log = logging.getLogger(__name__)

NODES = ("sim_node", "qmodel_node", "agent_node")  # navq launch's default bring-up
ROBOT_NODES = ("map_bridge_node", "fake_robot_node")  # the robot path (navq robot-demo)
ALL_NODES = (*NODES, *ROBOT_NODES)
STOP_TIMEOUT_S = 10.0  # SIGINT -> SIGTERM
KILL_TIMEOUT_S = 3.0  # SIGTERM -> SIGKILL
POLL_S = 0.1
LINES_KEPT = 5000  # per node, for wait_for_line and tests

Sink = Callable[[str, str], None]  # (node name, line)


def print_sink(name: str, line: str) -> None:
    """The default output: ``[name] line`` on stdout."""
    print(f"[{name}] {line}", flush=True)


@dataclass(frozen=True)
class NodeSpec:
    """One child process: a name for its output prefix and the command line."""

    name: str
    argv: tuple[str, ...]


def default_params_file() -> Path:
    """config/navq.yaml of a source checkout, else the installed share/navq_ros/config/navq.yaml."""
    here = Path(__file__).resolve().parents[1] / "config" / "navq.yaml"
    if here.is_file():
        return here
    from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

    # The venv installed from PyPI wheels is its own ROS prefix; nothing sources a setup
    # script there, so look in this interpreter's prefix when no workspace is sourced.
    os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    try:
        return Path(get_package_share_directory("navq_ros")) / "config" / "navq.yaml"
    except PackageNotFoundError:
        raise NavqInputError("no params file: pass --params (config/navq.yaml of a navq checkout)") from None


def overlay_params(path: Path, overrides: Mapping[str, Mapping[str, object]]) -> Path:
    """Write ``{node: {name: value}}`` as a params file (it goes after the main one, so it wins)."""
    data = {node: {"ros__parameters": dict(values)} for node, values in overrides.items() if values}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(data, sort_keys=True))
    return path


def node_specs(nodes: Iterable[str], params_files: Sequence[Path], extra_ros_args: Sequence[str] = ()) -> list[NodeSpec]:
    """The command lines of navq nodes with the given params files (later files win)."""
    specs = []
    for name in nodes:
        if name not in ALL_NODES:
            raise NavqInputError(f"unknown node {name!r}; choose from {list(ALL_NODES)}", "--nodes")
        argv = [sys.executable, "-m", f"navq_ros.nodes.{name}", "--ros-args"]
        for f in params_files:
            if not Path(f).is_file():
                raise NavqInputError("params file not found", f)
            argv += ["--params-file", str(f)]
        specs.append(NodeSpec(name, tuple(argv + list(extra_ros_args))))
    return specs


@dataclass
class _Child:
    spec: NodeSpec
    proc: subprocess.Popen
    reader: threading.Thread
    lines: deque = field(default_factory=lambda: deque(maxlen=LINES_KEPT))
    expected_exit: bool = False


class Bringup:
    """Start, watch and stop a set of node processes.

    Args:
        specs: the processes.
        env: extra environment variables for the children.
        sink: where each output line goes (default: printed with a prefix).
        stop_timeout: seconds between SIGINT and SIGTERM when stopping.
    """

    def __init__(self, specs: Sequence[NodeSpec], *, env: Mapping[str, str] | None = None, sink: Sink | None = print_sink,
                 stop_timeout: float = STOP_TIMEOUT_S, cwd: str | Path | None = None) -> None:
        names = [s.name for s in specs]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate node names {names}")
        self.specs = {s.name: s for s in specs}
        self.env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        self.sink = sink
        self.stop_timeout = stop_timeout
        self.cwd = cwd
        self.children: dict[str, _Child] = {}
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)

    # ------------------------------------------------------------------ start
    def start(self) -> Bringup:
        for name in self.specs:
            self.start_node(name)
        return self

    def start_node(self, name: str) -> None:
        """(Re)start one node; its earlier output is kept."""
        spec = self.specs[name]
        old = self.children.get(name)
        if old is not None and old.proc.poll() is None:
            raise RuntimeError(f"{name} is still running (pid {old.proc.pid})")
        proc = subprocess.Popen(list(spec.argv), stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                env=self.env, cwd=self.cwd, start_new_session=True, text=True, errors="replace", bufsize=1)
        lines = old.lines if old is not None else deque(maxlen=LINES_KEPT)
        reader = threading.Thread(target=self._read, args=(name, proc, lines), name=f"read-{name}", daemon=True)
        self.children[name] = _Child(spec, proc, reader, lines)
        reader.start()
        log.debug("started %s (pid %d): %s", name, proc.pid, " ".join(spec.argv))

    def _read(self, name: str, proc: subprocess.Popen, lines: deque) -> None:
        for raw in proc.stdout:
            line = raw.rstrip("\n")
            with self._cond:
                lines.append(line)
                self._cond.notify_all()
            if self.sink is not None:
                self.sink(name, line)
        proc.stdout.close()

    # ------------------------------------------------------------------ watch
    def output(self, name: str) -> list[str]:
        with self._lock:
            return list(self.children[name].lines)

    def wait_for_line(self, name: str, pattern: str, timeout: float, after: int = 0) -> str:
        """Block until a line of ``name`` (from index ``after`` on) matches the regex ``pattern``.

        Raises:
            TimeoutError: no such line in time.
            RuntimeError: the node exited first.
        """
        rx = re.compile(pattern)
        end = time.monotonic() + timeout
        with self._cond:
            while True:
                lines = list(self.children[name].lines)[after:]
                hit = next((ln for ln in lines if rx.search(ln)), None)
                if hit is not None:
                    return hit
                if self.children[name].proc.poll() is not None and not self.children[name].reader.is_alive():
                    raise RuntimeError(f"{name} exited ({self.children[name].proc.returncode}) before printing /{pattern}/")
                left = end - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"{name} printed no line matching /{pattern}/ in {timeout:g} s")
                self._cond.wait(min(left, POLL_S))

    def failed(self) -> tuple[str, int] | None:
        """(name, exit status) of a node that exited on its own, if any."""
        for name, child in self.children.items():
            rc = child.proc.poll()
            if rc is not None and not child.expected_exit:
                return name, rc
        return None

    def check(self) -> None:
        """Raise NavqInputError naming a node that exited on its own, with its status and last lines
        (the ``check`` callback of EpisodeDriver's waits)."""
        dead = self.failed()
        if dead is not None:
            raise NavqInputError(f"{dead[0]} exited with status {dead[1]}: {' | '.join(self.output(dead[0])[-3:])}")

    def wait(self, stop_event: threading.Event | None = None) -> tuple[str, int] | None:
        """Block until a node exits on its own (returned) or ``stop_event`` is set (None)."""
        while stop_event is None or not stop_event.is_set():
            dead = self.failed()
            if dead is not None:
                return dead
            time.sleep(POLL_S)
        return None

    # ------------------------------------------------------------------ stop
    def stop_node(self, name: str, sig: int = signal.SIGINT, timeout: float | None = None) -> int | None:
        """Stop one node on purpose (``sig`` first, escalating); returns its exit status."""
        child = self.children[name]
        child.expected_exit = True
        return self._stop([child], sig, self.stop_timeout if timeout is None else timeout)[name]

    def stop(self, timeout: float | None = None) -> dict[str, int | None]:
        """Stop every node: SIGINT, then SIGTERM, then SIGKILL. Returns the exit statuses."""
        children = list(self.children.values())
        for child in children:
            child.expected_exit = True
        return self._stop(children, signal.SIGINT, self.stop_timeout if timeout is None else timeout)

    def _stop(self, children: list[_Child], sig: int, timeout: float) -> dict[str, int | None]:
        steps = [(sig, timeout)] + [(s, KILL_TIMEOUT_S) for s in (signal.SIGTERM, signal.SIGKILL) if s != sig]
        if sig == signal.SIGKILL:
            steps = [(signal.SIGKILL, KILL_TIMEOUT_S)]
        for s, wait_s in steps:
            alive = [c for c in children if c.proc.poll() is None]
            if not alive:
                break
            for c in alive:
                if s != sig:
                    log.warning("%s did not stop; sending %s", c.spec.name, signal.Signals(s).name)
                try:
                    c.proc.send_signal(s)
                except ProcessLookupError:
                    pass
            end = time.monotonic() + wait_s
            while time.monotonic() < end and any(c.proc.poll() is None for c in alive):
                time.sleep(0.05)
        for c in children:
            c.reader.join(timeout=2.0)
        return {c.spec.name: c.proc.poll() for c in children}

    def __enter__(self) -> Bringup:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def launch_specs(params: Path | None, checkpoint: str | None, nodes: Sequence[str], overlay_dir: Path,
                 overrides: Mapping[str, Mapping[str, object]] | None = None) -> list[NodeSpec]:
    """The node commands of ``navq launch`` / ``navq demo``: the params file plus an overlay.

    ``checkpoint`` sets agent_node's and qmodel_node's checkpoint, and sim_node's encoder to
    the checkpoint's (the view features must be in the space the agent was trained in).
    """
    extra: dict[str, dict[str, object]] = {name: dict((overrides or {}).get(name, {})) for name in ALL_NODES}
    if checkpoint is not None:
        extra["agent_node"]["checkpoint"] = str(checkpoint)
        extra["qmodel_node"]["checkpoint"] = str(checkpoint)
        encoder = checkpoint_encoder(checkpoint)
        extra["sim_node"].setdefault("encoder", encoder)
        extra["map_bridge_node"].setdefault("encoder", encoder)
    files = [params or default_params_file()]
    if any(extra.values()):
        files.append(overlay_params(overlay_dir / "navq_overrides.yaml", extra))
    return node_specs(nodes, files)


def checkpoint_encoder(path: str | Path) -> str:
    """The text encoder spec an agent checkpoint was trained with."""
    from navq_core.checkpoints import AGENT_KIND
    from navq_core.checkpoints import load_checkpoint

    ckpt = load_checkpoint(path, AGENT_KIND)
    encoder = (ckpt.extra or {}).get("encoder")
    if not encoder:
        raise NavqInputError("agent checkpoint names no text encoder", path)
    return str(encoder)


def run(params: Path | None, checkpoint: str | None, nodes: Sequence[str], overlay_dir: Path) -> dict:
    """``navq launch``: run the nodes until Ctrl-C or until one dies.

    Raises:
        NavqInputError: a node exited on its own (its status and last lines are in the message).
    """
    specs = launch_specs(params, checkpoint, nodes, overlay_dir)
    bringup = Bringup(specs)
    stop = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    dead = None
    try:
        bringup.start()
        print(f"navq launch: {', '.join(s.name for s in specs)} up; Ctrl-C stops them", flush=True)
        try:
            dead = bringup.wait(stop)
        except KeyboardInterrupt:
            pass
    finally:
        signal.signal(signal.SIGTERM, previous)
        try:
            codes = bringup.stop()
        except KeyboardInterrupt:  # a second Ctrl-C: no more patience
            codes = bringup.stop(timeout=0.5)
    if dead is not None:
        name, rc = dead
        tail = " | ".join(bringup.output(name)[-3:])
        raise NavqInputError(f"{name} exited with status {rc}; stopped the others (last output: {tail})")
    return {"command": "launch", "nodes": list(bringup.specs), "exit_codes": codes}


__all__ = ["ALL_NODES", "NODES", "ROBOT_NODES", "Bringup", "NodeSpec", "checkpoint_encoder", "default_params_file", "launch_specs", "node_specs",
           "overlay_params", "print_sink", "run"]
