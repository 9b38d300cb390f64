"""The arm model: the paper's eq. 5, energy balance, 3 links and forward kinematics."""

from __future__ import annotations

from dataclasses import replace

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from armtraj.arm import (
    REST_POSES,
    Arm,
    hera_arm,
    joint_positions_np,
    planar3_arm,
    preset,
    tool_velocity_np,
)


def _eq5(arm: Arm, x: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """The paper's eq. 5 as printed, with eq. 4's inertia typos corrected (DESIGN.md)."""
    (L1, _), (c1, c2), (I1, I2), (m1, m2) = arm.lengths, arm.com, arm.inertia, arm.mass
    _, th2, x3, x4 = x
    T1, T2 = tau
    H11 = I1 + I2 + m1 * c1**2 + m2 * (L1**2 + c2**2 + 2 * L1 * c2 * np.cos(th2))
    H12 = I2 + m2 * c2**2 + m2 * L1 * c2 * np.cos(th2)
    H22 = I2 + m2 * c2**2
    h = m2 * L1 * c2 * np.sin(th2)
    det = H11 * H22 - H12**2
    x3d = (2 * h * H22 * x3 * x4 + h * H22 * x4**2 + h * H12 * x3**2 + H22 * T1 - H12 * T2) / det
    x4d = (-2 * h * H12 * x3 * x4 - h * H11 * x3**2 - h * H12 * x4**2 + H11 * T2 - H12 * T1) / det
    return np.array([x3, x4, x3d, x4d])


def _random_arm(rng: np.random.Generator, n: int, gravity: float = 0.0) -> Arm:
    lengths = rng.uniform(0.05, 0.4, n)
    return Arm(
        lengths=tuple(lengths),
        com=tuple(lengths * rng.uniform(0.1, 0.9, n)),
        inertia=tuple(rng.uniform(1e-4, 1e-2, n)),
        mass=tuple(rng.uniform(0.1, 2.0, n)),
        torque_limit=(5.0,) * n,
        velocity_limit=(5.0,) * n,
        gravity=gravity,
    )


def _simulate(arm: Arm, x0: np.ndarray, tau: np.ndarray, t_f: float) -> np.ndarray:
    sol = solve_ivp(
        lambda _t, x: arm.model.rhs(x, tau),
        (0, t_f),
        x0,
        method="DOP853",
        rtol=1e-12,
        atol=1e-12,
        dense_output=True,
    )
    assert sol.success
    return sol.sol(np.linspace(0, t_f, 200)).T


def _energy(arm: Arm, states: np.ndarray) -> np.ndarray:
    n = arm.n
    return np.array([float(arm.model.energy(s[:n], s[n:])) for s in states])


def test_two_links_equal_paper_eq5():
    rng = np.random.default_rng(0)
    for arm in (hera_arm(), _random_arm(rng, 2)):
        for _ in range(50):
            x = rng.uniform([-np.pi, -np.pi, -5, -5], [np.pi, np.pi, 5, 5])
            tau = rng.uniform(-10, 10, 2)
            np.testing.assert_allclose(
                arm.model.rhs(x, tau), _eq5(arm, x, tau), rtol=1e-10, atol=1e-9
            )


def test_hera_preset_matches_table1_and_design():
    arm = preset("hera")
    assert arm.lengths == (0.130, 0.132)
    assert arm.com == (239e-6, 64.192e-3)
    assert arm.inertia == (1.325e-3, 1.325e-3)
    assert arm.mass == (0.171, 0.292)
    assert arm.torque_limit == (9.9, 9.9) and arm.velocity_limit == (4.16, 2.68)
    assert arm.gravity == 0.0
    assert REST_POSES["hera"] == (2.356, 0.0)
    with pytest.raises(KeyError, match="unknown arm preset"):
        preset("nope")


@pytest.mark.parametrize("gravity", [0.0, 9.81])
@pytest.mark.parametrize("n", [2, 3])
def test_energy_conserved_without_torque(n, gravity):
    rng = np.random.default_rng(n)
    arm = _random_arm(rng, n, gravity)
    x0 = np.concatenate([rng.uniform(-np.pi, np.pi, n), rng.uniform(-3, 3, n)])
    states = _simulate(arm, x0, np.zeros(n), 1.0)
    energy = _energy(arm, states)
    # The motion is lively (it is not a near-rest trivial check) and energy stays put.
    assert np.ptp(states[:, :n]) > 1.0
    assert np.ptp(energy) <= 1e-8 * max(1.0, np.abs(energy).max())


def test_gravity_does_work():
    # With gravity, a released arm falls: kinetic energy grows, total energy does not.
    arm = replace(hera_arm(), gravity=9.81)
    x0 = np.array([0.0, 0.0, 0.0, 0.0])  # horizontal, at rest
    states = _simulate(arm, x0, np.zeros(2), 0.1)
    kinetic = [
        float(0.5 * s[2:] @ np.asarray(arm.model.mass_matrix(s[:2])) @ s[2:]) for s in states
    ]
    assert kinetic[-1] > 1e-3
    assert np.ptp(_energy(arm, states)) < 1e-9
    assert states[-1, 0] < -0.01  # it fell (y points up)


@pytest.mark.parametrize("gravity", [0.0, 9.81])
@pytest.mark.parametrize("n", [2, 3])
def test_power_balance_under_random_torques(n, gravity):
    """dE/dt = qd . tau, from the symbolic energy's gradient along the symbolic ODE."""
    rng = np.random.default_rng(10 + n)
    arm = _random_arm(rng, n, gravity)
    x = ca.SX.sym("x", 2 * n)
    tau = ca.SX.sym("tau", n)
    energy = arm.model.energy(x[:n], x[n:])
    dE_dt = ca.Function("dE", [x, tau], [ca.jacobian(energy, x) @ arm.model.ode(x, tau)])
    for _ in range(30):
        xv = np.concatenate([rng.uniform(-np.pi, np.pi, n), rng.uniform(-4, 4, n)])
        tv = rng.uniform(-5, 5, n)
        assert float(dE_dt(xv, tv)) == pytest.approx(xv[n:] @ tv, rel=1e-8, abs=1e-9)


@pytest.mark.parametrize("n", [2, 3])
def test_work_done_by_constant_torque(n):
    """Integrated: E(T) - E(0) = tau . (q(T) - q(0)) for a constant torque."""
    rng = np.random.default_rng(20 + n)
    arm = _random_arm(rng, n, 9.81)
    tau = rng.uniform(-2, 2, n)
    x0 = np.concatenate([rng.uniform(-np.pi, np.pi, n), np.zeros(n)])
    states = _simulate(arm, x0, tau, 0.5)
    energy = _energy(arm, states)
    work = (states[:, :n] - x0[:n]) @ tau
    np.testing.assert_allclose(energy - energy[0], work, atol=1e-8)
    assert np.abs(work).max() > 0.1


def _lagrange_torque(arm: Arm, q, qd, qdd, eps: float = 1e-6) -> np.ndarray:
    """Inverse dynamics from Euler-Lagrange, by finite differences of an independent
    Lagrangian written from the link centres of mass (no shared code with arm.py)."""

    def centres(q):
        phi = np.cumsum(q)
        joint = np.zeros(2)
        out = []
        for i in range(arm.n):
            d = np.array([np.cos(phi[i]), np.sin(phi[i])])
            out.append(joint + arm.com[i] * d)
            joint = joint + arm.lengths[i] * d
        return np.array(out)

    def lagrangian(q, qd):
        jac = np.stack(
            [(centres(q + eps * e) - centres(q - eps * e)) / (2 * eps) for e in np.eye(arm.n)],
            axis=-1,
        )  # (links, 2, n)
        v = jac @ qd
        omega = np.cumsum(qd)
        kinetic = 0.5 * sum(
            arm.mass[i] * v[i] @ v[i] + arm.inertia[i] * omega[i] ** 2 for i in range(arm.n)
        )
        potential = sum(arm.mass[i] * arm.gravity * c[1] for i, c in enumerate(centres(q)))
        return kinetic - potential

    h = 1e-4

    def dL_dqd(q, qd):
        return np.array(
            [
                (lagrangian(q, qd + h * e) - lagrangian(q, qd - h * e)) / (2 * h)
                for e in np.eye(arm.n)
            ]
        )

    # d/dt dL/dqd along (q + qd t, qd + qdd t), by a central difference in t.
    ddt = (dL_dqd(q + h * qd, qd + h * qdd) - dL_dqd(q - h * qd, qd - h * qdd)) / (2 * h)
    dL_dq = np.array(
        [(lagrangian(q + h * e, qd) - lagrangian(q - h * e, qd)) / (2 * h) for e in np.eye(arm.n)]
    )
    return ddt - dL_dq


@pytest.mark.parametrize(
    "arm", [planar3_arm(), replace(planar3_arm(), gravity=9.81)], ids=["planar3", "planar3-gravity"]
)
def test_three_links_match_independent_lagrangian(arm):
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = rng.uniform(-np.pi, np.pi, 3)
        qd = rng.uniform(-3, 3, 3)
        tau = rng.uniform(-2, 2, 3)
        qdd = np.asarray(arm.model.forward_dynamics(q, qd, tau)).ravel()
        np.testing.assert_allclose(_lagrange_torque(arm, q, qd, qdd), tau, rtol=1e-4, atol=1e-4)
        back = np.asarray(arm.model.inverse_dynamics(q, qd, qdd)).ravel()
        np.testing.assert_allclose(back, tau, rtol=1e-9, atol=1e-9)
        H = np.asarray(arm.model.mass_matrix(q))
        np.testing.assert_allclose(H, H.T, atol=1e-14)
        assert np.linalg.eigvalsh(H).min() > 0


def test_planar3_preset():
    arm = preset("planar3")
    assert arm.n == 3 and REST_POSES["planar3"] == (2.356, 0.0, 0.0)
    assert arm.lengths[:2] == hera_arm().lengths


def test_forward_kinematics_known_poses():
    arm = hera_arm()
    L1, L2 = arm.lengths
    cases = {
        (0.0, 0.0): [(0, 0), (L1, 0), (L1 + L2, 0)],
        (np.pi / 2, -np.pi / 2): [(0, 0), (0, L1), (L2, L1)],
        (np.pi, np.pi / 2): [(0, 0), (-L1, 0), (-L1, -L2)],
    }
    for q, points in cases.items():
        np.testing.assert_allclose(joint_positions_np(arm, np.array(q)), points, atol=1e-12)
        casadi_xy = np.asarray(arm.model.joint_positions(q)).T  # 2 x (n+1) -> (n+1) x 2
        np.testing.assert_allclose(casadi_xy, points, atol=1e-12)


def test_forward_kinematics_vectorised_and_consistent():
    rng = np.random.default_rng(5)
    arm = planar3_arm()
    q = rng.uniform(-np.pi, np.pi, (4, 6, 3))
    p = joint_positions_np(arm, q)
    assert p.shape == (4, 6, 4, 2)
    np.testing.assert_allclose(p[..., 0, :], 0.0)
    # Every link keeps its length; batch and CasADi agree.
    np.testing.assert_allclose(
        np.linalg.norm(np.diff(p, axis=-2), axis=-1),
        np.broadcast_to(arm.lengths, (4, 6, 3)),
        rtol=1e-12,
    )
    np.testing.assert_allclose(
        np.asarray(arm.model.joint_positions(q[1, 2])).T, p[1, 2], atol=1e-12
    )


def test_tool_velocity_is_the_derivative_of_the_tool_position():
    rng = np.random.default_rng(6)
    for arm in (hera_arm(), planar3_arm()):
        q = rng.uniform(-np.pi, np.pi, arm.n)
        qd = rng.uniform(-3, 3, arm.n)
        eps = 1e-6
        fd = (
            joint_positions_np(arm, q + eps * qd)[-1] - joint_positions_np(arm, q - eps * qd)[-1]
        ) / (2 * eps)
        np.testing.assert_allclose(tool_velocity_np(arm, q, qd), fd, rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(
            np.asarray(arm.model.tool_velocity(q, qd)).ravel(), fd, rtol=1e-7, atol=1e-9
        )


def test_arm_pickles_without_its_casadi_model():
    import pickle

    arm = hera_arm()
    _ = arm.model
    clone = pickle.loads(pickle.dumps(arm))
    assert clone == arm
    np.testing.assert_allclose(
        clone.model.rhs(np.ones(4), np.ones(2)), arm.model.rhs(np.ones(4), np.ones(2))
    )
