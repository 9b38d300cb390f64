"""Which trajectory parameterisation should the network predict? Measured, not assumed.

For each candidate (``knots`` on the solver grid, ``spline`` with K B-spline coefficients):
(1) how well it represents the dataset's optimal trajectories (encode, decode, compare q and
t_f), and (2) how well the refinement starts from that representation of the optimum (IPOPT
iterations and t_f gap when warm-started from the decoded oracle). Prints one table.

    python bench/bench_parameterisation.py --data data/hera-reach-3k --n 20
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from armtraj.datagen.dataset import load_arrays, load_record
from armtraj.models.parameterisation import Parameterisation
from armtraj.ocp.structure import OCPConfig, Structure
from armtraj.ocp.transcription import MinTimeOCP
from armtraj.train.loop import prepare


def main() -> None:
    """Represent and warm-start from every candidate parameterisation; print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--n", type=int, default=20, help="tasks for the refinement test")
    args = ap.parse_args()
    arrays = load_arrays(args.data, "val")
    problem0, _, _ = load_record(args.data, int(arrays["index"][0]))
    arm = problem0.arm
    vmax, tau_max = np.asarray(arm.velocity_limit), np.asarray(arm.torque_limit)
    N = arrays["q"].shape[1] - 1
    candidates = [Parameterisation("knots", N, arm.n)] + [
        Parameterisation("spline", N, arm.n, k) for k in (6, 10, 16)
    ]
    ocps: dict = {}
    print(f"{len(arrays['t_f'])} validation trajectories, refinement on {args.n}")
    print(
        "| parameterisation | size | q error median / p95 (rad) | refine iterations median "
        "| refine gap median | refine ms median |"
    )
    print("|---|---|---|---|---|---|")
    for param in candidates:
        y = prepare(arrays, param, vmax, tau_max)[3]  # the training targets, as in training
        errors = []
        for i in range(len(y)):
            g = param.decode(y[i], arrays["start"][i], arrays["goal"][i], vmax, tau_max)
            errors.append(np.max(np.abs(g.q - arrays["q"][i])))
        its, gaps, times = [], [], []
        for i in range(min(args.n, len(y))):
            problem, traj, _ = load_record(args.data, int(arrays["index"][i]))
            key = Structure.of(problem)
            if key not in ocps:
                ocps[key] = MinTimeOCP(key, OCPConfig(N=N), max_iter=100)
            g = param.decode(y[i], problem.start, problem.goal, vmax, tau_max, arm.model)
            began = time.process_time()
            r = ocps[key].solve(problem, g)
            times.append(time.process_time() - began)
            its.append(r.iterations)
            gaps.append(r.t_f / traj.t_f - 1 if r.status == "ok" else np.nan)
        name = param.kind + (f" K={param.spline_coeffs}" if param.kind == "spline" else "")
        print(
            f"| {name} | {param.size} | {np.median(errors):.2e} / {np.percentile(errors, 95):.2e} "
            f"| {np.median(its):.0f} | {np.nanmedian(gaps):+.2e} | {1e3 * np.median(times):.0f} |"
        )


if __name__ == "__main__":
    main()
