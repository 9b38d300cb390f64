"""The paper's four cases (Table 2), reproduced: scenarios, solves, table and figures.

The paper gives each case's goal, minimum time and solve time but not where its circular
objects were; the scenario files in ``armtraj/scenarios/`` hold positions reconstructed by
``bench/reconstruct_paper.py`` (see ``docs/paper.md``).
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from armtraj.check.feasible import is_feasible, verified
from armtraj.io import write_json
from armtraj.ocp.exact import solve
from armtraj.plotting import plot_trajectory
from armtraj.problem import Problem


@dataclass(frozen=True)
class PaperCase:
    """One row of the paper's Table 2."""

    start: tuple[float, float]  #: initial joint angles (rad), the rest pose
    goal: tuple[float, float]  #: final joint angles (rad)
    paper_t_f: float  #: minimum trajectory time the paper reports (s)
    paper_solve_time_s: float  #: the paper's PROPT/MATLAB solve time (s)
    tolerance: float  #: relative t_f error this reproduction aims to stay within


#: Table 2 of the paper; tolerances: 2% where the obstacles are inactive or nearly so (1, 4),
#: 5% where the obstacle positions, unknown, decide t_f (2, 3).
PAPER_CASES = {
    1: PaperCase((2.356, 0.0), (1.475, 0.600), 0.2282, 55.7482, 0.02),
    2: PaperCase((2.356, 0.0), (0.975, -0.500), 0.3562, 63.5554, 0.05),
    3: PaperCase((2.356, 0.0), (1.650, 0.800), 0.3275, 36.4543, 0.05),
    4: PaperCase((2.356, 0.0), (1.075, 0.300), 0.3144, 106.3900, 0.02),
}


def case_path(case: int) -> Path:
    """The shipped scenario file of a case (package data)."""
    if case not in PAPER_CASES:
        raise KeyError(f"unknown paper case {case}; known: {sorted(PAPER_CASES)}")
    return Path(str(resources.files("armtraj") / "scenarios" / f"case{case}.problem.json"))


def load_case(case: int) -> Problem:
    """The reconstructed scenario of a case as a Problem."""
    return Problem.load(case_path(case))


def reproduce_paper(out_dir: str | Path, starts: int = 4) -> list[dict]:
    """Solve the four cases, verify them and write the table, problems, trajectories and figures.

    Writes ``table.json`` (a list of rows with keys case, paper_t_f, t_f, paper_solve_time_s,
    solve_time_s, feasible), ``table.md``, ``case<k>.problem.json``, ``case<k>.json`` and
    ``case<k>.png`` into ``out_dir``; returns the rows.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for case, ref in sorted(PAPER_CASES.items()):
        problem = load_case(case)
        traj, report = verified(problem, solve(problem, starts=starts))
        problem.save(out / f"case{case}.problem.json")
        traj.save(out / f"case{case}.json")
        plot_trajectory(problem, traj, out / f"case{case}.png", title=f"Case {case}")
        t_f = traj.t_f if traj.status == "ok" else None
        rows.append(
            {
                "case": case,
                "paper_t_f": ref.paper_t_f,
                "t_f": t_f,
                "paper_solve_time_s": ref.paper_solve_time_s,
                "solve_time_s": round(traj.solve_time_s, 4),
                "feasible": is_feasible(report, traj),
                "circles": len(problem.circles),
                "status": traj.status,
            }
        )
    write_json(out / "table.json", rows)
    (out / "table.md").write_text(_markdown(rows, starts))
    return rows


def _markdown(rows: list[dict], starts: int) -> str:
    lines = [
        f"# The paper's Table 2, reproduced (exact OCP, {starts} starts)",
        "",
        "| case | circles | paper t_f (s) | t_f (s) | error | paper solve (s) | solve (s) "
        "| speed-up | feasible |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|:---:|",
    ]
    for r in rows:
        t_f = "-" if r["t_f"] is None else f"{r['t_f']:.4f}"
        err = "-" if r["t_f"] is None else f"{100 * (r['t_f'] / r['paper_t_f'] - 1):+.2f}%"
        speedup = r["paper_solve_time_s"] / max(r["solve_time_s"], 1e-9)
        lines.append(
            f"| {r['case']} | {r['circles']} | {r['paper_t_f']:.4f} | {t_f} | {err} "
            f"| {r['paper_solve_time_s']:.2f} | {r['solve_time_s']:.3f} | {speedup:.0f}x "
            f"| {'yes' if r['feasible'] else 'no'} |"
        )
    lines += [
        "",
        "Solve times include the one-off OCP build of each problem structure in this process. "
        "The paper's times are MATLAB/PROPT on a 3.7 GHz Xeon.",
        "",
    ]
    return "\n".join(lines)
