"""stable-baselines3 baselines on `ArmReach-v0`: configuration, training, deterministic rollouts.

A run folder holds ``config.yaml`` (the resolved configuration and the command), ``model.zip``
(final), ``best_model.zip`` (best on the fixed held-out evaluation tasks), ``checkpoints/``
(SB3 zips with replay buffers, for ``--resume``), ``evaluations.npz`` and ``train.json``.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import asdict, dataclass, field
from importlib.resources import files
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import yaml
from tqdm import tqdm

from armtraj.check.tolerances import LADDER, LADDER_QD_PER_Q
from armtraj.datagen.distributions import get_distribution
from armtraj.envs import ENV_ID
from armtraj.envs.arm_reach import ACTION_MODES, RewardConfig
from armtraj.errors import InputError
from armtraj.io import write_json
from armtraj.plotting import pyplot
from armtraj.problem import Problem
from armtraj.trajectory import SCHEMA as TRAJECTORY_SCHEMA
from armtraj.trajectory import Trajectory

#: The stable-baselines3 algorithms a run can use.
ALGOS = ("sac", "td3", "ppo")
#: File names inside a run folder.
CONFIG_FILE, FINAL_MODEL, BEST_MODEL = "config.yaml", "model.zip", "best_model.zip"
#: The name `load_policy` reads as the policy shipped in the package (`shipped_policy_dir`).
SHIPPED = "shipped"
#: Base controllers a policy's action can be a residual on (None: the action is the command).
BASES = (None, "pd")


@dataclass(frozen=True)
class EnvConfig:
    """Constructor arguments of `ArmReach-v0` used by a run (the ``env`` section)."""

    dt: float = 0.01  #: control period (s)
    substeps: int = 20  #: RK4 steps per control period
    max_circles: int = 3  #: circle slots in the observation
    max_episode_steps: int = 200  #: truncation horizon (steps)
    reward: dict[str, float] = field(default_factory=dict)  #: RewardConfig fields
    action_mode: str = "torque"  #: "torque" or "acceleration" (see ArmReachEnv)
    base: str | None = None  #: "pd": the action is a residual on `PDLaw` (`ResidualOnPD`)
    residual_scale: float = 0.5  #: the residual's range, in acceleration-action units

    def __post_init__(self) -> None:
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise InputError(f"env.dt: must be positive, got {self.dt}")
        if self.action_mode not in ACTION_MODES:
            raise InputError(f"env.action_mode: expected one of {ACTION_MODES}")
        if self.substeps < 1 or self.max_circles < 0 or self.max_episode_steps < 1:
            raise InputError("env: substeps >= 1, max_circles >= 0, max_episode_steps >= 1")
        try:
            RewardConfig(**self.reward)
        except (TypeError, ValueError) as err:
            raise InputError(f"env.reward: {err}") from None
        if self.base not in BASES:
            raise InputError(f"env.base: expected one of {BASES}, got {self.base!r}")
        if self.base == "pd" and self.action_mode != "acceleration":
            raise InputError("env.base: the PD law commands accelerations (action_mode)")
        if not (math.isfinite(self.residual_scale) and self.residual_scale > 0):
            raise InputError(f"env.residual_scale: must be positive, got {self.residual_scale}")

    def make_kwargs(self, distribution: str) -> dict[str, Any]:
        """Keyword arguments for ``gymnasium.make``."""
        return {
            "distribution": distribution,
            "dt": self.dt,
            "substeps": self.substeps,
            "max_circles": self.max_circles,
            "reward": dict(self.reward),
            "action_mode": self.action_mode,
            "horizon_steps": self.max_episode_steps,
            "max_episode_steps": self.max_episode_steps,
        }

    def make(self, distribution: str = "hera-reach") -> gym.Env:
        """The env a policy of this run acts in: `ArmReach-v0`, wrapped in its base if any."""
        env = gym.make(ENV_ID, **self.make_kwargs(distribution))
        return env if self.base is None else ResidualOnPD(env, self.residual_scale)


@dataclass(frozen=True)
class RLTrainConfig:
    """An RL run's training-loop settings (the ``train`` section of ``rl.yaml``).

    Not `armtraj.train.loop.TrainConfig`, which configures the trajectory network's training.
    """

    n_envs: int = 1  #: parallel environments
    eval_freq: int = 10_000  #: steps between evaluations
    eval_episodes: int = 50  #: fixed held-out tasks per evaluation
    eval_seed: int = 1_000_003  #: distribution seed of those tasks
    checkpoint_freq: int = 50_000  #: steps between checkpoints
    max_minutes: float | None = None  #: wall-clock budget (min); None for no limit
    torch_threads: int = 1  #: torch intra-op threads

    def __post_init__(self) -> None:
        for name in ("n_envs", "eval_freq", "eval_episodes", "checkpoint_freq", "torch_threads"):
            if getattr(self, name) < 1:
                raise InputError(f"train.{name}: must be at least 1, got {getattr(self, name)}")
        if self.max_minutes is not None and not self.max_minutes > 0:
            raise InputError(f"train.max_minutes: must be positive, got {self.max_minutes}")


# ----------------------------------------------------------------------- configuration


def default_config() -> dict[str, Any]:
    """The packaged ``rl.yaml``."""
    return yaml.safe_load(files("armtraj.envs").joinpath("rl.yaml").read_text())


def _merge(base: dict, over: dict, where: str = "") -> dict:
    out = copy.deepcopy(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict) and key != "policy_kwargs":
            out[key] = _merge(out[key], value, f"{where}{key}.")
        else:
            out[key] = copy.deepcopy(value)
    return out


def resolve_config(
    config_file: str | Path | None = None, overrides: list[str] | tuple[str, ...] = ()
) -> dict[str, Any]:
    """Defaults, merged with a YAML file, then ``section.key=value`` overrides (YAML values)."""
    cfg = default_config()
    if config_file is not None:
        path = Path(config_file)
        try:
            data = yaml.safe_load(path.read_text())
        except OSError as err:
            raise InputError(f"config file {path}: {err.strerror}") from None
        except yaml.YAMLError as err:
            raise InputError(f"config file {path}: invalid YAML ({err})") from None
        if not isinstance(data, dict):
            raise InputError(f"config file {path}: expected a mapping")
        unknown = set(data) - set(cfg)
        if unknown:
            raise InputError(f"config file {path}: unknown sections {sorted(unknown)}")
        cfg = _merge(cfg, data)
    for item in overrides:
        key, sep, value = item.partition("=")
        parts = key.split(".")
        if not sep or len(parts) < 2 or parts[0] not in cfg:
            raise InputError(f"--set {item!r}: expected SECTION.KEY=VALUE, sections {list(cfg)}")
        node = cfg
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = yaml.safe_load(value)
    EnvConfig(**cfg["env"])
    RLTrainConfig(**cfg["train"])
    return cfg


def _algo_class(algo: str):
    import stable_baselines3 as sb3  # heavy: stable-baselines3 (the optional extra armtraj[rl])

    return {"sac": sb3.SAC, "td3": sb3.TD3, "ppo": sb3.PPO}[algo]


def _algo_kwargs(algo: str, section: dict[str, Any], n_actions: int) -> dict[str, Any]:
    kwargs = dict(section)
    if algo == "td3":
        from stable_baselines3.common.noise import NormalActionNoise  # heavy: stable-baselines3

        std = float(kwargs.pop("action_noise_std", 0.1))
        kwargs["action_noise"] = NormalActionNoise(np.zeros(n_actions), std * np.ones(n_actions))
    return kwargs


# ---------------------------------------------------------------------------- training


class FixedTasks(gym.Wrapper):
    """Resets cycle through a fixed list of problems: the same held-out tasks at every eval."""

    def __init__(self, env: gym.Env, problems: list[Problem]):
        super().__init__(env)
        self._problems = problems
        self._i = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reset on the next fixed task (an explicit ``options["problem"]`` wins)."""
        options = dict(options or {})
        options.setdefault("problem", self._problems[self._i % len(self._problems)])
        self._i += 1
        return self.env.reset(seed=seed, options=options)


def _callbacks(total: int, budget_s: float | None, start_steps: int):
    from stable_baselines3.common.callbacks import BaseCallback  # heavy: stable-baselines3

    class Progress(BaseCallback):
        """tqdm bar (SB3's own bar needs `rich`) and the wall-clock budget."""

        def _on_training_start(self) -> None:
            self.began = time.monotonic()
            self.bar = tqdm(total=total, initial=start_steps, unit="step", mininterval=5.0)

        def _on_step(self) -> bool:
            self.bar.n = self.num_timesteps
            self.bar.refresh() if self.n_calls % 1000 == 0 else None
            return budget_s is None or time.monotonic() - self.began < budget_s

        def _on_training_end(self) -> None:
            self.bar.n = self.num_timesteps
            self.bar.close()

    return Progress()


def _eval_callback():
    from stable_baselines3.common.callbacks import EvalCallback  # heavy: stable-baselines3

    class EvalFromStart(EvalCallback):
        """SB3's EvalCallback, plus an evaluation of the untrained policy: a fresh run's
        learning curve starts at step 0 (for a residual run, the base law's own score)."""

        def _init_callback(self) -> None:
            super()._init_callback()
            if self.model.num_timesteps == 0:
                self._on_step()  # n_calls is 0 here: the evaluation branch runs

    return EvalFromStart


def _latest_checkpoint(run: Path) -> tuple[Path, Path | None, int] | None:
    found = []
    for path in (run / "checkpoints").glob("rl_model_*_steps.zip"):
        try:
            found.append((int(path.stem.split("_")[-2]), path))
        except ValueError:
            continue
    if not found:
        return None
    steps, path = max(found)
    buffer = run / "checkpoints" / f"rl_model_replay_buffer_{steps}_steps.pkl"
    return path, buffer if buffer.exists() else None, steps


def train(
    algo: str,
    steps: int,
    out: str | Path,
    *,
    distribution: str = "hera-reach",
    seed: int = 0,
    config: dict[str, Any] | None = None,
    resume: bool = False,
    command: str = "",
) -> dict[str, Any]:
    """Train ``algo`` for ``steps`` environment steps into run folder ``out``; returns a summary."""
    # heavy: torch and stable-baselines3 (the optional extra armtraj[rl])
    import torch
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.utils import set_random_seed

    if algo not in ALGOS:
        raise InputError(f"algo: expected one of {ALGOS}, got {algo!r}")
    if steps < 1:
        raise InputError(f"steps: must be at least 1, got {steps}")
    cfg = copy.deepcopy(config) if config is not None else resolve_config()
    env_cfg, train_cfg = EnvConfig(**cfg["env"]), RLTrainConfig(**cfg["train"])
    dist = get_distribution(distribution)  # fails early on a bad name
    run = Path(out)
    run.mkdir(parents=True, exist_ok=True)
    resolved = {
        "algo": algo,
        "steps": steps,
        "distribution": distribution,
        "distribution_spec": dist.to_dict(),
        "seed": seed,
        "command": command,
        "env": asdict(env_cfg),
        "train": asdict(train_cfg),
        algo: cfg[algo],
    }
    (run / CONFIG_FILE).write_text(yaml.safe_dump(resolved, sort_keys=False))

    torch.set_num_threads(train_cfg.torch_threads)
    set_random_seed(seed)
    venv = make_vec_env(lambda: env_cfg.make(distribution), n_envs=train_cfg.n_envs, seed=seed)
    eval_problems = dist.samples(train_cfg.eval_seed, train_cfg.eval_episodes)
    eval_env = make_vec_env(
        lambda: FixedTasks(env_cfg.make(distribution), eval_problems), n_envs=1, seed=seed + 1
    )
    cls = _algo_class(algo)
    latest = _latest_checkpoint(run) if resume else None
    if latest is not None:
        path, buffer, done = latest
        model = cls.load(path, env=venv, seed=seed)
        if buffer is not None and hasattr(model, "load_replay_buffer"):
            model.load_replay_buffer(buffer)
    else:
        done = 0
        algo_kwargs = _algo_kwargs(algo, cfg[algo], venv.action_space.shape[0])
        model = cls(env=venv, seed=seed, verbose=0, **algo_kwargs)
        if env_cfg.base is not None:
            _start_at_base(model)
    callbacks = CallbackList(
        [
            _eval_callback()(
                eval_env,
                n_eval_episodes=train_cfg.eval_episodes,
                eval_freq=max(train_cfg.eval_freq // train_cfg.n_envs, 1),
                best_model_save_path=str(run),
                log_path=str(run),
                deterministic=True,
                verbose=0,
            ),
            CheckpointCallback(
                max(train_cfg.checkpoint_freq // train_cfg.n_envs, 1),
                str(run / "checkpoints"),
                save_replay_buffer=algo != "ppo",
            ),
            _callbacks(
                steps, None if train_cfg.max_minutes is None else 60 * train_cfg.max_minutes, done
            ),
        ]
    )
    began = time.perf_counter()
    model.learn(max(steps - done, 0), callback=callbacks, reset_num_timesteps=latest is None)
    wall = time.perf_counter() - began
    model.save(run / FINAL_MODEL)
    summary = {
        "algo": algo,
        "steps_done": int(model.num_timesteps),
        "wall_s": round(wall, 1),
        "steps_per_s": round((model.num_timesteps - done) / max(wall, 1e-9), 1),
    }
    evals = run / "evaluations.npz"
    if evals.exists():
        data = np.load(evals)
        summary["eval_timesteps"] = data["timesteps"].tolist()
        summary["eval_mean_reward"] = data["results"].mean(axis=1).round(3).tolist()
        if "successes" in data and len(data["successes"]):
            summary["eval_success_rate"] = data["successes"].mean(axis=1).round(3).tolist()
    write_json(run / "train.json", summary)
    if evals.exists():
        plot_learning_curve(run)
    venv.close()
    eval_env.close()
    return summary


def plot_learning_curve(run: str | Path) -> Path:
    """``RUN/learning_curve.png``: success rate, mean return and the mean time to the goal of
    the successful episodes on the held-out evaluation tasks against training steps, from
    ``RUN/evaluations.npz``."""
    run = Path(run)
    data = np.load(run / "evaluations.npz")
    steps = data["timesteps"]
    config = run / CONFIG_FILE
    dt = yaml.safe_load(config.read_text())["env"]["dt"] if config.exists() else EnvConfig().dt
    plt = pyplot()
    fig, (top, middle, bottom) = plt.subplots(3, 1, figsize=(6, 7), sharex=True)
    if "successes" in data and len(data["successes"]):
        success = data["successes"].astype(bool)
        top.plot(steps, 100 * success.mean(axis=1), "o-", ms=3)
        # The time to the goal, over the successful episodes of each evaluation.
        seconds = [
            float(np.mean(lengths[ok])) * dt if ok.any() else np.nan
            for lengths, ok in zip(data["ep_lengths"], success, strict=True)
        ]
        bottom.plot(steps, seconds, "o-", ms=3, color="#27ae60")
    top.set_ylabel("success on held-out tasks (%)")
    middle.plot(steps, data["results"].mean(axis=1), "o-", ms=3, color="#eb5757")
    middle.set_ylabel("mean return")
    bottom.set_ylabel("mean time to goal,\nsuccesses (s)")
    bottom.set_xlabel("environment steps")
    for ax in (top, middle, bottom):
        ax.grid(alpha=0.3)
    fig.suptitle(f"{run.name}: {data['results'].shape[1]} held-out tasks per evaluation")
    fig.tight_layout()
    path = run / "learning_curve.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _start_at_base(model) -> None:
    """Zero the policy's output layer, so the untrained deterministic policy is the base law.

    The learning curve then starts at the base controller's score instead of at a random
    residual's; the algorithm still explores around it (SAC's and PPO's standard deviation,
    TD3's action noise are unchanged). The mean action's last layer: ``actor.mu`` for SAC and
    TD3 (and TD3's target actor), ``policy.action_net`` for PPO.
    """
    import torch  # heavy: torch

    actors = [getattr(model, name, None) for name in ("actor", "actor_target")]
    outputs = [a.mu for a in actors if a is not None] or [model.policy.action_net]
    for output in outputs:
        last = [m for m in output.modules() if isinstance(m, torch.nn.Linear)][-1]
        with torch.no_grad():
            last.weight.zero_()
            last.bias.zero_()


# ---------------------------------------------------------------------------- rollouts


@dataclass
class Policy:
    """A trained SB3 model with the env settings it was trained with."""

    model: Any  #: the SB3 algorithm object (``predict`` is used)
    env: EnvConfig  #: env settings of the run
    source: str = ""  #: where it was loaded from


def shipped_policy_dir() -> Path:
    """The RL policy shipped in the package: a run folder (config, model, card)."""
    return Path(str(files("armtraj").joinpath("shipped", "rl")))


def load_policy(path: str | Path) -> Policy:
    """Load a run folder (best model if present, else final), one of its zip files, or
    ``"shipped"``: the policy shipped in the package."""
    path = shipped_policy_dir() if str(path) == SHIPPED else Path(path)
    run = path if path.is_dir() else path.parent
    if run.name == "checkpoints":
        run = run.parent
    cfg_path = run / CONFIG_FILE
    if not cfg_path.exists():
        raise InputError(f"model {path}: no {CONFIG_FILE} in {run} (not an `rl train` run)")
    cfg = yaml.safe_load(cfg_path.read_text())
    if path.is_dir():
        path = run / BEST_MODEL if (run / BEST_MODEL).exists() else run / FINAL_MODEL
    if not path.exists():
        raise InputError(f"model {path}: file not found")
    algo = cfg.get("algo")
    if algo not in ALGOS:
        raise InputError(f"{cfg_path}: algo must be one of {ALGOS}, got {algo!r}")
    model = _algo_class(algo).load(path, device="cpu")
    return Policy(model=model, env=EnvConfig(**cfg["env"]), source=str(path))


class PDLaw:
    """Hand-written PD law for the acceleration action mode, blind to circles: a yardstick.

    Asks for the speed ``error / dt - qd / 2`` (capped at 90% of the limit) and the
    acceleration that reaches it in one step, reading ``goal - q`` and ``qd / v_limit`` from
    the observation. The gains are the deadbeat ones for this env's steps, over which the
    acceleration is held: the speed moves linearly from ``qd`` to the asked ``s``, so the step
    covers ``(qd + s) dt / 2``, and asking ``e / dt - qd / 2`` leaves the error ``s dt / 2``
    that the next step, asking zero, covers while stopping. Off the cap the law reaches the
    goal at rest in two steps (on the model's inverse dynamics; the coupling within a step
    leaves a small remainder that the next steps shrink). The proportional law ``0.5 e / dt``
    it replaces only halved the error per step (docs/rl.md).
    """

    def __init__(self, velocity_limit: np.ndarray, dt: float, speed_cap: float = 0.9):
        self.v, self.dt, self.speed_cap = np.asarray(velocity_limit, float), dt, speed_cap

    def predict(self, obs: np.ndarray, deterministic: bool = True):
        """The action for ``obs`` and no state, as an SB3 model's ``predict`` returns."""
        n = len(self.v)
        error, speed = obs[3 * n : 4 * n], obs[n : 2 * n]
        wanted = np.clip(error / self.dt / self.v - speed / 2, -self.speed_cap, self.speed_cap)
        return np.clip(wanted - speed, -1.0, 1.0).astype(np.float32), None


class ResidualOnPD(gym.Wrapper):
    """Residual RL: the agent's action corrects the PD law's instead of replacing it.

    The command sent to `ArmReach-v0` (acceleration mode) is
    ``pd(obs) + shrink * residual_scale * gate * action``, held inside a speed governor: the
    speed it asks for (``qd / v_limit + command``) stays within +-``speed_cap``. The gate
    ``min(1, max|goal - q| / gate_distance)`` fades the residual out over the last few
    centiradians, so the final stop to DESIGN.md's 1e-3 rad is the PD law's. ``shrink`` is a
    one-step shield on the env's own simulation (`ArmReachEnv.preview`): 1 unless the step
    would pass a speed limit somewhere inside it, then halved until it does not (at most
    ``shield_halvings`` times, then 0). The governor alone cannot keep the limits: the torque
    is held over the step, so when one joint brakes or speeds up hard the coupling carries
    the other 1-3% past the speed it asked for (the PD law at a 99% cap fails 21 of 69
    solvable tasks that way, docs/rl.md), and a violation ends the episode. With a zero
    action the wrapper is the PD law exactly (the governor never binds on it: the law asks
    for at most 90% of the limit; the shield only ever shrinks the residual), which is where
    training starts (`_start_at_base`). The env and its checks are unchanged: the agent still
    fails on any collision, and on a speed violation the law's own command would make.
    """

    def __init__(
        self,
        env: gym.Env,
        residual_scale: float = 0.5,
        gate_distance: float = 0.05,
        speed_cap: float = 0.99,
        shield_halvings: int = 3,
    ):
        super().__init__(env)
        self.residual_scale, self.gate_distance = residual_scale, gate_distance
        self.speed_cap, self.shield_halvings = speed_cap, shield_halvings
        self._obs: np.ndarray | None = None

    def command(self, obs: np.ndarray, action: np.ndarray) -> np.ndarray:
        """The acceleration command for the agent's ``action`` in ``obs`` (the env's state)."""
        env = self.env.unwrapped
        n = env.n
        base, _ = PDLaw(np.asarray(env.problem.arm.velocity_limit), env.dt).predict(obs)
        gate = min(1.0, float(np.max(np.abs(obs[3 * n : 4 * n]))) / self.gate_distance)
        residual = self.residual_scale * gate * np.clip(np.asarray(action, float), -1, 1)
        speed = obs[n : 2 * n]
        shrink = 1.0
        for _ in range(self.shield_halvings + 1):
            cmd = np.clip(base + shrink * residual, -self.speed_cap - speed, self.speed_cap - speed)
            cmd = np.clip(cmd, -1, 1).astype(np.float32)
            if not np.any(residual) or not env.exceeds_speed_limits(env.preview(cmd)):
                return cmd
            shrink *= 0.5
        return base  # the law's own command: the residual shrunk to 0

    def reset(self, **kwargs):
        """Reset the env and remember the observation the next command is computed from."""
        obs, info = self.env.reset(**kwargs)
        self._obs = obs
        return obs, info

    def step(self, action):
        """Step the env with the PD law's command plus the gated residual."""
        if self._obs is None:
            raise RuntimeError("ResidualOnPD.step: call reset() first")
        obs, reward, terminated, truncated, info = self.env.step(self.command(self._obs, action))
        self._obs = obs
        return obs, reward, terminated, truncated, info


def pd_policy(problem: Problem) -> Policy:
    """The PD law (`PDLaw`) as a policy for ``problem``'s arm, in the env's acceleration mode:
    the method ``pd`` of `armtraj eval` and `armtraj rl eval --model pd`."""
    env = EnvConfig(action_mode="acceleration")
    return Policy(PDLaw(np.asarray(problem.arm.velocity_limit), env.dt), env, "pd")


def ladder_times(q: np.ndarray, qd: np.ndarray, goal: np.ndarray, dt: float) -> dict[str, float]:
    """The first time (s) each rung of the tolerance ladder is met along a rollout's states.

    ``q``, ``qd`` are the states after each step, up to the last valid one (a state reached
    through a violation must not be passed in); a rung never met is absent. Keys are the
    rungs' goal tolerances as written by ``format(tol, "g")`` (``"0.1"``, ``"0.01"``, ...).
    """
    err = np.max(np.abs(q - goal), axis=1)
    speed = np.max(np.abs(qd), axis=1)
    times = {}
    for tol in LADDER:
        inside = np.flatnonzero((err <= tol) & (speed <= tol * LADDER_QD_PER_Q))
        if len(inside):
            times[format(tol, "g")] = float(inside[0] * dt)
    return times


def ladder_summary(ladders: list[dict[str, float]], exact_t_f: list[float | None]) -> list[dict]:
    """Per rung of the ladder: how many rollouts met it, and their time over the exact optimum.

    ``ladders`` are the rollouts' ``ladder_t``; ``exact_t_f`` the verified exact optimum of each
    task (None where the exact solver found none). Rates are over the tasks with an optimum
    (all tasks where none has one), times over the exact t_f over those that met the rung.
    """
    solvable = [i for i, t in enumerate(exact_t_f) if t is not None]
    pool = solvable or list(range(len(ladders)))
    out = []
    for tol in LADDER:
        key = format(tol, "g")
        met = [i for i in pool if key in ladders[i]]
        ratios = [ladders[i][key] / exact_t_f[i] for i in met if exact_t_f[i] is not None]
        out.append(
            {
                "q_tol": tol,
                "qd_tol": tol * LADDER_QD_PER_Q,
                "reached": len(met),
                "of": len(pool),
                "rate": len(met) / len(pool) if pool else None,
                "median_t_over_exact": float(np.median(ratios)) if ratios else None,
            }
        )
    return out


def rollout(policy_or_run_dir: Policy | Any | str | Path, problem: Problem) -> Trajectory:
    """Run the policy deterministically on one task: the executed torques as a Trajectory.

    ``policy_or_run_dir`` is a :class:`Policy`, a bare SB3 model (default env settings) or a
    run folder / model zip (loaded on every call: pass a :func:`load_policy` result for many
    tasks). Status is ``ok`` when the env reported success, else ``failed`` (the message
    says why); ``solve_time_s`` is the whole rollout's wall time (inference and simulation),
    ``extra`` has the per-step inference and wall times.
    """
    if isinstance(policy_or_run_dir, (str, Path)):
        policy = load_policy(policy_or_run_dir)
    elif isinstance(policy_or_run_dir, Policy):
        policy = policy_or_run_dir
    else:
        policy = Policy(model=policy_or_run_dir, env=EnvConfig())
    env = policy.env.make("hera-reach")
    began = time.perf_counter()
    obs, info = env.reset(seed=0, options={"problem": problem})
    n = problem.arm.n
    qs, qds, taus, infer = [info["q"]], [info["qd"]], [], []
    outcome, terminated, truncated = "running", False, False
    while not (terminated or truncated):
        t0 = time.perf_counter()
        action, _ = policy.model.predict(obs, deterministic=True)
        infer.append(time.perf_counter() - t0)
        action = np.clip(np.asarray(action, float).reshape(n), -1.0, 1.0)
        obs, _, terminated, truncated, info = env.step(action.astype(np.float32))
        taus.append(info["tau"])
        qs.append(info["q"])
        qds.append(info["qd"])
        outcome = info["outcome"]
    wall = time.perf_counter() - began
    env.close()
    steps = len(taus)
    valid = len(qs) - (outcome not in ("running", "success"))  # a failure's state is not
    ladder = ladder_times(
        np.asarray(qs[:valid]), np.asarray(qds[:valid]), np.asarray(problem.goal), policy.env.dt
    )
    if outcome == "success":
        status, message = "ok", f"reached the goal in {steps} steps"
    elif truncated and outcome == "running":
        status, message = "failed", f"timeout: goal not reached in {steps} steps"
    else:
        status, message = "failed", f"episode ended by {outcome} at step {steps}"
    return Trajectory.from_dict(  # the rollout as its trajectory file holds it
        {
            "schema": TRAJECTORY_SCHEMA,
            "t": np.arange(steps + 1) * policy.env.dt,
            "q": np.asarray(qs),
            "qd": np.asarray(qds),
            "tau": np.asarray(taus),
            "status": status,
            "method": "rl",
            "solve_time_s": wall,
            "iterations": steps,
            "message": message,
            "outcome": "timeout" if truncated and outcome == "running" else outcome,
            "policy": policy.source,
            "base_controller": policy.env.base,
            "ladder_t": ladder,
            "inference_time_per_step_s": float(np.median(infer)),
            "wall_time_per_step_s": wall / max(steps, 1),
        }
    )
