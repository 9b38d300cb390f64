"""`armtraj/ArmReach-v0`: registration, both env checkers, determinism, explicit tasks,
open-loop replay of an exact OCP trajectory, termination rules, rendering, vector envs."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

import armtraj.envs
from armtraj.check.tolerances import GOAL_Q_TOL, GOAL_QD_TOL
from armtraj.check.verifier import simulate, verify
from armtraj.datagen.distributions import get_distribution
from armtraj.envs.baselines import EnvConfig, Policy, rollout
from armtraj.problem import InputError, Problem

ENV_ID = armtraj.envs.ENV_ID


@pytest.fixture(scope="module")
def exact_case():
    """One hera-reach task with a circle, solved exactly on the default uniform 50-interval grid."""
    from armtraj.ocp.exact import solve

    problem = get_distribution("hera-reach").sample(seed=7, index=1)
    traj = solve(problem)
    assert traj.status == "ok" and len(traj.tau) == 50 and problem.circles
    assert np.ptp(np.diff(traj.t)) < 1e-12  # uniform grid: one env dt fits every interval
    return problem, traj


def test_registered_with_time_limit():
    assert ENV_ID in gym.registry
    env = gym.make(ENV_ID)
    assert env.spec.max_episode_steps == armtraj.envs.MAX_EPISODE_STEPS
    assert env.observation_space.shape == (32,) and env.observation_space.dtype == np.float32
    assert env.action_space.shape == (2,)
    assert np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)


def test_gymnasium_and_sb3_checkers_pass_without_warnings():
    from gymnasium.utils.env_checker import check_env as gym_check
    from stable_baselines3.common.env_checker import check_env as sb3_check

    env = gym.make(ENV_ID).unwrapped
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym_check(env)
        sb3_check(env, warn=True)
    assert [str(w.message) for w in caught] == []


def _rollout(seed: int, steps: int = 40):
    env = gym.make(ENV_ID)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(123)
    out = [obs]
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(
            (0.03 * rng.standard_normal(2)).astype(np.float32)
        )
        out.append(np.append(obs, [reward, terminated, truncated]))
        if terminated or truncated:
            obs, _ = env.reset()
            out.append(obs)
    return out


def test_same_seed_same_rollout_other_seed_other_tasks():
    a, b, c = _rollout(3), _rollout(3), _rollout(4)
    assert len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(a[0], c[0])


def test_explicit_problem_reset_dict_and_object():
    problem = get_distribution("hera-reach").sample(seed=11, index=2)
    env = gym.make(ENV_ID)
    for given in (problem, problem.to_dict()):
        obs, info = env.reset(seed=0, options={"problem": given})
        assert env.unwrapped.problem == problem
        np.testing.assert_allclose(obs[:2], problem.start, atol=1e-6)
        np.testing.assert_allclose(obs[4:6], problem.goal, atol=1e-6)
        np.testing.assert_array_equal(info["qd"], 0.0)
        mask = obs[16 + 3 : 31 : 5]  # the mask entry of each circle slot
        np.testing.assert_array_equal(
            mask, [1.0] * len(problem.circles) + [0.0] * (3 - len(problem.circles))
        )


def test_bad_explicit_problem_names_the_field():
    problem = get_distribution("hera-reach").sample(seed=11, index=2).to_dict()
    env = gym.make(ENV_ID)
    crowded = dict(problem, circles=[[0.25, -0.1, 0.01]] * 4)
    with pytest.raises(InputError, match="circles"):
        env.reset(options={"problem": crowded})
    with pytest.raises(InputError, match="goal"):
        env.reset(options={"problem": dict(problem, goal=[1.0])})
    with pytest.raises(InputError, match="problem"):
        env.reset(options={"problem": 42})


def test_open_loop_replay_of_exact_trajectory_ends_at_goal(exact_case):
    problem, traj = exact_case
    n_steps = len(traj.tau)
    env = gym.make(ENV_ID, dt=traj.t_f / n_steps)
    env.reset(options={"problem": problem})
    limit = np.asarray(problem.arm.torque_limit)
    for k, tau in enumerate(traj.tau):
        _, _, terminated, truncated, info = env.step((tau / limit).astype(np.float32))
        assert not truncated
        assert terminated == (k == n_steps - 1), f"step {k}: {info['outcome']}"
    assert info["outcome"] == "success" and info["is_success"]
    assert np.max(np.abs(info["q"] - problem.goal)) <= GOAL_Q_TOL
    assert np.max(np.abs(info["qd"])) <= GOAL_QD_TOL
    # The env's RK4 agrees with the verifier's DOP853 (rtol 1e-10) to 1/1000 of the tolerances.
    _, states = simulate(problem, traj)
    assert np.max(np.abs(info["q"] - states[-1, :2])) <= 1e-3 * GOAL_Q_TOL
    assert np.max(np.abs(info["qd"] - states[-1, 2:])) <= 1e-3 * GOAL_QD_TOL


class _Replay:
    """A stand-in SB3 model whose deterministic action is the next row of a torque table."""

    def __init__(self, actions: np.ndarray):
        self.actions, self.k = actions, 0

    def predict(self, obs, deterministic=True):
        assert deterministic
        self.k += 1
        return self.actions[min(self.k - 1, len(self.actions) - 1)], None


def test_rollout_of_exact_torques_is_ok_and_verifies(exact_case):
    problem, traj = exact_case
    actions = (traj.tau / np.asarray(problem.arm.torque_limit)).astype(np.float32)
    policy = Policy(_Replay(actions), EnvConfig(dt=traj.t_f / len(traj.tau)), source="replay")
    out = rollout(policy, problem)
    assert out.status == "ok" and out.method == "rl" and out.extra["outcome"] == "success"
    assert out.tau.shape == traj.tau.shape and out.t_f == pytest.approx(traj.t_f)
    assert out.extra["inference_time_per_step_s"] > 0 and out.solve_time_s > 0
    assert verify(problem, out).feasible


def test_speed_limit_violation_terminates_as_failure():
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    _, reward, terminated, _, info = env.step(np.ones(2, np.float32))
    assert terminated and info["outcome"] == "speed" and not info["is_success"]
    assert reward < -env.unwrapped.reward_config.failure_penalty / 2


def test_circle_contact_terminates_as_failure():
    base = get_distribution("hera-reach").sample(seed=0, index=0)
    arm = base.arm
    tool = lambda q1: 0.262 * np.array([np.cos(q1), np.sin(q1)])  # noqa: E731 - q2 = 0
    circle = [*tool(2.356 - 0.3), 0.02]
    problem = Problem.from_dict(
        dict(base.to_dict(), start=[2.356, 0.0], goal=[1.2, 0.5], circles=[circle])
    )
    # Constant torque for qdd = [-20, 0] rad/s^2: joint 1 swings into the circle below its limit.
    tau = np.asarray(arm.model.mass_matrix([2.356, 0.0])) @ np.array([-20.0, 0.0])
    env = gym.make(ENV_ID)
    env.reset(options={"problem": problem})
    for _ in range(60):
        _, _, terminated, _, info = env.step(
            (tau / np.asarray(arm.torque_limit)).astype(np.float32)
        )
        if terminated:
            break
    assert info["outcome"] == "collision"


def test_rgb_array_frames_show_the_scene():
    env = gym.make(ENV_ID, render_mode="rgb_array")
    env.reset(seed=5)
    first = env.render()
    env.step(np.full(2, 0.02, np.float32))
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.shape == first.shape and frame.std() > 10
    blue = (frame[..., 2] > 180) & (frame[..., 0] < 90)  # the arm is drawn in blue
    assert blue.sum() > 50
    plain = gym.make(ENV_ID).unwrapped
    plain.reset(seed=5)
    assert plain.render() is None  # no render mode, no frames


def test_make_vec_sync():
    envs = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="sync")
    obs, _ = envs.reset(seed=[1, 2])
    assert obs.shape == (2, 32) and not np.array_equal(obs[0], obs[1])
    obs, reward, terminated, truncated, _ = envs.step(np.zeros((2, 2), np.float32))
    assert obs.shape == (2, 32) and reward.shape == (2,)
    envs.close()


def test_acceleration_actions_apply_computed_torque_within_limits():
    env = gym.make(ENV_ID, action_mode="acceleration")
    env.reset(seed=2)
    arm = env.unwrapped.problem.arm
    vlim, tlim = np.asarray(arm.velocity_limit), np.asarray(arm.torque_limit)
    _, _, terminated, _, info = env.step(np.array([0.5, -0.25], np.float32))
    # |a| = 1 is a speed change of one limit per step: the decoupled joints follow the request.
    np.testing.assert_allclose(info["qd"] / vlim, [0.5, -0.25], atol=0.02)
    assert not terminated and np.all(np.abs(info["tau"]) <= tlim)
    _, _, terminated, _, info = env.step(np.array([0.0, -1.0], np.float32))
    assert terminated and info["outcome"] == "speed"  # -1.25 x the limit: enforced, not clipped
    with pytest.raises(ValueError, match="action_mode"):
        gym.make(ENV_ID, action_mode="velocity")
