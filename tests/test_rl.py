"""`armtraj rl train` / `armtraj rl eval` as a user runs them: tiny budgets, real files."""

from __future__ import annotations

import json
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import yaml

from armtraj.check.verifier import verify
from armtraj.problem import Problem
from armtraj.trajectory import Trajectory


def _armtraj(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "armtraj.cli", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
    )


TINY = [
    "--set",
    "env.max_episode_steps=50",
    "--set",
    "train.eval_freq=100",
    "--set",
    "train.eval_episodes=2",
    "--set",
    "train.checkpoint_freq=100",
    "--set",
    "sac.learning_starts=100",
    "--set",
    "sac.buffer_size=2000",
    "--set",
    "sac.policy_kwargs={net_arch: [16, 16]}",
]


def test_sac_train_then_eval_writes_verifiable_trajectories(tmp_path):
    run = tmp_path / "run"
    res = _armtraj(
        "rl",
        "train",
        "--algo",
        "sac",
        "--steps",
        "200",
        "--out",
        str(run),
        "--seed",
        "3",
        *TINY,
        cwd=tmp_path,
    )
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout.strip().splitlines()[-1])
    # The untrained policy is evaluated too, at step 0.
    assert summary["steps_done"] == 200 and summary["eval_timesteps"] == [0, 100, 200]

    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert cfg["algo"] == "sac" and cfg["seed"] == 3 and cfg["steps"] == 200
    assert cfg["sac"]["policy_kwargs"] == {"net_arch": [16, 16]}
    assert cfg["env"]["dt"] == 0.01 and cfg["distribution_spec"]["name"] == "hera-reach"
    assert "rl train" in cfg["command"]
    for name in ("model.zip", "best_model.zip", "checkpoints/rl_model_200_steps.zip"):
        with zipfile.ZipFile(run / name) as z:  # SB3 format: data plus state_dicts
            assert {"data", "policy.pth"} <= set(z.namelist())
    assert (run / "checkpoints" / "rl_model_replay_buffer_100_steps.pkl").exists()
    evals = np.load(run / "evaluations.npz")
    assert evals["results"].shape == (3, 2)
    assert (run / "learning_curve.png").stat().st_size > 0

    out = tmp_path / "eval"
    res = _armtraj(
        "rl",
        "eval",
        "--model",
        str(run),
        "--problems",
        "hera-reach",
        "--n",
        "2",
        "--seed",
        "9",
        "--out",
        str(out),
        "--exact-starts",
        "0",
        cwd=tmp_path,
    )
    assert res.returncode in (0, 1), res.stderr  # 1: no rollout was feasible (untrained)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n"] == 2 and summary["env_verifier_disagreements"] == 0
    for row in summary["tasks"]:
        traj = Trajectory.load(out / f"{row['task']}.json")
        problem = Problem.load(out / "problems" / f"{row['task']}.json")
        assert traj.method == "rl" and traj.status in ("ok", "failed")
        assert len(traj.tau) == len(traj.t) - 1 >= 1
        np.testing.assert_allclose(np.diff(traj.t), 0.01)
        assert np.all(np.abs(traj.tau) <= np.asarray(problem.arm.torque_limit) + 1e-12)
        report = verify(problem, traj)
        assert report.feasible == row["feasible"] == (traj.status == "ok")
        assert traj.extra["verify"]["feasible"] == report.feasible

    # Resume continues from the latest checkpoint instead of starting over.
    res = _armtraj(
        "rl",
        "train",
        "--algo",
        "sac",
        "--steps",
        "300",
        "--out",
        str(run),
        "--seed",
        "3",
        "--resume",
        *TINY,
        cwd=tmp_path,
    )
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout.strip().splitlines()[-1])["steps_done"] == 300


@pytest.mark.parametrize(
    ("algo", "extra"),
    [
        pytest.param(
            "td3",
            ["--set", "td3.learning_starts=50", "--set", "td3.buffer_size=500"],
            marks=pytest.mark.slow,
        ),
        (
            "ppo",
            ["--set", "ppo.n_steps=64", "--set", "ppo.batch_size=32", "--set", "ppo.n_epochs=1"],
        ),
    ],
)
def test_other_algorithms_train(tmp_path, algo, extra):
    run = tmp_path / algo
    res = _armtraj(
        "rl",
        "train",
        "--algo",
        algo,
        "--steps",
        "128",
        "--out",
        str(run),
        "--distribution",
        str(Path(__file__).parents[1] / "envs" / "hera-free.yaml"),
        "--set",
        "train.eval_freq=64",
        "--set",
        "train.eval_episodes=1",
        "--set",
        "env.max_episode_steps=50",
        *extra,
        cwd=tmp_path,
    )
    assert res.returncode == 0, res.stderr
    assert (run / "model.zip").exists() and (run / "best_model.zip").exists()
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert cfg["distribution_spec"]["circle_count"] == [0, 0]


@pytest.mark.parametrize(
    "args",
    [
        ["rl", "train", "--algo", "sac", "--steps", "10", "--out", "x", "--set", "nope=1"],
        ["rl", "train", "--algo", "sac", "--steps", "10", "--out", "x", "--set", "env.dt=-1"],
        ["rl", "train", "--algo", "sac", "--steps", "10", "--out", "x", "--distribution", "mars"],
        ["rl", "eval", "--model", "missing-run", "--problems", "hera-reach", "--out", "y"],
    ],
)
def test_bad_input_is_one_line_exit_2(tmp_path, args):
    res = _armtraj(*args, cwd=tmp_path)
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_the_pd_law_is_a_method_of_rl_eval_and_of_the_evaluation(tmp_path):
    """`rl eval --model pd` rolls the hand-written PD law out; every rollout it calls ok the
    verifier passes, and on obstacle-free tasks it reaches the goal; `pd` is an eval method."""
    from armtraj.eval.methods import BUILTIN, MethodOptions

    free = {
        "schema": "armtraj.problem/1",
        "arm": "hera",
        "start": [2.356, 0.0],
        "goal": [1.2, 0.5],
        "body": None,
    }
    (tmp_path / "tasks").mkdir()
    (tmp_path / "tasks" / "free.json").write_text(json.dumps(free))
    res = _armtraj(
        *("rl", "eval", "--model", "pd", "--problems", "tasks", "--out", "out"),
        *("--exact-starts", "1"),
        cwd=tmp_path,
    )
    assert res.returncode == 0, res.stderr
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["model"] == "pd" and summary["verified_feasible_rate"] == 1.0
    assert summary["env_verifier_disagreements"] == 0
    traj = Trajectory.load(tmp_path / "out" / "free.json")
    # The ladder: every rung met, in order, the finest one at the rollout's end; the exact
    # optimum is faster than a PD law, and the summary's ratio is the rollout's own.
    exact = summary["tasks"][0]["exact_t_f"]
    assert 0 < exact < traj.t_f and summary["n_solvable"] == 1
    assert summary["median_t_f_over_exact"] == pytest.approx(traj.t_f / exact)
    rungs = summary["ladder"]
    assert [r["q_tol"] for r in rungs] == [0.1, 0.01, 0.001]
    assert {r["reached"] for r in rungs} == {1}
    ratios = [r["median_t_over_exact"] for r in rungs]
    assert ratios == sorted(ratios) and ratios[-1] == pytest.approx(traj.t_f / exact)
    assert traj.status == "ok" and verify(Problem.from_dict(free), traj).feasible
    run = BUILTIN["pd"](MethodOptions())
    again = run(Problem.from_dict(free))
    assert again.status == "ok" and again.t_f == pytest.approx(traj.t_f)


def test_a_residual_policy_starts_as_the_pd_law_and_its_governor_caps_the_speed(tmp_path):
    """Residual RL on the PD law (`env.base: pd`): before any update the trained model's
    deterministic action is zero, so its rollouts are the PD law's, step for step; any
    residual is held inside the speed governor."""
    from importlib.resources import files

    from armtraj.datagen.distributions import get_distribution
    from armtraj.envs.baselines import EnvConfig, load_policy, pd_policy, rollout

    config = str(files("armtraj.envs").joinpath("rl-residual-pd.yaml"))
    run = tmp_path / "run"
    res = _armtraj(
        *("rl", "train", "--algo", "sac", "--steps", "100", "--out", str(run)),
        *("--config", config, *TINY[2:]),  # the env's own horizon, as the PD law has
        cwd=tmp_path,
    )
    assert res.returncode == 0, res.stderr
    policy = load_policy(run)
    assert policy.env.base == "pd"
    dist = get_distribution("hera-reach")
    for i in range(3):
        problem = dist.sample(20240601, i)
        mine, pd = rollout(policy, problem), rollout(pd_policy(problem), problem)
        np.testing.assert_array_equal(mine.q, pd.q)
        assert mine.extra["base_controller"] == "pd"

    env = EnvConfig(action_mode="acceleration", base="pd").make()
    obs, _ = env.reset(seed=0)
    for _ in range(5):
        n = 2
        command = env.command(obs, np.ones(n))
        assert np.all(np.abs(obs[n : 2 * n] + command) <= env.speed_cap + 1e-6)
        obs, *_ = env.step(np.ones(n, np.float32))
    with pytest.raises(Exception, match="PD law commands accelerations"):
        EnvConfig(base="pd")


def test_the_pd_law_stops_at_the_goal_in_a_few_steps_once_off_its_speed_cap():
    """The law's gains are deadbeat for steps of held acceleration: from 2 cm of error at
    rest it is inside DESIGN.md's box (1e-3 rad, 1e-2 rad/s) within four steps (the
    proportional law it replaced, asking 0.5 e / dt, took eight), with no violation."""
    from armtraj.arm import hera_arm
    from armtraj.envs.baselines import EnvConfig, PDLaw

    arm = hera_arm()
    start = [0.3, 0.8]
    problem = Problem(arm=arm, start=start, goal=[0.32, 0.78], circles=[], body=None)
    env = EnvConfig(action_mode="acceleration").make()
    law = PDLaw(np.asarray(arm.velocity_limit), env.unwrapped.dt)
    obs, _ = env.reset(seed=0, options={"problem": problem})
    outcomes = []
    for _ in range(4):
        obs, _, terminated, _, info = env.step(law.predict(obs)[0])
        outcomes.append(info["outcome"])
        if terminated:
            break
    assert outcomes[-1] == "success" and set(outcomes[:-1]) <= {"running"}, outcomes


def test_the_residual_shield_keeps_the_speed_limits_the_governor_alone_cannot():
    """A residual that rides 99% of the speed limits: the PD law with that cap fails on a
    speed violation (the coupling within a held-torque step carries a joint past the speed
    it asked for), the shielded residual with the same cruise reaches the goal; `preview`
    gives the states `step` then passes through, to the bit."""
    from armtraj.datagen.distributions import get_distribution
    from armtraj.envs.baselines import EnvConfig, PDLaw

    problem = get_distribution("hera-reach").sample(7, 0)
    plain = EnvConfig(action_mode="acceleration").make()
    law = PDLaw(np.asarray(problem.arm.velocity_limit), plain.unwrapped.dt, speed_cap=0.99)
    obs, _ = plain.reset(seed=0, options={"problem": problem})
    for _ in range(200):
        obs, _, terminated, truncated, info = plain.step(law.predict(obs)[0])
        if terminated or truncated:
            break
    assert info["outcome"] == "speed"

    shielded = EnvConfig(action_mode="acceleration", base="pd", residual_scale=0.1).make()
    obs, _ = shielded.reset(seed=0, options={"problem": problem})
    for _ in range(200):
        toward_goal = np.sign(obs[6:8]).astype(np.float32)  # the residual's full +-1
        command = shielded.command(obs, toward_goal)
        preview = shielded.unwrapped.preview(command)
        obs, _, terminated, truncated, info = shielded.step(toward_goal)
        np.testing.assert_array_equal(preview[-1, :2], info["q"])
        np.testing.assert_array_equal(preview[-1, 2:], info["qd"])
        if terminated or truncated:
            break
    assert info["outcome"] == "success"


def test_the_tolerance_ladder_times_the_first_entry_into_each_box():
    from armtraj.envs.baselines import ladder_summary, ladder_times

    goal = np.array([1.0, 0.0])
    err = np.array([1.0, 0.5, 0.05, 0.005, 0.0005, 0.0002])
    q = goal + np.stack([err, -err], axis=1)
    qd = np.stack([np.array([0.0, 2.0, 0.5, 0.05, 0.005, 0.0])] * 2, axis=1)
    times = ladder_times(q, qd, goal, dt=0.01)
    assert times == pytest.approx({"0.1": 0.02, "0.01": 0.03, "0.001": 0.04})
    assert ladder_times(q[:4], qd[:4], goal, dt=0.01).keys() == {"0.1", "0.01"}
    rungs = ladder_summary([times, {"0.1": 0.1}, {}], [0.02, 0.05, None])
    assert [r["reached"] for r in rungs] == [2, 1, 1] and {r["of"] for r in rungs} == {2}
    assert rungs[0]["median_t_over_exact"] == pytest.approx(1.5)  # (1 + 2) / 2
    assert rungs[2]["median_t_over_exact"] == pytest.approx(2.0) and rungs[2]["rate"] == 0.5


def test_the_shipped_policy_is_loaded_by_name_and_judged_by_the_verifier(tmp_path):
    """`rl eval --model shipped` rolls out the policy in the package (a residual on the PD
    law); every rollout the env calls a success the verifier passes, and the reverse."""
    from armtraj.envs.baselines import CONFIG_FILE, load_policy, shipped_policy_dir

    assert (shipped_policy_dir() / CONFIG_FILE).is_file()
    assert (shipped_policy_dir() / "RL_CARD.md").is_file()
    assert load_policy("shipped").env.base == "pd"
    res = _armtraj(
        *("rl", "eval", "--model", "shipped", "--problems", "hera-reach", "--n", "3"),
        *("--seed", "20240601", "--out", "out", "--exact-starts", "0"),
        cwd=tmp_path,
    )
    assert res.returncode in (0, 1), res.stderr
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["n"] == 3 and summary["env_verifier_disagreements"] == 0
    assert summary["base_controller"] == "pd" and summary["model"].endswith("model.zip")
    for row in summary["tasks"]:
        traj = Trajectory.load(tmp_path / "out" / f"{row['task']}.json")
        problem = Problem.load(tmp_path / "out" / "problems" / f"{row['task']}.json")
        assert verify(problem, traj).feasible == (traj.status == "ok") == row["feasible"]


@pytest.mark.parametrize("algo", ["sac", "td3", "ppo"])
def test_every_algorithm_starts_a_residual_run_at_the_base_law(algo):
    from stable_baselines3.common.env_util import make_vec_env

    from armtraj.envs.baselines import (
        EnvConfig,
        _algo_class,
        _algo_kwargs,
        _start_at_base,
        resolve_config,
    )

    cfg = resolve_config(None, [])
    env = EnvConfig(action_mode="acceleration", base="pd")
    venv = make_vec_env(lambda: env.make("hera-reach"), n_envs=1, seed=0)
    model = _algo_class(algo)(env=venv, seed=0, verbose=0, **_algo_kwargs(algo, cfg[algo], 2))
    assert np.any(model.predict(venv.reset(), deterministic=True)[0] != 0)
    _start_at_base(model)
    np.testing.assert_array_equal(model.predict(venv.reset(), deterministic=True)[0], 0.0)
