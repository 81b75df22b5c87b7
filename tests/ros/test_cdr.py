"""navq_ros.cdr: a message's head read from its bytes equals rclpy's full deserialization (the
brute force); a screened subscription reads only what its screen admits, keeps the rest of its
checks, and counts bytes it cannot read."""

from __future__ import annotations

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

    cases = [(1, 384, 0, 0, 0), (36, 0, 0, 0, 0), (36, 8, 36 * 8 - 1, 0, 0), (36, 8, 36 * 8, 4, 3), (36, 8, 36 * 8, 0, 5), (36, 4, 36 * 4, 0, 0)]
    for num_views, dim, n, q_dim, qn in cases:
        msg = Observation(episode_id="ep", step=0, node_id="v", num_views=num_views, dim=dim, data=[0.0] * n, q_dim=q_dim, q_data=[0.0] * qn)
        wrong = shape_error(peek_step_head(serialize_message(msg), with_shape=True).shape, expected_dim=8)
        with pytest.raises(NavqInputError) as err:
            step_from_msg(msg, expected_dim=8)
        assert wrong and str(err.value).endswith(wrong), (wrong, str(err.value))


@settings(max_examples=100, deadline=None)
@given(episode_id=TEXT, step=UINT32, source=TEXT, cut=st.integers(0, 200))
def test_a_cut_message_peeks_as_none_or_as_its_own_head_never_another(episode_id, step, source, cut) -> None:
    data = serialize_message(Decision(episode_id=episode_id, step=step, source=source))
    read = deserialize_message(data, Decision)
    assert peek_step_head(data[:cut], with_source=True) in (None, StepHead(read.episode_id, step, read.source))
    assert peek_step_head(data[:cut]) in (None, StepHead(read.episode_id, step))
    if cut < 4 + 8 + 8 + len(episode_id.encode()) + 1:  # encapsulation, stamp, frame_id "", episode_id: not all there
        assert peek_step_head(data[:cut]) is None


def test_other_encapsulations_and_garbled_strings_peek_as_none() -> None:
    data = bytearray(serialize_message(Decision(episode_id="ep#1", step=3, source="/agent_node")))
    assert data[:2] == b"\x00\x01"  # plain CDR, little-endian (Fast DDS on this machine)
    for encapsulation in (b"\x00\x02", b"\x00\x03", b"\x01\x01", b"\xff\xff"):  # parameter lists, XCDR2 delimited, junk
        assert peek_step_head(bytes(encapsulation) + bytes(data[2:])) is None
    assert peek_step_head(bytes(data[:4] + b"\x00" * 8 + b"\x05\x00\x00\x00abcd!")) is None  # a string without its NUL
    bad_utf8 = bytes(data[:4] + b"\x00" * 8 + b"\x01\x00\x00\x00\x00" + b"\x00" * 3 + b"\x03\x00\x00\x00\xff\xfe\x00" + b"\x00" * 5)
    assert peek_step_head(bad_utf8) is None
    assert peek_step_head(b"") is None and peek_step_head(b"\x00\x01") is None


def test_big_endian_cdr_reads_the_same() -> None:
    """A writer on a big-endian machine: the same head (the bytes built by hand, as XTypes 7.4.3 lays them out)."""
    def string(text: str) -> bytes:
        raw = text.encode() + b"\x00"
        return len(raw).to_bytes(4, "big") + raw + b"\x00" * (-len(raw) % 4)
    data = b"\x00\x00\x00\x00" + (7).to_bytes(4, "big") + (9).to_bytes(4, "big") + string("map") + string("ep#2") \
        + (41).to_bytes(4, "big") + string("/agent_node")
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
        pub = node.create_publisher(Decision, topic, qos.STEP)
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
