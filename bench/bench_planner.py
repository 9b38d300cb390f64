"""The learned planner against the targets of DESIGN.md, on seeded hera-reach tasks it never saw.

One run measures, on the same tasks: the exact cold single start (the baseline of the
speed-up) and the planner in each mode, task by task: `project` and `refine` as shipped (with
the infeasibility certificate, the rescue and the exact fallback), `raw` without them (with
them, raw would only time the rest: its prediction never passes on its own). `plan_batch`
against a loop of `plan` is timed with the fallback off in every mode, so that both time the
planner itself. Feasibility is always the reference verifier's; the gap is to the best exact
multi-start solution (``--starts``), or to the `exact-multistart` results of an `armtraj eval`
run on the same tasks (``--reference DIR``: the eval's tasks must be this distribution, seed
and count), which saves solving them twice. Medians and ratios come from this one run.
Latency is timed twice: each plan call as the reference verifier follows it task by task
(the latency table: the verifier's memory traffic leaves the next plan a cold cache), and
the same tasks planned back to back with the fallback off (the loops beside `plan_batch`).

    python bench/bench_planner.py --n 200 --seed 0 --reference runs/eval200
    python bench/bench_planner.py --n 200 --seed 7 --starts 8
    python bench/bench_planner.py --n 200 --seed 0 --starts 4 --budget 10
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from armtraj.check.feasible import is_feasible
from armtraj.check.verifier import verify
from armtraj.datagen.distributions import get_distribution
from armtraj.eval.results import read_rows
from armtraj.io import write_json
from armtraj.ocp.exact import solve
from armtraj.ocp.structure import Structure
from armtraj.ocp.transcription import ocp_for
from armtraj.paper import PAPER_CASES, load_case
from armtraj.planner.pipeline import MODES, Planner, PlannerConfig
from armtraj.trajectory import STATUSES

REJECTION_REASONS = ("speed", "circle", "body", "goal", "torque", "diverged", "clearance")
#: What gave the planner's answer: its first candidate, the rescue from a grid path, the
#: infeasibility certificate, the exact fallback, or nothing (a failed candidate, no fallback).
ANSWERS = ("candidate", "rescue", "certificate", "fallback", "none")


def answered_by(info: dict) -> str:
    """Who answered, from a planned trajectory's file keys (``Trajectory.to_dict()``)."""
    if info.get("fallback"):
        return "fallback"
    if info["method"] == "certificate":
        return "certificate"
    if "rescued" in info:
        return "rescue"
    return "candidate" if info["status"] == "ok" else "none"


def pct(values, q) -> float:
    """Percentile ``q`` of the finite values (NaN if none)."""
    values = [v for v in values if v is not None and np.isfinite(v)]
    return float(np.percentile(values, q)) if values else float("nan")


def reference_from_eval(folder: Path, ids: list[str], wait_s: float = 0) -> list[float | None]:
    """Verified exact-multistart t_f per task id from an eval run's results.jsonl (waiting up
    to ``wait_s`` for an eval still running)."""
    found = {}
    for row in read_rows(folder):
        if row["method"] == "exact-multistart":
            found[row["task"]] = row["t_f"] if row["feasible"] else None
    missing = [i for i in ids if i not in found]
    if missing and wait_s > 0:  # the eval may still be running: wait for it
        time.sleep(30)
        return reference_from_eval(folder, ids, wait_s - 30)
    if missing:
        sys.exit(
            f"--reference {folder}: no exact-multistart result for {len(missing)} tasks "
            f"(e.g. {missing[0]}); run the eval on the same distribution, seed and n"
        )
    return [found[i] for i in ids]


@dataclass
class ModeRun:
    """One mode's results, task by task, and its loop-against-batch timing."""

    fallback: bool
    latency: list[float]  #: seconds per plan call
    outcomes: list[tuple[bool, bool, float]]  #: (verified, fell back, t_f)
    rejections: list[str]  #: reasons the first candidate failed the fast check
    stages: list[dict]  #: stage times of the plans that did not fall back
    loop_each: float
    batch_each: float
    answers: list[str]  #: who answered (ANSWERS)
    sources: list[str]  #: the hypothesis a candidate answer came from ("None": no candidate)
    back_to_back: list[float]  #: seconds per task in the loops (fallback off), task by task


def loop_against_batch(planner, tasks, mode: str, repeats: int) -> tuple[float, float, list[float]]:
    """Seconds per task of a loop of `plan` and of one `plan_batch`, alternated ``repeats``
    times (medians: one pass is at the mercy of whatever else the machine does), and each
    task's plan in the loops (its median): plans back to back, as a batch job calls them,
    where the latency table's follow the reference verifier (whose memory traffic leaves
    the next plan a cold cache: 1.4 ms slower at the median on seed 0)."""
    loop, batch, each = [], [], []
    for _ in range(repeats):
        began = time.perf_counter()
        for p in tasks:
            t0 = time.perf_counter()
            planner.plan(p, mode)
            each.append(time.perf_counter() - t0)
        loop.append((time.perf_counter() - began) / len(tasks))
        began = time.perf_counter()
        planner.plan_batch(tasks, mode)
        batch.append((time.perf_counter() - began) / len(tasks))
    per_task = np.median(np.reshape(each, (repeats, len(tasks))), axis=0)
    return float(np.median(loop)), float(np.median(batch)), per_task.tolist()


def main() -> None:
    """Time every mode on the same tasks against the exact solver; print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--seed", type=int, default=7, help="task seed (the shipped model's data: 1)")
    ap.add_argument("--starts", type=int, default=8, help="multi-start count of the reference")
    ap.add_argument("--reference", type=Path, help="an `armtraj eval` folder to take it from")
    ap.add_argument(
        "--budget",
        type=float,
        default=None,
        help="time budget (s) of each exact solve, cold and reference (default: none); a "
        "reference that runs out counts as unsolved, and a budgeted cold solve can only be "
        "faster, so the speed-up it gives is conservative",
    )
    ap.add_argument("--wait-minutes", type=float, default=0, help="for a --reference eval")
    ap.add_argument("--model", default=None, help="run folder (default: the shipped model)")
    ap.add_argument("--repeats", type=int, default=3, help="of the loop-against-batch timing")
    ap.add_argument("--json", help="also write the results here")
    ap.add_argument(
        "--optimise-paths",
        type=int,
        default=PlannerConfig.optimise_paths,
        help="PlannerConfig.optimise_paths (0: project mode without the path optimiser)",
    )
    args = ap.parse_args()

    name = "hera-reach"
    tasks = get_distribution(name).samples(args.seed, args.n)
    ids = [f"{name}-s{args.seed}-{i:05d}" for i in range(args.n)]
    planner = Planner(args.model, PlannerConfig(optimise_paths=args.optimise_paths))
    bare = Planner(args.model, PlannerConfig(fallback=False, optimise_paths=args.optimise_paths))
    one_per_structure = {Structure.of(p): p for p in tasks}
    for p in one_per_structure.values():  # warm-up: every solver is built before any timing
        for mode in ("project", "refine"):  # project's path optimiser is its own (~70 ms)
            planner.plan(p, mode)
            bare.plan(p, mode)
        solve(p)
    # ... and every compiled NLP (`codegen.NlpBuild`; the planner's refine shares them)
    structures = {
        s for structure in one_per_structure for s in (structure, replace(structure, body=None))
    }
    compiled = sum(ocp_for(s).wait_compiled() for s in structures)
    nlp = f"{compiled} of {len(structures)} NLPs compiled, the rest in CasADi's VM"

    cold, reference = [], []
    for k, p in enumerate(tasks):
        began = time.perf_counter()
        solve(p, starts=1, time_budget_s=args.budget)
        cold.append(time.perf_counter() - began)
        if args.reference is None:
            best = solve(p, starts=args.starts, time_budget_s=args.budget)
            ok = is_feasible(verify(p, best), best)
            reference.append(best.t_f if ok else None)
        print(f"exact {k + 1}/{len(tasks)}", file=sys.stderr, flush=True)
    cold_median = float(np.median(cold))

    runs = {}
    for mode in MODES:
        shipped = bare if mode == "raw" else planner
        lat, outcomes, viol, stages, answers, sources = [], [], [], [], [], []
        for p in tasks:
            began = time.perf_counter()
            traj = shipped.plan(p, mode)
            lat.append(time.perf_counter() - began)
            info = traj.to_dict()  # the planner's record under its file keys
            fb = bool(info.get("fallback"))
            if not fb:
                stages.append(info.get("stages", {}))
            ok = is_feasible(verify(p, traj), traj)
            outcomes.append((ok, fb, traj.t_f, traj.status))
            answers.append(answered_by(info))
            sources.append(str(info.get("source")))
            # the first candidate's check: kept where a rescue, certificate or fallback followed
            first = info.get("rescued", info).get("rejected") or info
            check = first.get("check")
            if check and not check.get("feasible"):
                viol.append(check.get("reason", ""))
        print(f"{mode}: done", file=sys.stderr, flush=True)
        loop_each, batch_each, back_to_back = loop_against_batch(bare, tasks, mode, args.repeats)
        runs[mode] = ModeRun(
            shipped.config.fallback,
            lat,
            outcomes,
            viol,
            stages,
            loop_each,
            batch_each,
            answers,
            sources,
            back_to_back,
        )

    if args.reference is not None:
        reference = reference_from_eval(args.reference, ids, args.wait_minutes * 60)
    solvable = [i for i, t in enumerate(reference) if t is not None]
    rows = []
    for mode, run in runs.items():
        lat, outcomes, viol, stages, answers = (
            run.latency,
            run.outcomes,
            run.rejections,
            run.stages,
            run.answers,
        )
        feas = [outcomes[i][0] for i in solvable]
        nofb = [outcomes[i][0] and not outcomes[i][1] for i in solvable]
        gaps = [outcomes[i][2] / reference[i] - 1 for i in solvable if outcomes[i][0]]
        rows.append(
            {
                "mode": mode,
                "fallback": run.fallback,
                "verified_pct": 100 * np.mean(feas),
                "verified_without_fallback_pct": 100 * np.mean(nofb),
                "latency_median_ms": 1e3 * np.median(lat),
                "latency_p95_ms": 1e3 * pct(lat, 95),
                "latency_median_solvable_ms": 1e3 * pct([lat[i] for i in solvable], 50),
                "latency_p95_solvable_ms": 1e3 * pct([lat[i] for i in solvable], 95),
                "speedup_vs_exact_cold": cold_median / np.median(lat),
                "gap_median_pct": 100 * pct(gaps, 50),
                "gap_p95_pct": 100 * pct(gaps, 95),
                "gap_max_pct": 100 * pct(gaps, 100),
                "sources": {k: run.sources.count(k) for k in sorted(set(run.sources))},
                "back_to_back_median_solvable_ms": 1e3
                * pct([run.back_to_back[i] for i in solvable], 50),
                "back_to_back_p95_solvable_ms": 1e3
                * pct([run.back_to_back[i] for i in solvable], 95),
                "plan_loop_ms_per_task": 1e3 * run.loop_each,
                "plan_batch_ms_per_task": 1e3 * run.batch_each,
                "stage_median_ms_without_fallback": {
                    k: 1e3 * pct([s.get(k) for s in stages if k in s], 50)
                    for k in sorted({k for s in stages for k in s})
                },
                "candidate_rejections": {k: sum(k in v for v in viol) for k in REJECTION_REASONS},
                "answered_by": {k: answers.count(k) for k in ANSWERS},
                # a behaviour fingerprint: equal before and after a refactor on the same seed
                "status_counts": {st: sum(o[3] == st for o in outcomes) for st in STATUSES},
                "t_f_sum_ok": float(sum(o[2] for o in outcomes if o[3] == "ok")),
                "answered_by_solvable": {
                    k: [answers[i] for i in solvable].count(k) for k in ANSWERS
                },
            }
        )

    source = f"--reference {args.reference}" if args.reference else f"{args.starts}-start"
    print(
        f"hera-reach seed {args.seed}: {len(tasks)} tasks, {len(solvable)} solved by the exact "
        f"multi-start reference ({source})"
    )
    print(
        f"exact cold single start: median {1e3 * cold_median:.1f} ms, "
        f"p95 {1e3 * pct(cold, 95):.1f} ms ({nlp})"
    )
    print(
        "| mode | fallback | verified % | without fallback % | median ms | p95 ms | "
        "speed-up vs exact | gap median % | gap p95 % | gap max % |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['mode']} | {'yes' if r['fallback'] else 'no'} | {r['verified_pct']:.1f} | "
            f"{r['verified_without_fallback_pct']:.1f} | {r['latency_median_ms']:.1f} | "
            f"{r['latency_p95_ms']:.1f} | {r['speedup_vs_exact_cold']:.1f}x | "
            f"{r['gap_median_pct']:.2f} | {r['gap_p95_pct']:.2f} | {r['gap_max_pct']:.2f} |"
        )
    print(
        "| mode | median ms (solved tasks) | p95 ms (solved tasks) | back to back median / "
        "p95 ms (solved) | plan loop ms/task | plan_batch ms/task | plan_batch plans/s per "
        "core | stage medians ms (no fallback) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        stage = ", ".join(
            f"{k.removesuffix('_s')} {v:.2f}"
            for k, v in r["stage_median_ms_without_fallback"].items()
        )
        print(
            f"| {r['mode']} | {r['latency_median_solvable_ms']:.1f} | "
            f"{r['latency_p95_solvable_ms']:.1f} | {r['back_to_back_median_solvable_ms']:.1f} / "
            f"{r['back_to_back_p95_solvable_ms']:.1f} | {r['plan_loop_ms_per_task']:.1f} | "
            f"{r['plan_batch_ms_per_task']:.1f} | {1e3 / r['plan_batch_ms_per_task']:.0f} | "
            f"{stage} |"
        )
    for r in rows:
        print(
            f"{r['mode']}: candidates rejected by the fast check, by reason: "
            f"{r['candidate_rejections']}"
        )
        print(
            f"{r['mode']}: answered by (all tasks) {r['answered_by']}; "
            f"(solved tasks) {r['answered_by_solvable']}"
        )
        print(f"{r['mode']}: candidate answers by hypothesis source {r['sources']}")
        print(
            f"{r['mode']}: status counts {r['status_counts']}; "
            f"sum of t_f over ok {r['t_f_sum_ok']!r}"
        )
    paper = paper_cases(planner, max(args.starts, 8))
    print(
        f"paper cases against the exact {max(args.starts, 8)}-start optimum (gap %, who answered; "
        "raw as `armtraj plan --mode raw` plans it, with the fallback):"
    )
    print("| case | exact t_f | " + " | ".join(MODES) + " |")
    print("|---|---|" + "---|" * len(MODES))
    for row in paper:
        cells = " | ".join(
            f"{row[m]['gap_pct']:+.2f} ({_who(row[m])})"
            f"{'' if row[m]['verified'] else ' not verified'}"
            for m in MODES
        )
        print(f"| {row['case']} | {row['exact_t_f']:.4f} | {cells} |")
    if args.json:
        summary = {
            "cold_median_s": cold_median,
            "nlp": nlp,
            "rows": rows,
            "n": len(tasks),
            "paper": paper,
        }
        write_json(args.json, {**summary, "solvable": len(solvable)})


def _who(answer: dict) -> str:
    """Who answered and from which hypothesis: "network:1+optimised", "rescue: straight"."""
    by, source = answer["answered_by"], answer["source"]
    if by == "candidate" or source == by:
        return source or by
    return f"{by}: {source}" if source else by


def paper_cases(planner: Planner, starts: int) -> list[dict]:
    """The paper's four cases planned in every mode, against the exact multi-start optimum."""
    rows = []
    for case in PAPER_CASES:
        problem = load_case(case)
        exact = solve(problem, starts=starts)
        row: dict = {"case": case, "exact_t_f": exact.t_f}
        for mode in MODES:
            traj = planner.plan(problem, mode)
            row[mode] = {
                "t_f": traj.t_f,
                "gap_pct": 100 * (traj.t_f / exact.t_f - 1),
                "verified": is_feasible(verify(problem, traj), traj),
                "answered_by": traj.plan.answered_by if traj.plan else traj.method,
                "source": traj.plan.source if traj.plan else None,
            }
        rows.append(row)
    return rows


if __name__ == "__main__":
    main()
