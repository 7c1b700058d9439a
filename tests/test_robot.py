"""Wheel loads and wheel positions."""

from __future__ import annotations

import numpy as np
import pytest

from floorloc.robot import GRAVITY, wheel_loads, wheel_positions

RECT = np.array([[0.15, 0.10], [0.15, -0.10], [-0.15, -0.10], [-0.15, 0.10]])


def test_centred_rectangle_shares_the_weight_equally():
    assert wheel_loads(10.0, RECT, [0, 0]) == pytest.approx([10 * GRAVITY / 4] * 4)


def test_three_wheels_are_statically_determinate():
    # Tricycle: CoM one third of the way from the rear axle to the front wheel.
    wheels = np.array([[0.3, 0.0], [0.0, 0.2], [0.0, -0.2]])
    f = wheel_loads(3.0, wheels, [0.1, 0.0])
    w = 3.0 * GRAVITY
    assert f == pytest.approx([w / 3, w / 3, w / 3])


@pytest.mark.parametrize("com", [(0.05, 0.0), (-0.02, 0.04), (0.1, -0.06)])
def test_loads_balance_force_and_moment(com):
    f = wheel_loads(7.0, RECT, com)
    assert f.sum() == pytest.approx(7.0 * GRAVITY)
    assert f @ RECT == pytest.approx(7.0 * GRAVITY * np.array(com))
    # Least norm = affine in the wheel position (rigid chassis on equal springs).
    coef, res, *_ = np.linalg.lstsq(np.column_stack([np.ones(4), RECT]), f, rcond=None)
    assert np.abs(np.column_stack([np.ones(4), RECT]) @ coef - f).max() < 1e-9


def test_wheel_positions_rotate_with_the_pose():
    poses = np.array([[1.0, 2.0, 0.0], [1.0, 2.0, np.pi / 2]])
    p = wheel_positions(poses, RECT)
    assert p.shape == (2, 4, 2)
    assert p[0] == pytest.approx(RECT + [1.0, 2.0])
    assert p[1, 0] == pytest.approx([1.0 - 0.10, 2.0 + 0.15])  # forward wheel now points along +y
