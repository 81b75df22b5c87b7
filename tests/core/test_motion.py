"""navq_core.robot.motion.RouteMotion: the fake robot's motion, without ROS."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navq_core.robot.motion import RouteMotion


def test_it_drives_the_route_at_its_speed_and_faces_the_way_it_drives() -> None:
    m = RouteMotion(np.zeros(3))
    m.follow([np.array([2.0, 0.0, 0.0]), np.array([2.0, 3.0, 0.0])], final_yaw=1.0)
    assert m.driving and not m.advance(1.5)
    np.testing.assert_allclose(m.position, [1.5, 0.0, 0.0])
    assert m.yaw == pytest.approx(0.0)  # along +x
    assert not m.advance(1.0)  # 0.5 to the corner, then 0.5 up
    np.testing.assert_allclose(m.position, [2.0, 0.5, 0.0])
    assert m.yaw == pytest.approx(math.pi / 2)
    assert m.advance(10.0) and not m.driving  # arrives within the tick
    np.testing.assert_allclose(m.position, [2.0, 3.0, 0.0])
    assert m.yaw == pytest.approx(1.0)  # the goal's yaw at the end
    assert not m.advance(1.0)  # nothing to drive


def test_a_vertical_step_keeps_the_yaw_and_no_speed_stays_put() -> None:
    m = RouteMotion(np.zeros(3), yaw=0.7)
    m.follow([np.array([0.0, 0.0, 3.0])], final_yaw=0.7)
    assert not m.advance(0.0) and m.driving
    assert not m.advance(1.0)
    assert m.yaw == pytest.approx(0.7)  # stairs straight up: the heading does not spin
    np.testing.assert_allclose(m.position, [0.0, 0.0, 1.0])


def test_total_distance_matches_brute_force_over_many_ticks() -> None:
    rng = np.random.default_rng(0)
    route = [rng.normal(size=3) for _ in range(6)]
    length = sum(float(np.linalg.norm(b - a)) for a, b in zip([np.zeros(3), *route], route))
    m = RouteMotion(np.zeros(3))
    m.follow(route, final_yaw=0.0)
    ticks = 0
    while not m.advance(0.01):
        ticks += 1
    assert ticks == math.ceil(length / 0.01) - 1  # the last tick arrives
    np.testing.assert_allclose(m.position, route[-1])


def test_place_drops_the_route() -> None:
    m = RouteMotion(np.zeros(3))
    m.follow([np.ones(3)], 0.0)
    m.place(np.array([5.0, 5.0, 0.0]), 2.0)
    assert not m.driving and m.yaw == 2.0 and not m.advance(1.0)
