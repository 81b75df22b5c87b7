"""Does a DDS content filter on navq's messages work with these wheels? (README, "Floods")

rclpy 7.1 has no content-filter API; rcl has (``rcl_subscription_set_content_filter``), and this
probe calls it through ``ctypes`` on the librcl rclpy loaded. A reader process sets a filter
(``--filter``, default ``episode_id <> 'stale'``) on its subscription; a writer process then
publishes ``--count`` messages of the kind and size asked and says how long a publish took;
``--leave-after-s`` stops the reader while the writer still publishes (a node going away).
Measured with Fast DDS 2.14 (2026-12-24, 2 cores): the writer evaluates the reader's filter
itself (writer-side filtering) by deserializing each sample into dynamic types, so a 36 x 384
Observation takes ~72 ms a publish (0.8 ms with no filter) and a Decision with 100 slots
~2.6 ms (0.8); and when the filtering reader leaves while the writer publishes, the writer dies
with SIGSEGV (Observations of width 384 and Decisions of 1,000 slots: 3 of 3 tries each). navq
uses no content filters for that reason: a reader must never be able to crash sim_node.

    python scripts/dds_filter_probe.py --kind observation --size 384                  # slow publishes
    python scripts/dds_filter_probe.py --kind observation --size 384 --leave-after-s 6  # SIGSEGV
    python scripts/dds_filter_probe.py --kind decision --size 100 --filter none        # the reference

Run it from the checkout's venv (``make setup``); it runs on a free domain of this machine
(:func:`navq_ros.isolation.isolated`).
"""

from __future__ import annotations

import argparse
import ctypes
import subprocess
import sys
import time

TOPIC = "/navq_dds_filter_probe"
EXPRESSIONS = {  # --filter: expression, parameters
    "episode": ("episode_id <> %0", ["'stale'"]),
    "step": ("step >= 0", []),
    "episode-source": ("episode_id <> %0 AND source <> %1", ["'stale'", "'/stranger'"]),
}


class _Allocator(ctypes.Structure):  # rcutils_allocator_t
    _fields_ = [(n, ctypes.c_void_p) for n in ("allocate", "deallocate", "reallocate", "zero_allocate", "state")]


class _Options(ctypes.Structure):  # rcl_subscription_content_filter_options_t
    _fields_ = [("filter_expression", ctypes.c_char_p), ("size", ctypes.c_size_t), ("data", ctypes.POINTER(ctypes.c_char_p)),
                ("allocator", _Allocator)]


def set_filter(sub, which: str) -> bool:
    expression, params = EXPRESSIONS[which]
    rcl = ctypes.CDLL("librcl.so")  # the one rclpy loaded
    opts = _Options()
    argv = (ctypes.c_char_p * max(1, len(params)))(*[p.encode() for p in params])
    with sub.handle:
        ptr = ctypes.c_void_p(sub.handle.pointer)
        ok = rcl.rcl_subscription_content_filter_options_init(ptr, expression.encode(), ctypes.c_size_t(len(params)), argv,
                                                             ctypes.byref(opts)) == 0
        ok = ok and rcl.rcl_subscription_set_content_filter(ptr, ctypes.byref(opts)) == 0
        rcl.rcl_subscription_content_filter_options_fini(ptr, ctypes.byref(opts))
    return ok


def message(kind: str, size: int, i: int):
    from navq_msgs.msg import Candidate, Decision, Observation

    if kind == "observation":
        return Observation(episode_id="running", step=i, num_views=36, dim=size, data=[0.5] * (36 * size),
                           candidates=[Candidate(id="a")])
    return Decision(episode_id="running", step=i, source="/agent_node", slot_ids=[f"s{k}" for k in range(size)],
                    fused_scores=[0.1] * size, global_scores=[0.1] * size, local_scores=[0.1] * size)


def reader(kind: str, which: str, seconds: float) -> None:
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node

    from navq_msgs.msg import Decision, Observation
    from navq_ros import qos

    rclpy.init()
    node = Node("probe_reader")
    got = []
    sub = node.create_subscription(Observation if kind == "observation" else Decision, TOPIC, got.append, qos.STEP_IN, raw=True)
    print(f"reader: filter {EXPRESSIONS[which][0] if which != 'none' and set_filter(sub, which) else 'none'}", flush=True)
    end = time.monotonic() + seconds
    try:
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
    except (ExternalShutdownException, KeyboardInterrupt):  # terminated by main once the writer is done
        pass
    print(f"reader: took {len(got)} messages", flush=True)
    rclpy.try_shutdown()


def writer(kind: str, size: int, count: int, pause_s: float) -> None:
    import rclpy
    from rclpy.node import Node

    from navq_msgs.msg import Decision, Observation
    from navq_ros import qos

    rclpy.init()
    node = Node("probe_writer")
    pub = node.create_publisher(Observation if kind == "observation" else Decision, TOPIC, qos.STEP)
    while pub.get_subscription_count() < 1:
        time.sleep(0.05)
    time.sleep(1.0)  # the reader's filter (set after its creation) has reached this writer
    msgs = [message(kind, size, i) for i in range(count)]
    t0 = time.perf_counter()
    for i, msg in enumerate(msgs):
        pub.publish(msg)
        time.sleep(pause_s)
        if i == 0 or (i + 1) % 10 == 0:
            print(f"writer: {i + 1} published, {1e3 * (time.perf_counter() - t0) / (i + 1) - 1e3 * pause_s:.2f} ms each", flush=True)
    rclpy.shutdown()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--kind", choices=("observation", "decision"), default="observation")
    parser.add_argument("--size", type=int, default=384, help="observation: the view width; decision: the slots (default 384)")
    parser.add_argument("--count", type=int, default=200, help="messages published (default 200)")
    parser.add_argument("--pause-ms", type=float, default=2.0, help="the writer's pause after each publish (default 2)")
    parser.add_argument("--leave-after-s", type=float, default=0.0,
                        help="stop the reader this long after the writer starts, while it publishes (default 0: never)")
    parser.add_argument("--filter", choices=(*EXPRESSIONS, "none"), default="episode",
                        help="the reader's filter (none: the reference; default episode)")
    parser.add_argument("--role", choices=("reader", "writer"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.role == "reader":
        reader(args.kind, args.filter, 60.0)
        return 0
    if args.role == "writer":
        writer(args.kind, args.size, args.count, args.pause_ms / 1e3)
        return 0
    from navq_ros.isolation import isolated

    base = [sys.executable, __file__, "--kind", args.kind, "--size", str(args.size), "--count", str(args.count),
            "--pause-ms", str(args.pause_ms)]
    with isolated():  # a free domain of this machine, localhost discovery (the children inherit it)
        read = subprocess.Popen([*base, "--role", "reader", "--filter", args.filter])
        try:
            time.sleep(2.0)
            write = subprocess.Popen([*base, "--role", "writer"])
            if args.leave_after_s > 0:  # the reader goes (a node stopped) while the writer publishes
                time.sleep(args.leave_after_s)
                read.terminate()
            code = write.wait(600)
        finally:
            time.sleep(1.0)
            read.terminate()
            read.wait(10)
    print(f"writer exit status {code}" + (" (SIGSEGV)" if code == -11 else ""))
    return 0 if code == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
