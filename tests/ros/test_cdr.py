"""navq_ros.cdr: a message's head read from its bytes equals rclpy's full deserialization (the
brute force); a screened subscription reads only what its screen admits, keeps the rest of its
checks, and counts bytes it cannot read."""

from __future__ import annotations

import struct
import time

import pytest

pytest.importorskip("navq_msgs", reason="navq_msgs is not built into this environment (run `make setup`)")

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from navq_msgs.msg import Decision, EpisodeResult, Instruction, Observation, QFeatures  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from std_msgs.msg import Header  # noqa: E402

from navq_ros import qos  # noqa: E402
from navq_ros.cdr import StepHead, ViewShape, peek_step_head  # noqa: E402
from navq_ros.nodes.common import Screen, draining_subscription  # noqa: E402

STEP_TYPES = (Observation, Decision, QFeatures, EpisodeResult, Instruction)  # each starts header, episode_id, step
TEXT = st.text(max_size=40)  # any unicode, lengths that hit every alignment of what follows
UINT32 = st.integers(0, 2**32 - 1)


@settings(max_examples=300, deadline=None)
@given(kind=st.sampled_from(STEP_TYPES), frame_id=TEXT, episode_id=TEXT, step=UINT32, source=TEXT, sec=st.integers(-2**31, 2**31 - 1))
def test_the_head_equals_what_deserialization_reads(kind, frame_id, episode_id, step, source, sec) -> None:
    msg = kind(header=Header(frame_id=frame_id), episode_id=episode_id, step=step)
    msg.header.stamp.sec = sec
    if kind in (Decision, Instruction):
        msg.source = source
    data = serialize_message(msg)
    read = deserialize_message(data, kind)  # the brute force ("a\0b" reads as "a": C strings)
    assert peek_step_head(data) == StepHead(read.episode_id, read.step)
    if kind is Decision:
        assert peek_step_head(data, with_source=True) == StepHead(read.episode_id, read.step, read.source)


@settings(max_examples=200, deadline=None)
@given(node_id=TEXT, frame_id=TEXT, xyz=st.lists(st.floats(allow_nan=False), min_size=3, max_size=3), heading=st.floats(allow_nan=False),
       num_views=st.integers(0, 40), dim=st.integers(0, 400), n=st.integers(0, 50), q_dim=st.integers(0, 8), qn=st.integers(0, 50))
def test_an_observations_sizes_equal_what_deserialization_reads(node_id, frame_id, xyz, heading, num_views, dim, n, q_dim, qn) -> None:
    msg = Observation(header=Header(frame_id=frame_id), episode_id="ep", step=2, node_id=node_id, heading=heading, num_views=num_views,
                      dim=dim, data=[0.5] * n, q_dim=q_dim, q_data=[0.25] * qn)
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = xyz
    read = deserialize_message(serialize_message(msg), Observation)
    head = peek_step_head(serialize_message(msg), with_shape=True)
    assert head == StepHead("ep", 2, shape=ViewShape(read.num_views, read.dim, len(read.data), read.q_dim, len(read.q_data)))


def test_the_screens_size_rule_is_step_from_msgs() -> None:
    """What a node's screen refuses by the sizes in the bytes, step_from_msg refuses with the same words."""
    from navq_core.errors import NavqInputError
    from navq_ros.conversions import shape_error, step_from_msg

    cases = [  # num_views, dim, len(data), q_dim, len(q_data), expected_dim, expected_q_dim
        (1, 384, 0, 0, 0, 8, None), (36, 0, 0, 0, 0, 8, None), (36, 8, 36 * 8 - 1, 0, 0, 8, None), (36, 8, 36 * 8, 4, 3, 8, None),
        (36, 8, 36 * 8, 0, 5, 8, None), (36, 4, 36 * 4, 0, 0, 8, None),
        (36, 8, 36 * 8, 4, 36 * 4, 8, 6), (36, 8, 36 * 8, 0, 0, 8, 6), (36, 8, 36 * 8, 0, 0, None, 6),  # the Q-model's text space
        (36, 8, 36 * 8, 4, 36 * 4, 8, 4), (36, 8, 36 * 8, 0, 0, 8, 8), (36, 8, 36 * 8, 0, 0, None, None),  # all right
    ]
    for num_views, dim, n, q_dim, qn, expected_dim, expected_q_dim in cases:
        msg = Observation(episode_id="ep", step=0, node_id="v", num_views=num_views, dim=dim, data=[0.0] * n, q_dim=q_dim, q_data=[0.0] * qn)
        wrong = shape_error(peek_step_head(serialize_message(msg), with_shape=True).shape, expected_dim, expected_q_dim)
        try:
            step_from_msg(msg, expected_dim=expected_dim, expected_q_dim=expected_q_dim)
        except NavqInputError as err:
            assert wrong and str(err).endswith(wrong), (wrong, str(err))
        else:
            assert wrong == "", wrong


@settings(max_examples=100, deadline=None)
@given(episode_id=TEXT, step=UINT32, source=TEXT, cut=st.integers(0, 200))
def test_a_cut_message_peeks_as_none_or_as_its_own_head_never_another(episode_id, step, source, cut) -> None:
    data = serialize_message(Decision(episode_id=episode_id, step=step, source=source))
    read = deserialize_message(data, Decision)
    assert peek_step_head(data[:cut], with_source=True) in (None, StepHead(read.episode_id, step, read.source))
    assert peek_step_head(data[:cut]) in (None, StepHead(read.episode_id, step))
    if cut < 4 + 8 + 8 + len(episode_id.encode()) + 1:  # encapsulation, stamp, frame_id "", episode_id: not all there
        assert peek_step_head(data[:cut]) is None


def test_other_encapsulations_and_short_bytes_peek_as_none() -> None:
    data = bytearray(serialize_message(Decision(episode_id="ep#1", step=3, source="/agent_node")))
    assert data[:2] == b"\x00\x01"  # plain CDR, little-endian (Fast DDS on this machine)
    for encapsulation in (b"\x00\x02", b"\x00\x03", b"\x00\x08", b"\x01\x01", b"\xff\xff"):  # parameter lists, XCDR2 delimited, junk
        assert peek_step_head(bytes(encapsulation) + bytes(data[2:])) is None
    assert peek_step_head(b"") is None and peek_step_head(b"\x00\x01") is None
    assert peek_step_head(bytes(data[:4]) + b"\x00" * 8 + b"\xff\xff\xff\x7f") is None  # a string longer than the message


@settings(max_examples=400, deadline=None)
@given(kind=st.sampled_from((Observation, Decision)), at=st.integers(0, 10_000), value=st.integers(0, 255), text=TEXT)
def test_garbled_bytes_that_deserialize_peek_as_they_read(kind, at, value, text) -> None:
    """One byte changed anywhere (a string's NUL, its UTF-8, a length): where rclpy still reads the
    message, the peek reads the same head, so a garbled flood is not let through to a full read."""
    msg = kind(header=Header(frame_id="map"), episode_id=f"ep{text}", step=7)
    if kind is Decision:
        msg.source = f"/n{text}"
    else:
        msg.node_id, msg.num_views, msg.dim, msg.data = f"v{text}", 36, 2, [0.5] * 72
    data = bytearray(serialize_message(msg))
    data[at % len(data)] = value
    try:
        read = deserialize_message(bytes(data), kind)
    except Exception:  # noqa: BLE001 - rclpy raises RMWError; the peek may say anything then
        return
    head = peek_step_head(bytes(data), with_source=kind is Decision, with_shape=kind is Observation)
    if bytes(data[:2]) not in (b"\x00\x00", b"\x00\x01", b"\x00\x06", b"\x00\x07"):
        assert head is None  # an encapsulation the peek does not read
        return
    assert head is not None and (head.episode_id, head.step) == (read.episode_id, read.step)
    if kind is Decision:
        assert head.source == read.source
    else:
        assert head.shape == ViewShape(read.num_views, read.dim, len(read.data), read.q_dim, len(read.q_data))


def _cdr(order: str, align8: int, *fields) -> bytes:
    """Hand-built CDR of ("u32", v) / ("str", s) / ("f64", v) / ("f32s", [..]) fields (XTypes 7.4.3)."""
    kind = {(">", 8): b"\x00\x00", ("<", 8): b"\x00\x01", (">", 4): b"\x00\x06", ("<", 4): b"\x00\x07"}[(order, align8)]
    body = bytearray()

    def pad(a: int) -> None:
        body.extend(b"\x00" * (-len(body) % a))

    for tag, value in fields:
        if tag == "u32":
            pad(4)
            body.extend(struct.pack(order + "I", value))
        elif tag == "str":
            raw = value.encode() + b"\x00"
            pad(4)
            body.extend(struct.pack(order + "I", len(raw)) + raw)
        elif tag == "f64":
            pad(align8)
            body.extend(struct.pack(order + "d", value))
        else:
            pad(4)
            body.extend(struct.pack(order + "I", len(value)) + struct.pack(order + f"{len(value)}f", *value))
    return kind + b"\x00\x00" + bytes(body)


@pytest.mark.parametrize("order", ["<", ">"])
@pytest.mark.parametrize("align8", [8, 4])  # XCDR1 aligns a float64 to 8 bytes, plain XCDR2 to 4
@pytest.mark.parametrize("node_id", ["v", "vp12"])  # puts the pose at an offset of 4 or 0 mod 8
def test_an_observation_reads_the_same_in_each_plain_encoding(order, align8, node_id) -> None:
    data = _cdr(order, align8, ("u32", 5), ("u32", 6), ("str", "map"), ("str", "ep#3"), ("u32", 9), ("str", node_id),
                *[("f64", float(k)) for k in range(7)], ("f64", 1.5), ("u32", 36), ("u32", 2), ("f32s", [0.5] * 72),
                ("u32", 1), ("f32s", [0.25] * 36), ("u32", 0), ("u32", 0), ("u32", 0))  # no candidates, objects, blocked edges
    assert peek_step_head(data, with_shape=True) == StepHead("ep#3", 9, shape=ViewShape(36, 2, 72, 1, 36))
    if (order, align8) == ("<", 8):  # what this machine's Fast DDS writes: rclpy reads the hand-built bytes alike
        read = deserialize_message(data, Observation)
        assert (read.node_id, read.heading, read.num_views, read.dim, len(read.data), read.q_dim) == (node_id, 1.5, 36, 2, 72, 1)


def test_a_big_endian_decision_reads_the_same() -> None:
    data = _cdr(">", 8, ("u32", 7), ("u32", 9), ("str", "map"), ("str", "ep#2"), ("u32", 41), ("str", "/agent_node"))
    assert peek_step_head(data, with_source=True) == StepHead("ep#2", 41, "/agent_node")


def test_a_screened_subscription_reads_only_what_it_admits_and_counts_what_it_cannot_read(ros_env) -> None:
    """In one process on its own topic: the screen sees every message's head; a turned-away one never
    reaches the handler (nor is it deserialized); garbage bytes go to ``undecodable``, and the node lives on."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    context = Context()
    rclpy.init(context=context)
    seen: list[StepHead] = []
    handled: list[tuple[str, int]] = []
    undecodable: list[str] = []

    def admit(head: StepHead) -> bool:
        seen.append(head)
        return head.source == "/real"

    try:
        node = Node("screened_reader", context=context)
        topic = "screen_test/decision"
        draining_subscription(node, Decision, topic, lambda m: handled.append((m.episode_id, m.step)), qos.STEP_IN,
                              screen=Screen(admit, undecodable.append, with_source=True))
        pub = node.create_publisher(Decision, topic, qos.STEP_IN)  # keep-all: none of the 53 is dropped before the reader takes it
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        end = time.monotonic() + 10
        while pub.get_subscription_count() < 1 and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        good = serialize_message(Decision(episode_id="ep", step=1, source="/real"))
        for k in range(50):
            pub.publish(Decision(episode_id="ep", step=k, source="/stranger"))
        pub.publish(good[:4] + b"\xff" * 40)  # not a Decision: a raw writer's garbage
        pub.publish(b"\x00\x03" + good[2:])  # an encapsulation the peek does not read: the handler decides
        pub.publish(Decision(episode_id="ep", step=2, source="/real"))
        end = time.monotonic() + 10
        while len(handled) < 2 and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        executor.spin_once(timeout_sec=0.2)
        assert handled == [("ep", 1), ("ep", 2)]
        assert [h.source for h in seen] == ["/stranger"] * 50 + ["/real"]  # neither the garbage nor the 0x0003 one has a head to read
        assert len(undecodable) == 1 and undecodable[0].startswith("not a valid Decision (44 bytes)"), undecodable
        executor.shutdown()
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
