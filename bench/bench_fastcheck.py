"""The planner's fast check against the reference verifier, on thousands of near misses.

DESIGN.md lets a faster check stand in for `armtraj.verify` inside the planner only if it is
at least as strict: it must never pass a trajectory that the reference rejects, for every
problem the format allows. This script measures that where the two could disagree, on
trajectories whose constraints lie a hair from the motion, on both sides:

- *Bases*: exact solutions (`armtraj.ocp.exact.solve`) of random tasks (rest pose to a random
  goal, 0-2 circles, the HERA body) for the HERA arm at N = 50 and at coarse grids N = 3..10
  (whose optima overshoot the speed limits between knots), for the 3-link ``planar3`` arm,
  and for HERA's links under gravity. Each is taken as solved, slowed down (speeds / k,
  torques / k^2) to within its speed limits or to around the reference's speed tolerance,
  and with jittered torques (1e-6 to 1e-3: goal near misses).
- *Placements* on each one's simulated motion (`armtraj.check.verifier.simulate`, densely):
  a circle whose closest approach is -1..+1 mm; a custom body (``{"poly", "x_range"}``) with
  a narrow bump (4-20 mm wide) or a steep wide one (6-20 cm) under a random link point,
  raised to a gap of -1..+1 mm; a joint limit -0.5..+0.5 mrad from the motion's extreme; a
  tool-speed limit and one joint-speed limit around the motion's peak (ratios 0.999-1.003,
  the reference's tolerance is 1.001); a torque limit within 3e-6 of the peak; and the task
  as it is.

Prints how many the reference rejects, how many of those the fast check passes (must be 0),
how many it rejects that the reference passes (its conservatism), and both median times;
then the same per family and placement.

    python bench/bench_fastcheck.py --n 2000            # about 5 minutes on one core
    nohup python bench/bench_fastcheck.py --n 10000 > fastcheck-10k.log 2>&1 &   # 25 min

Seed 0, 10^4 trajectories (394 solved tasks): the reference rejects 4340, the fast check
passes none of them and rejects 176 of the 5660 it passes (114 of them bumps of custom
bodies, where the profile's slope and curvature set the margins); medians 1.29 ms against
68 ms.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from dataclasses import dataclass, replace

import numpy as np

from armtraj.arm import REST_POSES, joint_positions_np, preset, tool_velocity_np
from armtraj.check.fastcheck import FastChecker
from armtraj.check.verifier import VerifyConfig, simulate, verify
from armtraj.errors import InputError
from armtraj.geometry import Body, body_gaps, circle_gaps
from armtraj.ocp.exact import solve
from armtraj.ocp.structure import OCPConfig
from armtraj.problem import Problem
from armtraj.trajectory import Trajectory

#: (family, arm, N): the bases' kinds, drawn in turn.
FAMILIES = (
    ("hera", "hera", 50),
    ("coarse", "hera", None),  # N drawn from 3..10
    ("planar3", "planar3", 50),
    ("hera", "hera", 50),
    ("coarse", "planar3", None),
    ("gravity", "hera-gravity", 50),
)
PLACEMENTS = ("as is", "circle", "bump", "joint limit", "tool speed", "joint speed", "torque")
#: Dense samples over a trajectory for placing constraints next to its motion.
DENSE_SAMPLES = 6000


@dataclass(frozen=True)
class Case:
    family: str
    perturbation: str
    placement: str
    problem: Problem
    traj: Trajectory


def arm_spec(name: str):
    """A problem file's arm field: a preset, or HERA's links under gravity (inline)."""
    if name == "hera-gravity":
        return {**preset("hera").to_dict(), "gravity": 9.81}
    return name


def random_task(rng: np.random.Generator, arm: str) -> Problem:
    """Rest pose to a random goal with 0-2 circles and the HERA body (redrawn until valid)."""
    n = 3 if arm == "planar3" else 2
    while True:
        goal = [rng.uniform(0.3, 2.8)] + list(rng.uniform(-1.5, 1.5, n - 1))
        circles = []
        for _ in range(rng.integers(0, 3)):
            rho, ang = rng.uniform(0.08, 0.3), rng.uniform(0.0, np.pi)
            circles.append([rho * np.cos(ang), rho * np.sin(ang), rng.uniform(0.015, 0.04)])
        d = {
            "schema": "armtraj.problem/1",
            "arm": arm_spec(arm),
            "start": list(REST_POSES["planar3" if n == 3 else "hera"]),
            "goal": goal,
            "circles": circles,
            "body": "hera",
        }
        try:
            return Problem.from_dict(d)
        except InputError:
            continue


def bases(rng: np.random.Generator, families=FAMILIES, log=None):
    """Solved tasks without end, the families in turn (unsolved draws are redrawn)."""
    solved = tries = 0
    while True:
        family, arm, N = families[tries % len(families)]
        tries += 1
        N = N or int(rng.integers(3, 11))
        problem = random_task(rng, arm)
        traj = solve(problem, config=OCPConfig(N=N, max_cpu_time=20.0), check=False)
        if traj.status != "ok":
            continue
        solved += 1
        if log:
            print(f"base {solved}: {family} {arm} N={N}", file=log)
        yield (family if family != "coarse" else f"coarse-{arm}"), problem, traj


def perturbations(rng: np.random.Generator, problem: Problem, traj: Trajectory):
    """(label, trajectory): as solved; slowed down to a peak joint speed ratio of 0.998-1
    (the optimum of a coarse grid or of planar3 overshoots between knots); slowed down to
    0.999-1.003 of the limits (around the reference's tolerance, 1.001); slowed down and
    with jittered torques (goal near misses). Under gravity only as solved and jittered."""
    limit = np.asarray(problem.arm.torque_limit)
    yield "optimal", traj
    slow = traj
    if problem.arm.gravity == 0:  # the same path in k times the time
        _, states = simulate(problem, traj)
        peak = float(np.max(np.abs(states[:, problem.arm.n :]) / problem.arm.velocity_limit))
        slow = scaled(traj, max(1.0, peak / rng.uniform(0.998, 1.0)))
        yield "slower", slow
        yield "at speed tolerance", scaled(traj, max(1.0, peak / rng.uniform(0.999, 1.003)))
    amp = 10 ** rng.uniform(-6, -3)
    tau = slow.tau * (1 + amp * rng.standard_normal(slow.tau.shape))
    yield "jittered", replace(slow, tau=np.clip(tau, -limit, limit))


def scaled(traj: Trajectory, k: float) -> Trajectory:
    """The same path in k times the time (no gravity): speeds / k, torques / k^2."""
    return replace(traj, t=traj.t * k, qd=traj.qd / k, tau=traj.tau / k**2)


def _with(problem: Problem, **fields) -> Problem:
    """The problem with some fields of its file changed, read back through the file format."""
    return Problem.from_dict({**problem.to_dict(), **fields})


def _arm_with(problem: Problem, **fields) -> dict:
    return {**problem.arm.to_dict(), **fields}


def place(rng, placement: str, problem: Problem, traj: Trajectory, motion) -> Problem | None:
    """The problem with one constraint placed next to the motion (q, qd dense), or None."""
    q, qd = motion
    arm, n = problem.arm, problem.arm.n
    for _ in range(20):
        try:
            if placement == "as is":
                return problem
            if placement == "circle":
                return _circle(rng, problem, q)
            if placement == "bump":
                return _bump(rng, problem, q)
            if placement == "joint limit":
                j, g = int(rng.integers(n)), rng.uniform(-5e-4, 5e-4)
                limits = [[-10.0, 10.0] for _ in range(n)]
                if rng.random() < 0.5:
                    limits[j][1] = float(q[:, j].max() + g)
                else:
                    limits[j][0] = float(q[:, j].min() - g)
                return _with(problem, arm=_arm_with(problem, joint_limits=limits))
            ratio = 1 + rng.uniform(-1e-3, 3e-3)
            if placement == "tool speed":
                peak = np.linalg.norm(tool_velocity_np(arm, q, qd), axis=-1).max()
                return _with(problem, tool_speed_limit=float(peak / ratio))
            if placement == "joint speed":
                j = int(rng.integers(n))
                v = list(arm.velocity_limit)
                v[j] = float(np.abs(qd[:, j]).max() / ratio)
                return _with(problem, arm=_arm_with(problem, velocity_limit=v))
            if placement == "torque":
                j = int(rng.integers(n))
                t = list(arm.torque_limit)
                t[j] = float(np.abs(traj.tau[:, j]).max() / (1 + rng.uniform(-3e-6, 3e-6)))
                return _with(problem, arm=_arm_with(problem, torque_limit=t))
        except (InputError, _Retry):
            continue
    return None


class _Retry(Exception):
    pass


def _circle(rng, problem: Problem, q: np.ndarray) -> Problem:
    """A circle whose closest approach to the motion is -1..+1 mm."""
    arm = problem.arm
    p = joint_positions_np(arm, q)
    i, link, s = int(rng.integers(len(q))), int(rng.integers(arm.n)), rng.uniform(0.2, 1.0)
    a, b = p[i, link], p[i, link + 1]
    d = (b - a) / np.linalg.norm(b - a)
    normal = np.array([-d[1], d[0]]) * rng.choice([-1.0, 1.0])
    centre = a + s * (b - a) + normal * rng.uniform(0.01, 0.04)
    closest = circle_gaps(arm, q, np.array([[*centre, 0.0]])).min()
    r = closest - rng.uniform(-1e-3, 1e-3)
    if r < 5e-3:
        raise _Retry
    return _with(problem, circles=[*map(list, problem.circles), [*map(float, centre), float(r)]])


def _bump(rng, problem: Problem, q: np.ndarray) -> Problem:
    """A body that is one bump under a link point, raised to a gap of -1..+1 mm."""
    arm = problem.arm
    lo, hi = int(0.05 * len(q)), int(0.95 * len(q))
    i = int(rng.integers(lo, hi))
    link = arm.n - 1 if rng.random() < 0.6 else int(rng.integers(arm.n))
    p = joint_positions_np(arm, q[i])
    x0 = float((p[link] + rng.uniform(0.05, 0.95) * (p[link + 1] - p[link]))[0])
    x0 += rng.uniform(-2e-3, 2e-3)
    if rng.random() < 0.5:  # narrow: a parabolic cap a few mm wide
        w, depth = rng.uniform(2e-3, 1e-2), rng.uniform(1e-3, 1e-2)
        poly = np.poly1d([-depth / w**2, 2 * depth / w**2 * x0, -depth / w**2 * x0**2])
    else:  # wide and steep: H (1 - u^2)^4, u = (x - x0) / w
        w, height = rng.uniform(0.03, 0.1), rng.uniform(5e-3, 3e-2)
        u = np.poly1d([1 / w, -x0 / w])
        poly = height * (1 - u**2) ** 4
    x_range = (x0 - w, x0 + w)
    coeffs = np.array(poly.coeffs, float)
    closest = body_gaps(arm, q, Body(tuple(coeffs), x_range)).min()
    if not np.isfinite(closest):
        raise _Retry
    coeffs[-1] += closest - rng.uniform(-1e-3, 1e-3)
    return _with(problem, body={"poly": [float(c) for c in coeffs], "x_range": list(x_range)})


def near_misses(rng: np.random.Generator, base, placements=PLACEMENTS):
    """Every case from the bases (an iterable of (family, problem, trajectory)): each
    perturbation of each base with each placement."""
    for family, problem, traj in base:
        for label, t in perturbations(rng, problem, traj):
            P = max(21, DENSE_SAMPLES // t.n_intervals)
            try:
                _, states = simulate(problem, t, VerifyConfig(points_per_interval=P))
            except FloatingPointError:
                yield Case(family, label, "as is", problem, t)
                continue
            n = problem.arm.n
            motion = (states[:, :n], states[:, n:])
            for placement in placements:
                placed = place(rng, placement, problem, t, motion)
                if placed is not None:
                    yield Case(family, label, placement, placed, t)


def checker_key(problem: Problem, N: int) -> tuple:
    """What a checker depends on: the arm's dynamics and the grid (limits come with tasks)."""
    a = problem.arm
    return (a.lengths, a.com, a.inertia, a.mass, a.gravity, N)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000, help="near-miss trajectories to check")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    rng = np.random.default_rng(args.seed)
    began = time.perf_counter()
    tasks: list = []

    def counted():
        for b in bases(rng, log=sys.stderr):
            tasks.append(b)
            yield b

    checkers: dict = {}
    outcome: Counter = Counter()
    by_row: dict[tuple[str, str], Counter] = {}
    fast_s, ref_s = [], []
    false_passes, errors = [], 0
    for case in near_misses(rng, counted()):
        if sum(outcome.values()) >= args.n:
            break
        key = checker_key(case.problem, case.traj.n_intervals)
        if key not in checkers:
            checkers[key] = FastChecker(case.problem.arm, case.traj.n_intervals)
        t0 = time.perf_counter()
        fast = checkers[key].check(case.problem, case.traj)
        t1 = time.perf_counter()
        try:
            ref = verify(case.problem, case.traj)
        except Exception as err:  # noqa: BLE001 - the reference's own failure is counted apart
            errors += 1
            print(f"reference raised on {case.family}/{case.placement}: {err!r}", file=sys.stderr)
            continue
        t2 = time.perf_counter()
        fast_s.append(t1 - t0)
        ref_s.append(t2 - t1)
        name = {
            (True, True): "both pass",
            (False, False): "both reject",
            (False, True): "fast rejects, reference passes",
            (True, False): "fast passes, reference rejects",
        }[(fast.feasible, ref.feasible)]
        outcome[name] += 1
        for row in ((case.family, "*"), ("*", case.placement)):
            by_row.setdefault(row, Counter())[name] += 1
        if fast.feasible and not ref.feasible:
            false_passes.append((case.family, case.perturbation, case.placement, ref.reason))
        done = sum(outcome.values())
        if done % 200 == 0:
            print(f"{done}/{args.n} checked, {time.perf_counter() - began:.0f} s", file=sys.stderr)

    total = sum(outcome.values())
    rejects = outcome["both reject"] + outcome["fast passes, reference rejects"]
    passes = total - rejects
    print(f"{total} near-miss trajectories from {len(tasks)} solved tasks (seed {args.seed})")
    print(f"reference rejects {rejects} ({100 * rejects / max(total, 1):.1f} %)")
    print(
        f"fast check passes that the reference rejects: {outcome['fast passes, reference rejects']}"
        f" (must be 0) {false_passes[:10]}"
    )
    print(
        f"fast check rejects that the reference passes: "
        f"{outcome['fast rejects, reference passes']} of {passes} the reference passes"
    )
    if errors:
        print(f"reference raised on {errors} trajectories (not counted)")
    print(
        f"median time per check: fast {1e3 * np.median(fast_s):.2f} ms, reference "
        f"{1e3 * np.median(ref_s):.0f} ms"
    )
    print(
        "| family / placement | trajectories | reference rejects | fast false passes | "
        "fast rejects, reference passes |"
    )
    print("|---|---|---|---|---|")
    for (family, placement), c in sorted(by_row.items(), key=lambda kv: kv[0][0] == "*"):
        label = family if placement == "*" else placement
        rej = c["both reject"] + c["fast passes, reference rejects"]
        print(
            f"| {label} | {sum(c.values())} | {rej} | {c['fast passes, reference rejects']} | "
            f"{c['fast rejects, reference passes']} |"
        )
    if outcome["fast passes, reference rejects"]:
        sys.exit(1)


if __name__ == "__main__":
    main()
