"""Bring-up without ros2 launch: navq's nodes as child processes, one params file.

:func:`node_specs` writes each node's command line (``python -m <its module> --ros-args
--params-file FILE ...``, the modules of :mod:`navq_ros.entry_points`), :func:`launch_specs`
adds the overlay a ``--checkpoint`` asks for, and :class:`navq_core.process.Bringup` runs
them. :func:`run` is ``navq launch``: it returns when you press Ctrl-C (exit 0 once
everything stopped) or when a node dies, in which case it stops the others and reports the
failure.

Example::

    with Bringup(node_specs(["sim_node", "qmodel_node", "agent_node"], [Path("config/navq.yaml")])) as b:
        b.wait_for_line("agent_node", "active", timeout=60)
        ...
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import yaml

from navq_core.errors import CommandInterrupted, NavqInputError
from navq_core.observations import SIGHTLINE, parse_observations
from navq_core.observations.duet import open_clip_model, parse_image_record
from navq_core.process import Bringup, NodeSpec
from navq_core.paths import resolve
from navq_ros.entry_points import BRINGUP, NODES as NODE_MODULES, ROBOT_NODES
from navq_ros.isolation import normalize_namespace

NODES = BRINGUP  # navq launch's default bring-up
EPISODE_SOURCES = ("sim_node", "map_bridge_node")  # the nodes that start episodes (Instruction.source)
ALL_NODES = tuple(NODE_MODULES)
DEFAULT_PARAMS = "package://navq_ros/config/navq.yaml"  # share/navq_ros/config/navq.yaml (navq_ros.share)
READY_LINES = {  # what each node logs once it serves: navq launch says "up" after all of them
    "sim_node": r"\]: ready: ",
    "map_bridge_node": r"\]: ready: ",
    "qmodel_node": r"\]: active$",  # with autostart; without, it waits for its lifecycle transitions
    "agent_node": r"\]: active$",
    "fake_robot_node": r"\]: in \S+ at ",
}
READY_TIMEOUT_S = 180.0  # three processes importing torch and loading models on 2 busy cores
READY_POLL_S = 0.5


def default_params_file() -> Path:
    """navq_ros's config/navq.yaml: the installed one (a source checkout's own: see navq_ros.share)."""
    return resolve(DEFAULT_PARAMS)


def params_key(node: str) -> str:
    """A params file's key for ``node`` in any namespace (``/**/node``: rcl matches a bare
    ``node`` key in the root namespace only, so it would not reach ``/robot1/node``); a
    fully-qualified ``/robot1/node`` stays as it is."""
    return node if node.startswith("/") else f"/**/{node}"


def overlay_params(path: Path, overrides: Mapping[str, Mapping[str, object]]) -> Path:
    """Write ``{node: {name: value}}`` as a params file (it goes after the main one, so it wins)."""
    data = {params_key(node): {"ros__parameters": dict(values)} for node, values in overrides.items() if values}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(data, sort_keys=True))
    return path


def node_specs(nodes: Iterable[str], params_files: Sequence[Path], extra_ros_args: Sequence[str] = (),
               namespace: str = "") -> list[NodeSpec]:
    """The command lines of navq nodes with the given params files (later files win), in
    ``namespace`` (every topic, service and parameter of theirs is relative, so it lands under it)."""
    namespace = normalize_namespace(namespace)
    if namespace:
        extra_ros_args = ["-r", f"__ns:={namespace}", *extra_ros_args]
    specs = []
    for name in nodes:
        if name not in ALL_NODES:
            raise NavqInputError(f"unknown node {name!r}; choose from {list(ALL_NODES)}", "--nodes")
        argv = [sys.executable, "-m", NODE_MODULES[name], "--ros-args"]
        for f in params_files:
            if not Path(f).is_file():
                raise NavqInputError("params file not found", f)
            argv += ["--params-file", str(f)]
        specs.append(NodeSpec(name, tuple(argv + list(extra_ros_args))))
    return specs



def launch_specs(params: Path | None, checkpoint: str | None, nodes: Sequence[str], overlay_dir: Path,
                 overrides: Mapping[str, Mapping[str, object]] | None = None, namespace: str = "") -> list[NodeSpec]:
    """The node commands of ``navq launch`` / ``navq demo``: the params file plus an overlay.

    ``checkpoint`` sets agent_node's and qmodel_node's checkpoint, and sim_node's encoder to
    the checkpoint's (the view features must be in the space the agent was trained in).
    agent_node's ``episode_sources`` become the episode sources among ``nodes`` (if any).
    """
    extra: dict[str, dict[str, object]] = {name: dict((overrides or {}).get(name, {})) for name in ALL_NODES}
    if checkpoint is not None:
        checkpoint = resolve(checkpoint)  # navq_core.paths' one rule: the nodes get the file it found
        extra["agent_node"]["checkpoint"] = str(checkpoint.absolute())
        extra["qmodel_node"]["checkpoint"] = str(checkpoint.absolute())
        encoder, observations, image = _observations_record(checkpoint)
        extra["sim_node"].setdefault("encoder", encoder)
        extra["sim_node"].setdefault("reverie.observations", observations)
        if image:  # an image agent (duet:<model>:<width>): the files stay the user's (reverie.view_features / object_features)
            model, width = parse_image_record(image, checkpoint)
            extra["sim_node"].setdefault("reverie.view_model", model)
            extra["sim_node"].setdefault("reverie.view_feat_dim", width)
            bridge, clip = extra["map_bridge_node"], open_clip_model(model)
            if clip is not None and bridge.setdefault("mode", "clip") == "clip":  # a robot makes clip-* rows with that CLIP
                bridge.setdefault("clip.model", clip)
                bridge.setdefault("view_text_encoder", encoder)  # the views' texts are its Q-space
        extra["map_bridge_node"].setdefault("encoder", encoder)
        if observations.startswith(f"{SIGHTLINE}:"):  # a detector's labels then stop at the checkpoint's range
            model = parse_observations(observations)
            extra["map_bridge_node"].setdefault("sight_range_m", model.sight_range_m)
            if model.distance_words:  # and write the phrase the agent was trained on
                extra["map_bridge_node"].setdefault("distance_words", True)
    brought_up = [name for name in EPISODE_SOURCES if name in nodes]
    if brought_up:  # the agent takes episodes from the source this bring-up starts (navq_ros.sources)
        extra["agent_node"].setdefault("episode_sources", brought_up)
    files = [resolve(params) if params is not None else default_params_file()]
    if any(extra.values()):
        files.append(overlay_params(overlay_dir / "navq_overrides.yaml", extra))
    return node_specs(nodes, files, namespace=namespace)


def checkpoint_encoder(path: str | Path) -> str:
    """The text encoder spec an agent checkpoint was trained with."""
    return checkpoint_observations(path)[0]


def checkpoint_observations(path: str | Path) -> tuple[str, str]:
    """(text encoder spec, observation model) an agent checkpoint was trained with (older checkpoints: bbox)."""
    return _observations_record(path)[:2]


def _observations_record(path: str | Path) -> tuple[str, str, str]:
    """checkpoint_observations and the image observations ("" for a text agent), from one load."""
    from navq_core.checkpoints import AGENT_KIND, load_checkpoint

    extra = load_checkpoint(path, AGENT_KIND).extra or {}  # load_checkpoint applies navq_core.paths' rule
    if not extra.get("encoder"):
        raise NavqInputError("agent checkpoint names no text encoder", path)
    return str(extra["encoder"]), parse_observations(extra.get("observations")).name, str(extra.get("image_observations", ""))


def wait_until_ready(bringup: Bringup, stop: threading.Event, timeout: float = READY_TIMEOUT_S) -> list[str]:
    """Wait until every node has logged its READY_LINES line; returns those that did not within
    ``timeout`` (or before ``stop`` or a node's exit, which Bringup.wait then reports)."""
    end = time.monotonic() + timeout
    pending = [name for name in bringup.specs if name in READY_LINES]
    while pending and not stop.is_set() and time.monotonic() < end:
        name = pending[0]
        try:
            bringup.wait_for_line(name, READY_LINES[name], READY_POLL_S)
            pending.pop(0)
        except TimeoutError:
            continue
        except RuntimeError:  # it exited: Bringup.wait says so
            break
    return pending


def run(params: Path | None, checkpoint: str | None, nodes: Sequence[str], overlay_dir: Path, namespace: str = "") -> dict:
    """``navq launch``: run the nodes until Ctrl-C or until one dies.

    Raises:
        NavqInputError: a node exited on its own (its status and last lines are in the message).
    """
    specs = launch_specs(params, checkpoint, nodes, overlay_dir, namespace=namespace)
    bringup = Bringup(specs)
    stop = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    dead = None
    interrupted = False
    try:
        bringup.start()
        try:
            starting = wait_until_ready(bringup, stop)
            names = ", ".join(s.name for s in specs) + (f" in {normalize_namespace(namespace)}" if namespace else "")
            print(f"navq launch: {names} up; Ctrl-C stops them" if not starting else
                  f"navq launch: {names} started, {', '.join(starting)} not ready after {READY_TIMEOUT_S:g} s; Ctrl-C stops them",
                  flush=True)
            dead = bringup.wait(stop)
        except KeyboardInterrupt:
            interrupted = True
    finally:
        signal.signal(signal.SIGTERM, previous)
        try:
            codes = bringup.stop()
        except KeyboardInterrupt:  # a second Ctrl-C: no more patience
            codes = bringup.stop(timeout=0.5)
    if dead is not None:
        name, rc = dead
        tail = bringup.tail(name, rc)
        raise NavqInputError(f"{name} exited with status {rc}; stopped the others (last output: {tail})")
    bringup.raise_unclean(codes)  # a node that needed SIGTERM / SIGKILL (or failed on SIGINT) is an error too
    summary = {"command": "launch", "nodes": list(bringup.specs), "namespace": normalize_namespace(namespace), "exit_codes": codes}
    if interrupted:  # Ctrl-C: the usual end of a launch, and navq's one exit story (exit 130, "interrupted": true)
        raise CommandInterrupted(summary)
    return summary  # SIGTERM (a service manager's stop)


__all__ = ["ALL_NODES", "NODES", "ROBOT_NODES", "checkpoint_encoder", "default_params_file", "launch_specs", "node_specs", "overlay_params", "run"]
