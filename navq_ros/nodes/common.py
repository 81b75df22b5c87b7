"""What the nodes share: ``--help``, exit statuses, the mains and the Jazzy shutdown idiom, the
lifecycle transitions of the model nodes, a warm-up input, taking a waiting message."""

from __future__ import annotations

import argparse
import faulthandler
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import rclpy
from rclpy._rclpy_pybind11 import RCLError, RMWError
from rclpy.exceptions import ParameterException
from rclpy.executors import Executor, ExternalShutdownException
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from rclpy.subscription import Subscription
from rclpy.utilities import remove_ros_args

from navq_core.agent.inputs import StepInput
from navq_core.constants import NUM_VIEWS
from navq_core.errors import NavqInputError
from navq_core.exit_bound import bound_exit
from navq_core.process import STACKS_SIGNAL
from navq_core.types import Candidate
from navq_ros.cdr import StepHead, peek_step_head
from navq_ros.params import Param, TypedParams, help_text
from navq_ros.shutdown import TeardownWatchdog, ignore_further_interrupts, interrupt_once, settle, take_cut_short, try_shutdown

EXIT_OK = 0
EXIT_FAILED = 1  # the node could not start (bad parameter, unreadable checkpoint, ...): see the log


def handle_help(args: Sequence[str] | None, name: str, summary: str, table: Sequence[Param]) -> bool:
    """Print the parameter table and return True for ``--help``; reject stray arguments.

    Only the non-ROS arguments are looked at (``--ros-args ...`` is rclpy's).
    """
    argv = remove_ros_args(list(sys.argv if args is None else args))[1:]
    parser = argparse.ArgumentParser(prog=name, add_help=False, usage=f"{name} [--help] [--ros-args ...]")
    parser.add_argument("-h", "--help", action="store_true")
    ns = parser.parse_args(argv)  # exits 2 with a usage line on anything else
    if ns.help:
        print(help_text(name, summary, table))
    return bool(ns.help)


def spin_node(args: Sequence[str] | None, name: str, doc: str, table: Sequence[Param], make: Callable[[], Node],
              on_shutdown: Callable[[Node], None] | None = None, start: Callable[[Node], None] | None = None,
              executor_for: Callable[[Node], Executor] | None = None) -> int:
    """A node's ``main``: ``--help``, init, spin until Ctrl-C, the Jazzy shutdown idiom.

    A node that cannot start (bad parameters, files or encoders: NavqInputError,
    ParameterException, OSError) logs why as fatal and gives EXIT_FAILED. ``start`` runs on
    the new node before spinning (lifecycle nodes: :func:`autostart`); ``executor_for(node)``
    gives the executor to spin in (default: rclpy's global single-threaded one).
    ``on_shutdown`` runs before the node is destroyed while the context is still up (e.g. to
    end a running episode as aborted): on exits that are not a signal's, since rclpy's signal
    handler shuts the context down itself. After Ctrl-C / SIGTERM nothing is destroyed before
    that shutdown has finished (:func:`navq_ros.shutdown.settle`). The teardown, and the
    process's exit after this returns, are each bounded (:mod:`navq_ros.shutdown`): it is a
    process's main, to be returned from and exited with.
    """
    if handle_help(args, name, doc.split("\n\n")[1], table):
        return EXIT_OK
    faulthandler.enable()  # a crash in native code (rmw, torch) prints every thread's Python stack to stderr
    faulthandler.register(STACKS_SIGNAL, all_threads=True)  # and so does a hung node that Bringup is about to SIGKILL
    interrupt_once()  # a terminal's Ctrl-C and the launcher's forwarded SIGINT stop the node once (navq_ros/shutdown.py)
    rclpy.init(args=args)
    node = executor = None
    code = EXIT_OK
    interrupted = False
    try:
        node = make()
        if start is not None:
            start(node)
        if executor_for is None:
            rclpy.spin(node)
        else:
            executor = executor_for(node)
            executor.add_node(node)
            executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        interrupted = True
    except RuntimeError:
        if not take_cut_short():  # else Ctrl-C cut a take short: the node is stopping anyway
            code = EXIT_FAILED  # leaving with a traceback (and so exits a teardown watchdog that fires)
            raise
        interrupted = True
    except (NavqInputError, ParameterException, OSError) as err:
        rclpy.logging.get_logger(name).fatal(f"cannot start: {err}")
        code = EXIT_FAILED
    except BaseException:
        code = EXIT_FAILED
        raise
    finally:
        ignore_further_interrupts()  # the teardown is not to be interrupted: it is the stop
        with TeardownWatchdog(code):  # rmw teardown can hang, the GIL held (navq_ros/shutdown.py)
            if interrupted:
                settle()  # rclpy's signal thread may still be inside rcl_shutdown: let it finish first
            if executor is not None:
                executor.shutdown()
            if node is not None:
                if on_shutdown is not None and rclpy.ok():
                    on_shutdown(node)
                node.destroy_node()
            try_shutdown()
        bound_exit(code)  # and so can the interpreter's exit after it (the final garbage collection)
    return code


class ModelLifecycleNode(LifecycleNode):
    """A lifecycle node that loads a model in ``on_configure`` and listens while active.

    Its parameters are ``self.params.current``, a frozen ``params_cls`` built from ``table``
    (:class:`~navq_ros.params.TypedParams`; it must have an ``autostart`` field). Subclasses
    implement ``on_configure``, ``on_activate`` (create the subscriptions),
    ``_stop_listening`` (destroy them) and ``_release`` (drop the model and the lifecycle
    publishers); deactivate, cleanup and shutdown call those two.
    """

    def __init__(self, name: str, table: Sequence[Param], params_cls: type, **kwargs) -> None:
        super().__init__(name, **kwargs)
        self.params = TypedParams(self, table, params_cls)
        self._guard_change_state()

    def _guard_change_state(self) -> None:
        """A ``~/change_state`` request for a transition the current state lacks (``activate``
        while active) is refused, not fatal: rclpy 7.1's service raises RCLError there ("Transition
        is not registered"), out of the executor, and the node died (exit 1). ``ros2 lifecycle
        set`` checks first; a raw service call does not."""
        for srv in self.services:
            if srv.srv_name.endswith("/change_state"):
                inner = srv.callback

                def guarded(request, response, inner=inner):
                    try:
                        return inner(request, response)
                    except RCLError as err:
                        self.get_logger().warning(f"refused lifecycle transition {request.transition.id} "
                                                  f"{request.transition.label!r}: {err}")
                        response.success = False
                        return response

                srv.callback = guarded

    def _stop_listening(self) -> None:
        raise NotImplementedError

    def _release(self) -> None:
        raise NotImplementedError

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._stop_listening()
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._stop_listening()
        self._release()
        return super().on_shutdown(state)


def autostart(node: ModelLifecycleNode) -> None:
    """Configure and activate a lifecycle node if its ``autostart`` parameter says so.

    Raises:
        NavqInputError: configure failed (the node logged why).
    """
    if node.params.current.autostart:
        if node.trigger_configure() != TransitionCallbackReturn.SUCCESS:
            raise NavqInputError("configure failed (see the error above)", node.get_name())
        node.trigger_activate()


def take_waiting(sub: Subscription):
    """The next message already waiting on ``sub`` (None if none), taken now inside a callback.

    What the executor does before it calls ``sub``'s callback (rclpy 7.1 has no public
    ``take``): a callback that expects a message on another topic takes it directly instead of
    returning to the executor for another wait-set turn. Single-threaded use only.
    """
    with sub.handle:
        got = sub.handle.take_message(sub.msg_type, sub.raw)
    return None if got is None else got[0]


DRAIN_LIMIT = 1000  # messages one callback may take after its own: then the executor serves the node's other callbacks


@dataclass(frozen=True)
class Screen:
    """What a draining subscription checks before it deserializes a message (see there)."""

    admit: Callable[[StepHead], bool]  # False: the message is turned away (admit counted it)
    undecodable: Callable[[str], None]  # bytes that are not a valid message of the type: count and log why
    with_source: bool = False  # peek a Decision's source too
    with_shape: bool = False  # peek an Observation's sizes too


def draining_subscription(node: Node, msg_type, topic: str, handle: Callable[[object], None], qos_profile,
                          limit: int = DRAIN_LIMIT, screen: Screen | None = None, **kwargs) -> Subscription:
    """A subscription whose callback runs ``handle`` on its message and then on the messages
    already waiting on it (at most ``limit``), without an executor turn for each.

    An executor turn (the wait-set rebuild over every entity of a lifecycle node) costs ~1 ms
    here, so a flood of foreign or malformed messages drained one per turn (~900 a second,
    measured) outran the reader queue and pushed the real observation or decision out; taken
    in a burst, each rejection costs microseconds.

    ``screen``: the subscription takes the serialized bytes, and ``screen.admit`` sees each
    message's head first (:func:`navq_ros.cdr.peek_step_head`): only a message it admits is
    deserialized and handled, so a flood of stale or foreign messages costs a raw take each
    (:mod:`navq_ros.cdr`). A message whose head cannot be peeked is deserialized and handled, so
    the handler's own checks still see everything; bytes that do not deserialize (which a typed
    subscription drops silently) go to ``screen.undecodable``. ``kwargs`` go to ``create_subscription``.
    """
    subs: list[Subscription] = []
    if screen is None:
        one = handle
    else:
        def one(data: bytes) -> None:
            head = peek_step_head(data, screen.with_source, screen.with_shape)
            if head is not None and not screen.admit(head):
                return
            try:
                msg = deserialize_message(data, msg_type)
            except RMWError as err:
                screen.undecodable(f"not a valid {msg_type.__name__} ({len(data)} bytes): {(str(err).splitlines() or ['?'])[0]}")
                return
            handle(msg)

    def callback(msg) -> None:
        one(msg)
        for _ in range(limit):
            waiting = take_waiting(subs[0])
            if waiting is None:
                return
            one(waiting)

    subs.append(node.create_subscription(msg_type, topic, callback, qos_profile, raw=screen is not None, **kwargs))
    return subs[0]


def warm_up_step(dim: int, step: int = 0, q_dim: int | None = None) -> StepInput:
    """A made-up viewpoint (zero features, two candidates) to run a model once before real data
    (``q_dim``: an image agent's, whose views' text features are that wide)."""
    here = np.array([2.0 * step, 0.0, 0.0])
    cands = (Candidate("warm-up-n", tuple(here + [0.0, 2.0, 0.0]), 0.0, 0.0, 12, 2.0),
             Candidate("warm-up-e", tuple(here + [2.0, 0.0, 0.0]), math.pi / 2, 0.0, 15, 2.0))
    return StepInput("warm-up", step, f"warm-up-{step}", here, 0.0, np.zeros((NUM_VIEWS, dim), np.float32), cands, (),
                     q_views=None if q_dim is None else np.zeros((NUM_VIEWS, q_dim), np.float32))
