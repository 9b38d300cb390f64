"""Homotopy signatures and the same-mode test of `armtraj.ocp.homotopy`."""

from __future__ import annotations

import numpy as np

from armtraj.ocp.homotopy import resample_path, same_mode, signature
from armtraj.paper import load_case


def _sweep(q2: float, samples: int = 30) -> np.ndarray:
    """Link 1 sweeps from 0 to pi/2 rad with the elbow held at ``q2``."""
    q1 = np.linspace(0.0, np.pi / 2, samples)
    return np.stack([q1, np.full(samples, q2)], axis=1)


def test_passing_a_circle_above_or_below_flips_the_sign_of_the_link_that_passes_it():
    arm = load_case(1).arm  # L = 0.130, 0.132 m
    circle = np.array([[0.18, 0.18, 0.01]])  # 0.255 m out at 45 degrees: only link 2 reaches
    bent_in, bent_out = _sweep(0.9), _sweep(-0.9)
    a, b = signature(arm, bent_in, circle), signature(arm, bent_out, circle)
    assert len(a) == len(b) == arm.n
    assert a[1] == -b[1]  # link 2 passes the circle on opposite sides
    assert set(a) | set(b) <= {1, -1}
    assert not same_mode(bent_in, a, bent_out, b)


def test_circle_major_order():
    arm = load_case(1).arm
    circles = np.array([[0.18, 0.18, 0.01], [-0.2, 0.05, 0.01]])
    q = _sweep(0.9)
    both = signature(arm, q, circles)
    assert len(both) == 2 * arm.n
    assert both[: arm.n] == signature(arm, q, circles[:1])
    assert both[arm.n :] == signature(arm, q, circles[1:])


def test_no_circles_is_an_empty_signature_and_paths_still_tell_modes_apart():
    arm = load_case(1).arm
    up, down = _sweep(0.9), _sweep(-0.9)
    assert signature(arm, up, np.zeros((0, 3))) == ()
    assert not same_mode(up, (), down, ())  # elbow up and down: equal signatures, other paths


def test_equal_paths_are_the_same_mode_whatever_their_timing():
    q = _sweep(0.5, samples=51)
    slow = np.concatenate([q[:1].repeat(10, axis=0), q, q[-1:].repeat(5, axis=0)])
    sig = (1, -1)
    assert same_mode(q, sig, slow, sig)
    assert not same_mode(q, sig, slow, (1, 1))
    assert np.allclose(resample_path(q)[[0, -1]], q[[0, -1]])
    assert np.all(resample_path(np.zeros((5, 2))) == 0.0)  # a path that does not move
