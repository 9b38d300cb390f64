"""What a residual on the PD law can gain: the law's gains and speed cap, the shield, and an
oracle search over fixed corrections on the tasks the law crashes on.

    python bench/bench_residual.py --n 80 --seed 7

Rolls deterministic controllers out in `ArmReach-v0` (acceleration actions) on seeded
hera-reach tasks and prints, per controller, the successes over the tasks the exact 2-start
solver solves, the median t_f over the exact optimum and the outcomes. Controllers: the PD
law with proportional gains (``0.5 e / dt``, the earlier law) and with the deadbeat gains
(`PDLaw`), the deadbeat law at higher speed caps, and `ResidualOnPD` with a fixed full
correction toward the goal (the shield keeps it within the limits). Then, on the tasks the law
ends in a collision, whether any of 81 fixed per-joint corrections (the residual's range, held
for the whole motion) or of 75 goal offsets held for the first 5-20 steps avoids it.
"""

from __future__ import annotations

import argparse
import itertools

import numpy as np

from armtraj.datagen.distributions import get_distribution
from armtraj.envs.baselines import EnvConfig, PDLaw
from armtraj.ocp.exact import solve


def proportional(obs: np.ndarray, v: np.ndarray, dt: float, cap: float = 0.9) -> np.ndarray:
    """The earlier law: ask for 0.5 e / dt (capped), reach it in one step."""
    n = len(v)
    wanted = np.clip(0.5 * obs[3 * n : 4 * n] / dt / v, -cap, cap)
    return np.clip(wanted - obs[n : 2 * n], -1, 1).astype(np.float32)


def run(env, problem, act) -> tuple[str, float]:
    """Roll ``act(obs, step)`` out on ``problem``: the outcome and the time at the end."""
    obs, _ = env.reset(seed=0, options={"problem": problem})
    info = {"outcome": "running", "t": 0.0}
    for k in range(200):
        obs, _, terminated, truncated, info = env.step(act(obs, k))
        if terminated or truncated:
            break
    return info["outcome"], info["t"]


def row(name: str, results: list[tuple[str, float]], exact: list[float]) -> None:
    ratios = [t / e for (o, t), e in zip(results, exact, strict=True) if o == "success"]
    outcomes: dict[str, int] = {}
    for o, _ in results:
        outcomes[o] = outcomes.get(o, 0) + 1
    median = f"{np.median(ratios):.3f}" if ratios else "-"
    print(f"| {name} | {len(ratios)} / {len(results)} | {median} | {outcomes} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n", type=int, default=80, help="hera-reach tasks drawn")
    parser.add_argument("--seed", type=int, default=7, help="distribution seed")
    args = parser.parse_args()

    problems, exact = [], []
    for p in get_distribution("hera-reach").samples(args.seed, args.n):
        traj = solve(p, starts=2)
        if traj.status == "ok":
            problems.append(p)
            exact.append(float(traj.t[-1]))
    print(f"{len(problems)} of {args.n} tasks solved by the exact 2-start solver\n")
    plain = EnvConfig(action_mode="acceleration").make()
    dt = plain.unwrapped.dt

    print("| controller | successes | median t_f / exact | outcomes |\n|---|---|---|---|")

    def law(p, cap=0.9):
        pd = PDLaw(np.asarray(p.arm.velocity_limit), dt, speed_cap=cap)
        return lambda obs, k: pd.predict(obs)[0]

    def proportional_law(p):
        v = np.asarray(p.arm.velocity_limit)
        return lambda obs, k: proportional(obs, v, dt)

    row(
        "PD, proportional (0.5 e / dt), cap 0.9",
        [run(plain, p, proportional_law(p)) for p in problems],
        exact,
    )
    for cap in (0.9, 0.93, 0.95, 0.97, 0.99):
        row(f"PD, deadbeat, cap {cap}", [run(plain, p, law(p, cap)) for p in problems], exact)
    for scale in (0.1, 0.2):
        shielded = EnvConfig(action_mode="acceleration", base="pd", residual_scale=scale).make()
        toward = lambda obs, k: np.sign(obs[6:8]).astype(np.float32)  # noqa: E731
        results = [run(shielded, p, toward) for p in problems]
        row(f"ResidualOnPD {scale}, full correction toward the goal", results, exact)

    crashed = [i for i, p in enumerate(problems) if run(plain, p, law(p))[0] == "collision"]
    print(f"\nThe deadbeat law crashes on {len(crashed)} solvable tasks; oracle searches:")
    for scale in (0.2, 0.5):
        env = EnvConfig(action_mode="acceleration", base="pd", residual_scale=scale).make()
        grid = [np.array(c) for c in itertools.product(np.linspace(-1, 1, 9), repeat=2)]
        fixed = sum(
            any(
                run(env, problems[i], lambda o, k, c=c: (np.sign(o[6:8]) * c).astype(np.float32))[0]
                == "success"
                for c in grid
            )
            for i in crashed
        )
        print(f"- fixed corrections of ResidualOnPD {scale} (81 per task): {fixed} avoided")
    offsets = [np.array(d) for d in itertools.product(np.linspace(-0.8, 0.8, 5), repeat=2)]

    def offset_law(p, d, hold):
        pd = PDLaw(np.asarray(p.arm.velocity_limit), dt)

        def act(obs, k):
            seen = obs.copy()
            if k < hold:
                seen[6:8] += d  # the law steers to goal + d for the first `hold` steps
            return pd.predict(seen)[0]

        return act

    fixed = sum(
        any(
            run(plain, problems[i], offset_law(problems[i], d, hold))[0] == "success"
            for d in offsets
            for hold in (5, 10, 20)
        )
        for i in crashed
    )
    print(f"- goal offsets up to 0.8 rad held 5-20 steps (75 per task): {fixed} avoided")
    ratios = [
        exact[i]
        / float(
            np.max(
                np.abs(np.subtract(problems[i].goal, problems[i].start))
                / np.asarray(problems[i].arm.velocity_limit)
            )
        )
        for i in crashed
    ]
    print(f"- their exact t_f over the straight-line time: {np.round(sorted(ratios), 2)}")


if __name__ == "__main__":
    main()
