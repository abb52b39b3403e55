"""The manipulator's shape for drawing (softpneu/geometry.py), pinned to the model's kernel chain_terms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from softpneu.geometry import (
    centreline,
    chain_points,
    chamber_angles,
    joint_rotation,
    polyline_length,
    pose_from_sample,
    tube_mesh,
)
from softpneu.model import chain_terms, make_work, orientation
from softpneu.params import preset


def test_tip_of_an_equal_bend_is_the_closed_form():
    p = preset("paper-sim")
    n, lk, theta = p.n, p.l_T / p.n, 0.5
    q, phi = pose_from_sample(theta, 0.0, n, spatial=False)
    assert np.allclose(q, theta / n) and phi == 0.0
    # joint i turns link i by theta/n: tip = lk * sum_{i=1..n} (sin(i theta/n), 0, cos(i theta/n))
    want = lk * np.array([[math.sin(i * theta / n), 0.0, math.cos(i * theta / n)] for i in range(1, n + 1)]).sum(0)
    assert np.allclose(chain_points(q, n, p.l_T).tip, want, atol=1e-15)
    # spatial: the same bend in the plane turned by gamma about z
    q, phi = pose_from_sample(theta, 0.3, n, spatial=True)
    assert phi == 0.3 and np.allclose(q[n:], 0.0)
    c, s = math.cos(0.3), math.sin(0.3)
    assert np.allclose(chain_points(q, n, p.l_T, phi).tip, [c * want[0], s * want[0], want[2]], atol=1e-15)


@pytest.mark.parametrize("spatial", [False, True])
def test_chain_matches_the_models_kernel(spatial):
    """Joint conventions as softpneu.model.chain_terms: its tip position (work row K + 17)."""
    p = preset("paper-sim").replace(n=5)
    K = 2 * p.n if spatial else p.n
    rng = np.random.default_rng(4)
    for _ in range(5):
        q = rng.uniform(-0.5, 0.5, K)
        work = make_work(K)
        chain_terms(q, np.zeros(K), p.to_array(spatial), np.zeros(3), np.zeros(3), np.zeros((K, K)), np.zeros(K),
                    np.zeros(K), work)
        assert np.allclose(chain_points(q, p.n, p.l_T).tip, work[K + 17, 0:3], atol=1e-14)


@pytest.mark.parametrize("spatial", [False, True])
def test_tube_is_smooth_has_length_l_T_and_ends_at_the_chain_tip(spatial):
    p = preset("paper-sim")
    n = p.n
    q = np.array([0.3, 0.2, 0.25] + ([0.1, -0.05, 0.08] if spatial else []))
    pts, frames = centreline(q, n, p.l_T, 0.4 if spatial else 0.0)
    chain = chain_points(q, n, p.l_T, 0.4 if spatial else 0.0)
    assert polyline_length(pts) == pytest.approx(p.l_T, rel=1e-12)
    assert np.allclose(pts[0], 0.0) and np.allclose(frames[0], np.eye(3))  # clamped at the base, along +z
    assert np.allclose(frames[-1], chain.frames[-1], atol=1e-12)          # the tip frame is the last link's
    assert np.linalg.norm(pts[-1] - chain.tip) < 0.02 * p.l_T              # hugs the chain
    steps = np.diff(pts, axis=0)
    turn = np.arccos(np.clip(np.sum(steps[1:] * steps[:-1], 1) / np.linalg.norm(steps[1:], axis=1)
                             / np.linalg.norm(steps[:-1], axis=1), -1, 1))
    assert turn.max() < 0.1  # no kink: the chain's 0.3 rad joint is spread over several pieces
    assert np.allclose(frames.transpose(0, 2, 1) @ frames, np.eye(3), atol=1e-12)  # orthonormal sections
    # the tube and a chamber beside the centre line: every ring at its radius from its axis
    for radius, off in ((2 * p.r, (0.0, 0.0)), (0.5 * p.r, (p.r, 0.0))):
        v, f = tube_mesh(pts, frames, radius, sides=16, offset=off)
        rings = v[:-2].reshape(pts.shape[0], 16, 3)
        axis = pts + off[0] * frames[:, :, 0] + off[1] * frames[:, :, 1]
        assert np.allclose(np.linalg.norm(rings - axis[:, None, :], axis=2), radius, rtol=1e-5)
        assert f.max() == v.shape[0] - 1 and f.shape == (2 * 16 * (pts.shape[0] - 1) + 2 * 16, 3)


def test_chambers_sit_opposite_the_bend_they_cause():
    """Chamber j alone pressurised bends towards softpneu.model.orientation's phi: it sits at phi + pi."""
    assert chamber_angles(False) == [math.pi]  # planar: the chamber bends towards +x
    a1, a2, a3 = chamber_angles(True)
    phi1 = orientation(3.0, 1.0, 1.0, 1e-9)[0]
    phi2 = orientation(1.0, 3.0, 1.0, 1e-9)[0]
    for a, phi in ((a1, phi1), (a2, phi2)):
        assert math.cos(a - phi) == pytest.approx(-1.0)
    assert a3 == 0.0  # the third, at atmospheric pressure in the model


def test_a_joint_pair_turns_the_link_towards_x_then_y():
    z = np.array([0.0, 0.0, 1.0])
    assert np.allclose(joint_rotation(0.3) @ z, [math.sin(0.3), 0.0, math.cos(0.3)])
    assert np.allclose(joint_rotation(0.0, 0.3) @ z, [0.0, math.sin(0.3), math.cos(0.3)])
    R = joint_rotation(0.4, -0.2)
    assert np.allclose(R.T @ R, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)


def test_a_wrong_number_of_angles_is_a_value_error():
    with pytest.raises(ValueError, match="q must have 3 or 6 angles"):
        chain_points(np.zeros(4), 3, 0.1)
