"""``navq start-episode``: start an episode on a running bring-up and follow it to its end.

The command-line twin of ``ros2 service call /start_episode navq_msgs/srv/StartEpisode
"{text: '...'}"``, for machines without ros2cli: on a robot (map_bridge_node) it gives the
instruction text; on the simulator (sim_node) an episode index or instruction id. It waits
until the service answers, then (unless ``--no-wait``) until the episode's result arrives,
and prints that result as its one-line JSON.

Examples::

    navq start-episode --text "go to the kitchen and find the white sink"   # a robot bring-up
    navq start-episode --index 3                                           # sim_node's fourth episode
    navq start-episode --text "..." --no-wait --timeout 30
    navq start-episode --namespace robot1 --text "..."                     # a bring-up in /robot1 (navq launch --namespace)

Use the same ROS_DOMAIN_ID (and discovery settings) as the nodes.
"""

from __future__ import annotations

import argparse

from navq_ros.commands import require_ros

DEFAULT_TIMEOUT_S = 60.0  # for the service to answer (nodes still loading their models)
DEFAULT_EPISODE_TIMEOUT_S = 600.0  # for the result: a real robot drives between waypoints


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("start-episode", help="start an episode on running nodes (a robot: --text) and wait for its result",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--text", default="", help="the instruction (required by map_bridge_node; sim_node uses its dataset's)")
    p.add_argument("--index", type=int, default=-1, help="sim_node: the episode index (default -1: the next one)")
    p.add_argument("--instr-id", default="", help="sim_node: the episode with this instruction id")
    p.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT_S, help=f"seconds to wait for the service to accept (default {DEFAULT_TIMEOUT_S:g})")
    p.add_argument("--episode-timeout", type=float, default=DEFAULT_EPISODE_TIMEOUT_S,
                   help=f"seconds to wait for the episode's result (default {DEFAULT_EPISODE_TIMEOUT_S:g})")
    p.add_argument("--no-wait", action="store_true", help="return once the episode has started")
    p.add_argument("--namespace", default="", help="the nodes' namespace (navq launch --namespace, namespace:=), e.g. robot1")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> dict:
    from navq_core.errors import NavqInputError

    require_ros()
    if args.timeout <= 0 or args.episode_timeout <= 0:
        raise NavqInputError("--timeout and --episode-timeout must be > 0", "navq start-episode")
    from navq_ros.driver import EpisodeDriver, ros_session
    from navq_ros.isolation import normalize_namespace

    namespace = normalize_namespace(args.namespace) or "/"
    with ros_session() as own:
        driver = own(EpisodeDriver("navq_start_episode", watch_observations=False, namespace=namespace))
        try:
            response = driver.start_episode(args.index, args.instr_id, args.timeout, text=args.text)
        except TimeoutError as err:
            raise NavqInputError(f"{err} (are the nodes up on this ROS_DOMAIN_ID?)", "start_episode") from None
        summary = {"command": "start-episode", "episode_id": response.episode_id, "instr_id": response.instr_id,
                   "message": response.message}
        if args.no_wait:
            return summary
        trace = driver.trace(response.episode_id)
        if not driver.spin_until(lambda: trace.result is not None, args.episode_timeout):
            raise NavqInputError(f"episode {response.episode_id} did not end within {args.episode_timeout:g} s", "episode_result")
        r = trace.result
        summary.update({"outcome": r.outcome, "trajectory": list(r.trajectory), "pred_object_id": r.pred_object_id,
                        "steps": len(trace.steps)})
        return summary
