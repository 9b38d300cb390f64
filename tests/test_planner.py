"""The learned planner end to end on a tiny dataset: training, checkpoints, every mode, fallback."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import run_cli

from armtraj.arm import joint_positions_np, planar3_arm
from armtraj.check.verifier import verify
from armtraj.datagen.distributions import get_distribution
from armtraj.geometry import body_gaps, circle_gaps, pose_clearance
from armtraj.models.checkpoint import load_model, save_model
from armtraj.ocp.exact import solve
from armtraj.ocp.structure import OCPConfig
from armtraj.paper import load_case
from armtraj.planner.pipeline import (
    AT_BOUND,
    MARGIN_SLACK,
    MODES,
    SQUEEZE_SPEED,
    Planner,
    PlannerConfig,
    _line_is_free,
    shipped_model_path,
)
from armtraj.planner.retime import speed_bound
from armtraj.problem import Problem
from armtraj.train.loop import TrainConfig, train
from armtraj.trajectory import Trajectory

pytestmark = pytest.mark.timeout(900)


armtraj = run_cli


@pytest.fixture(scope="module")
def dataset(tiny_dataset) -> Path:
    """24 hera-reach tasks solved by the real datagen job."""
    return tiny_dataset(24, 8)


@pytest.fixture(scope="module")
def run(dataset, tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("run")
    out = root / "run"
    res = armtraj(
        "train",
        "--data",
        str(dataset),
        "--out",
        str(out),
        "epochs=25",
        "width=32",
        "circle_width=16",
        "batch_size=8",
        "lr=3e-3",
        cwd=root,
    )
    assert res.returncode == 0, res.stderr
    return out


def test_training_writes_the_run_and_the_loss_falls(run):
    for name in (
        "config.json",
        "command.txt",
        "metrics.jsonl",
        "loss.png",
        "checkpoint/model.json",
        "checkpoint/model.safetensors",
    ):
        assert (run / name).exists(), name
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert rows[-1]["train_loss"] < 0.8 * rows[0]["train_loss"]
    assert rows[-1]["best_val_loss"] < rows[0]["val_loss"]
    meta = json.loads((run / "checkpoint" / "model.json").read_text())
    assert meta["torch_version"] == torch.__version__ and "armtraj_version" in meta
    assert json.loads((run / "config.json").read_text())["width"] == 32
    assert "armtraj train" in (run / "command.txt").read_text()


def test_training_resumes_to_the_same_weights(dataset, tmp_path):
    cfg = TrainConfig(data=str(dataset), epochs=6, width=16, circle_width=8, batch_size=8)
    train(cfg, tmp_path / "whole", progress=False)
    train(cfg, tmp_path / "split", progress=False, epochs_now=2)
    train(cfg, tmp_path / "split", progress=False)  # resumes at epoch 3
    a = load_model(tmp_path / "whole").net.state_dict()
    b = load_model(tmp_path / "split").net.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    lines = (tmp_path / "split" / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(x)["epoch"] for x in lines] == list(range(1, 7))


def test_train_rejects_bad_input(dataset, tmp_path):
    res = armtraj(
        "train", "--data", str(dataset), "--out", str(tmp_path / "r"), "nope=1", cwd=tmp_path
    )
    assert res.returncode == 2 and "nope" in res.stderr and "Traceback" not in res.stderr
    res = armtraj("train", "--data", str(tmp_path), "--out", str(tmp_path / "r"), cwd=tmp_path)
    assert res.returncode == 2 and "Traceback" not in res.stderr


def test_checkpoint_round_trip(run, tmp_path):
    model = load_model(run)
    save_model(tmp_path / "copy", model.net, model.param)
    again = load_model(tmp_path / "copy")
    x = (torch.randn(5, 8), torch.randn(5, 3, 6), torch.tensor([[1, 0, 0]] * 5, dtype=torch.bool))
    assert torch.equal(model.net.predict(*x), again.net.predict(*x))
    assert again.param == model.param


def _tasks(seed: int, n: int) -> list[Problem]:
    dist = get_distribution("hera-reach")
    return [dist.sample(seed, i) for i in range(n)]


@pytest.mark.parametrize("mode", ["raw", "project", "refine"])
def test_each_mode_returns_a_checked_trajectory(run, mode):
    planner = Planner(run, PlannerConfig(fallback_starts=2))
    for problem in _tasks(31, 3):
        traj = planner.plan(problem, mode=mode)
        record = traj.plan
        # every plan is checked; only the line at the speed bound needs no prediction
        assert "check_s" in record.stages
        assert "predict_s" in record.stages or AT_BOUND in traj.message
        # Who may answer in each mode: its own candidate (raw's rescue is projected), the
        # exact fallback, or the certificate (a proof, status infeasible).
        allowed = {"raw": {"raw", "projected"}, "project": {"projected"}}.get(
            mode, {"refined", "projected"}
        )
        if traj.status == "ok":  # whatever produced it, the reference verifier agrees
            assert verify(problem, traj).feasible
            assert traj.method in allowed | {"fallback-exact"}, traj.method
            assert record.answered_by in ("candidate", "rescue", "fallback")
        else:  # only the exact fallback or the certificate may give up, honestly
            assert record.answered_by in ("fallback", "certificate"), record
            assert traj.message
        assert record.fallback == (traj.method == "fallback-exact")
        assert record.mode == mode and record.candidates >= 1


def test_nonsense_model_still_yields_a_verified_trajectory_or_an_honest_failure(run):
    model = load_model(run)
    with torch.no_grad():
        for p in model.net.parameters():
            p.normal_(0, 3.0)
    problem = _tasks(32, 1)[0]
    # with the rescue from a grid path, then without it (straight to the exact fallback)
    for rescue in (PlannerConfig().rescue, None):
        planner = Planner(model, PlannerConfig(fallback_starts=2, rescue=rescue))
        traj = planner.plan(problem, mode="refine")
        if traj.status == "ok":
            assert verify(problem, traj).feasible
            assert (traj.plan.answered_by == "rescue") == (traj.method != "fallback-exact")
            assert rescue is not None or traj.method == "fallback-exact"
        else:
            assert traj.status in ("infeasible", "failed") and traj.message
        assert traj.plan.fallback or verify(problem, traj).feasible or not traj.n_intervals


def test_plan_batch_equals_plan(run):
    planner = Planner(run, PlannerConfig(fallback=False))
    tasks = _tasks(33, 3)
    batch = planner.plan_batch(tasks, mode="project")
    single = [planner.plan(p, mode="project") for p in tasks]
    # A batched forward pass rounds differently in float32 (~1e-7); the retiming carries
    # that through, so the plans agree to well within the limits' tolerances, not bitwise.
    for a, b in zip(batch, single, strict=True):
        assert a.t_f == pytest.approx(b.t_f, rel=1e-4)
        np.testing.assert_allclose(a.tau, b.tau, rtol=1e-3, atol=1e-3)


def test_plan_cli(run, tmp_path):
    problem = _tasks(34, 1)[0]
    problem.save(tmp_path / "p.json")
    res = armtraj(
        "plan", "p.json", "-o", "t.json", "--model", str(run), "--plot", "f.png", cwd=tmp_path
    )
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert (tmp_path / "t.json").exists() and (tmp_path / "f.png").exists()
    assert out["feasible"] is True and out["status"] == "ok" and out["clearance_kept"] is None
    saved = json.loads((tmp_path / "t.json").read_text())
    assert saved["status"] == "ok" and saved["verify"]["feasible"] is True
    assert saved["answered_by"] == out["answered_by"] and "stages" in saved
    (tmp_path / "bad.json").write_text('{"schema": "armtraj.problem/1", "arm": "hera"}')
    res = armtraj("plan", "bad.json", "-o", "t.json", "--model", str(run), cwd=tmp_path)
    assert res.returncode == 2 and "start" in res.stderr and "Traceback" not in res.stderr


def test_shipped_model_plans_a_fresh_sample_feasibly():
    assert (shipped_model_path() / "model.json").exists()
    planner = Planner(None)
    answers = []
    for problem in _tasks(20261213, 4):
        traj = planner.plan(problem)
        answers.append(traj.plan.answered_by)
        if traj.status == "ok":
            assert verify(problem, traj).feasible
        else:  # only when the exact solver also finds nothing, or nothing exists
            assert traj.status in ("infeasible", "failed")
            assert traj.plan.answered_by in ("fallback", "certificate")
    # the shipped model itself answers (not the exact fallback): 3 solvable tasks, 1 proof
    assert answers.count("candidate") + answers.count("rescue") == 3, answers
    assert answers.count("certificate") == 1, answers


def test_joint_limits_are_the_tasks_own_when_one_planner_serves_both():
    """Reproduces a cache bug: the fast checker built for the arm without joint limits
    checked those (none) for a later task of the same arm with limits."""
    from armtraj.paper import load_case

    planner = Planner(None, PlannerConfig(fallback_starts=1))
    free = load_case(4)
    limited = Problem.from_dict(
        {
            **free.to_dict(),
            "arm": {**free.arm.to_dict(), "joint_limits": [[1.072, 2.359], [-0.003, 0.455]]},
        }
    )
    for mode in ("project", "refine"):
        assert planner.plan(free, mode).status == "ok"
        traj = planner.plan(limited, mode)
        report = verify(limited, traj)
        assert traj.status != "ok" or report.feasible, report.reason
        # the limits cut the free optimum: no candidate of the free task may pass for it
        assert traj.plan.answered_by != "candidate" or report.feasible


def test_a_provably_unreachable_goal_is_answered_without_the_exact_search(walled):
    traj = Planner(None).plan(Problem.from_dict(walled), "project")
    assert traj.status == "infeasible" and traj.method == "certificate"
    assert traj.message.startswith("proved")
    assert traj.plan.answered_by == "certificate" and "fallback_s" not in traj.plan.stages
    assert traj.plan.rejected.check.feasible is False
    saved = traj.to_dict()  # the file keeps the planner's keys
    assert saved["fallback"] is False and saved["rejected"]["check"]["feasible"] is False


def test_demo_plans_the_paper_cases_and_writes_its_outputs(tmp_path):
    """The README's main command, small: the paper's four cases and one seeded task."""
    res = armtraj("demo", "--out", str(tmp_path / "demo"), "--tasks", "1", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    rows = json.loads((tmp_path / "demo" / "demo.json").read_text())
    assert [r["task"] for r in rows] == ["case1", "case2", "case3", "case4", "reach0"]
    assert all(r["plan_feasible"] for r in rows)  # verified, fallback included if need be
    for r in rows:
        problem = Problem.load(tmp_path / "demo" / f"{r['task']}.problem.json")
        planned = Trajectory.load(tmp_path / "demo" / f"{r['task']}.json")
        assert verify(problem, planned).feasible
        assert (tmp_path / "demo" / f"{r['task']}.png").stat().st_size > 10_000
    assert "| case4 |" in (tmp_path / "demo" / "demo.md").read_text()


def test_a_plan_call_keeps_its_time_budget():
    """Reproduces 216 s spent in the exact fallback on a tool-speed limit nobody can meet."""
    import time

    from armtraj.paper import load_case

    crawl = replace(load_case(1), tool_speed_limit=1e-6)
    planner = Planner(None, PlannerConfig(time_budget_s=3.0, fallback_starts=4))
    began = time.perf_counter()
    traj = planner.plan(crawl, "project")
    elapsed = time.perf_counter() - began
    assert elapsed < 3.0 + 2.0, elapsed  # the budget, plus one IPOPT iteration's overshoot
    if traj.status == "ok":  # a 1e-6 m/s motion exists (some 40 hours long)
        assert verify(crawl, traj).feasible and traj.t_f > 1e4
    else:
        assert traj.plan.answered_by == "fallback" and "budget" in traj.message


def test_every_head_and_the_free_line_are_hypotheses_and_the_record_names_the_winner():
    """A 3-head network built on the shipped model's trunk: its heads, best-scored first,
    and the straight line where it is free are planned; the answer says which won."""
    from armtraj.models.checkpoint import LoadedModel
    from armtraj.models.network import NetConfig, TrajectoryNet

    shipped = load_model(shipped_model_path())
    cfg = shipped.net.cfg
    net = TrajectoryNet(NetConfig(**{**cfg.to_dict(), "heads": 3})).eval()
    torch.manual_seed(0)
    with torch.no_grad():  # shared layers and the normalisation from the shipped model
        own = net.state_dict()
        for k, v in shipped.net.state_dict().items():
            if own[k].shape == v.shape:
                own[k].copy_(v)
    model = LoadedModel(net, shipped.param, {})
    # every hypothesis planned, not only up to one near the speed bound
    search = {"fallback": False, "straight_at_bound": False}
    planner = Planner(model, PlannerConfig(**search, speed_bound_room=None))
    free = Problem.from_dict(
        {"schema": "armtraj.problem/1", "arm": "hera", "start": [2.356, 0.0], "goal": [1.5, 0.4]}
    )
    heads = planner.predict_heads([free])[0]
    assert len(heads) == 3
    sources = [h.source for h in planner._hypotheses(free, heads)]
    assert sources == ["network:0", "network:1", "network:2", "straight"]
    traj = planner.plan(free, "project")
    assert traj.plan.hypotheses == 4 and traj.plan.source in sources
    saved = traj.to_dict()
    assert saved["source"] == traj.plan.source and saved["hypotheses"] == 4
    if traj.status == "ok":
        assert verify(free, traj).feasible
    # the line first, and none timed after one near the speed bound (network:0 here)
    bounded = Planner(model, PlannerConfig(**search)).plan(free, "project")
    assert bounded.plan.hypotheses == 2 and bounded.plan.source == "network:0"
    assert bounded.t_f <= traj.t_f * (1 + PlannerConfig.speed_bound_room)
    # one head, no line: one hypothesis, as before
    single = Planner(model, PlannerConfig(fallback=False, heads=1, straight=False))
    assert [h.source for h in single._hypotheses(free, single.predict_heads([free])[0])] == [
        "network:0"
    ]
    # a line blocked by a circle on the tool's way is no hypothesis
    blocked = replace(free, circles=((-0.113, 0.235, 0.02),))
    hyps = planner._hypotheses(blocked, planner.predict_heads([blocked])[0])
    assert [h.source for h in hyps] == ["network:0", "network:1", "network:2"]


def test_the_speed_bound_is_below_the_exact_optimum_and_ends_the_search_near_it():
    """A task limited by speed alone: the exact optimum sits just above `speed_bound` (the
    OCP's speed back-off); without the line planned at the bound first, `project` stops at
    the first path timed near it and optimises none, `refine` squeezes its projection to
    the optimum without IPOPT, and where that path's projection fails the check every
    hypothesis is planned."""
    problem = get_distribution("hera-reach").samples(0, 1)[0]  # one circle, far from the line
    bound = speed_bound(problem, 50)
    exact = solve(problem, starts=1)
    assert exact.status == "ok" and bound <= exact.t_f <= 1.001 * bound
    planner = Planner(None, PlannerConfig(fallback=False, straight_at_bound=False))
    traj = planner.plan(problem, "project")
    assert traj.status == "ok" and verify(problem, traj).feasible
    assert traj.plan.hypotheses == 1 and "optimise_s" not in traj.plan.stages
    assert traj.t_f <= 1.005 * exact.t_f
    # refine takes the projection's speed margin back, to the exact optimum, without IPOPT
    refined = planner.plan(problem, "refine")
    assert refined.status == "ok" and verify(problem, refined).feasible
    assert refined.iterations == 0 and "squeezed to the speed bound" in refined.message
    assert refined.t_f <= (1 + 5e-4) * exact.t_f and refined.t_f < traj.t_f

    checks, reports = planner._timed_check, []

    def first_fails(problem, cand, stages):  # as if the first projection missed the goal
        reports.append(checks(problem, cand, stages))
        if len(reports) > 1:
            return reports[-1]
        return replace(reports[-1], feasible=False, reason="goal")

    planner._timed_check = first_fails
    again = planner.plan(problem, "project")
    assert again.status == "ok" and again.plan.hypotheses > 1
    assert again.plan.candidates >= 2 and verify(problem, again).feasible


@pytest.mark.parametrize("mode", ["project", "refine"])
def test_answers_keep_the_clearance_at_their_knots(mode):
    # Paper case 2: the network's path takes the tool past the circle 3.8 mm from it (the
    # exact optimum at that clearance is 5% faster than at the task's 5 mm); the answer must
    # keep the margin the planner keeps, as the exact OCP does at its knots.
    problem = load_case(2)
    traj = Planner(None).plan(problem, mode)
    assert traj.status == "ok" and verify(problem, traj).feasible
    gap = pose_clearance(problem.arm, traj.q, problem.circles_array, problem.body).min()
    assert gap >= problem.clearance - MARGIN_SLACK
    if mode == "refine":
        # The case's optimum bends the elbow up; a refinement of the other mode's candidate
        # ends 8% slower, and `refine` keeps the optimised paths' projections where faster.
        assert traj.t_f <= 1.01 * solve(problem, starts=4).t_f


@pytest.mark.parametrize("optimised", ["start", "after"])
def test_refine_keeps_an_optimised_path_where_ipopt_stays_in_a_slower_basin(optimised):
    """Paper case 2: IPOPT from the projection of the network's path ends in that path's
    basin, 0.03% over the exact 4-start optimum. The third head's path optimised for its
    own timing, as `project` plans it, bends the elbow into a basin 2.3% faster. Whether
    IPOPT starts from the projections of the optimised paths ("start") or they are
    projected after it ("after"), `refine` answers as fast as `project` and says why IPOPT's
    answer was not kept; with neither ("off") it ends in the slower basin."""
    problem = load_case(2)
    planner = Planner(None, PlannerConfig(fallback=False, refine_optimised=optimised))
    kept, projected = planner.plan(problem, "refine"), planner.plan(problem, "project")
    assert kept.status == "ok" and verify(problem, kept).feasible
    assert kept.t_f == projected.t_f and kept.plan.source == projected.plan.source
    assert kept.plan.source.endswith("+optimised") and kept.iterations > 0
    assert kept.plan.refine_rejected
    if optimised == "after":
        assert "slower than the projection of" in kept.plan.refine_rejected
    alone = Planner(None, PlannerConfig(fallback=False, refine_optimised="off"))
    ipopt = alone.plan(problem, "refine")
    assert ipopt.status == "ok" and ipopt.method == "refined"
    assert kept.t_f < 0.98 * ipopt.t_f


def test_refine_optimised_is_one_of_its_settings():
    with pytest.raises(ValueError, match="refine_optimised"):
        PlannerConfig(refine_optimised="before")


def test_a_candidate_that_cuts_the_margin_is_cleared_again():
    # A path whose tool passes a circle 4 mm away (the task keeps 5 mm): its projection
    # passes the check (the true geometry is clear) and is rejected for the margin; with the
    # margin rounds it is cleared again on denser samples and passes, keeping the margin.
    from armtraj.arm import joint_positions_np
    from armtraj.planner.path import line_path

    free = Problem.from_dict(
        {"schema": "armtraj.problem/1", "arm": "hera", "start": [2.356, 0.0], "goal": [1.0, 0.0]}
    )
    tool = joint_positions_np(free.arm, np.array([1.678, 0.0]))[-1]  # halfway, elbow straight
    radius = 0.02
    centre = tool * (1 + (radius + 0.004) / np.linalg.norm(tool))  # beyond reach, 4 mm out
    problem = replace(free, circles=((float(centre[0]), float(centre[1]), radius),))
    line = line_path(problem.start, problem.goal, PlannerConfig().path)
    for rounds, passes in ((0, False), (3, True)):
        planner = Planner(None, PlannerConfig(fallback=False, margin_rounds=rounds))
        retimed = planner._retimer(problem).retime(problem, line, planner.param.N)
        _, cand, report = planner._project_keeping_margin(problem, line, retimed, {})
        gap = pose_clearance(problem.arm, cand.q, problem.circles_array, problem.body).min()
        if passes:
            assert report.feasible and gap >= problem.clearance - MARGIN_SLACK
        else:
            assert report.reason == "clearance" and 0 < gap < problem.clearance - MARGIN_SLACK
            assert verify(problem, replace(cand, status="ok")).feasible  # only the margin cut
    with pytest.raises(ValueError, match="margin_rounds"):
        PlannerConfig(margin_rounds=-1)


def test_a_candidate_that_cuts_the_body_margin_is_cleared_off_the_body():
    # hera-reach seed 0, task 131, and a path that keeps 5 mm from its circles but comes
    # closer than that to the robot's top (a network's path, its coefficients written here so
    # the test does not depend on the shipped model): the margin rounds clear it off the body.
    from scipy.interpolate import BSpline

    from armtraj.planner.pipeline import Hypothesis

    problem = get_distribution("hera-reach").samples(0, 132)[131]
    ctrl = [
        [2.356, 0.0], [2.356, 0.0], [2.3806, -0.012], [2.3604, -0.021], [2.3621, -0.0483],
        [2.3553, -0.0431], [2.3189, -0.1001], [2.3252, -0.1612], [2.3414, -0.2526],
        [2.3206, -0.2928], [2.322, -0.376], [2.3014, -0.408], [2.244, -0.4393],
        [2.17, -0.4541], list(problem.goal), list(problem.goal),
    ]  # fmt: skip
    knots = np.concatenate([[0.0] * 3, np.linspace(0.0, 1.0, 14), [1.0] * 3])
    path = Hypothesis("network:0", BSpline(knots, np.array(ctrl), 3))
    body_gap = lambda traj: body_gaps(problem.arm, traj.q, problem.body).min()  # noqa: E731
    # this path itself, not an optimised one (`PathOptimiser` keeps the margin by its own
    # penalty)
    only = {"fallback": False, "straight": False, "optimise_paths": 0}
    strict = Planner(None, PlannerConfig(margin_rounds=0, **only))
    first = strict._best_candidate(problem, [path], "project", {})
    assert not first.passed and first.report.reason == "clearance"
    assert circle_gaps(problem.arm, first.trajectory.q, problem.circles_array).min() > 0.005
    assert body_gap(first.trajectory) < problem.clearance - MARGIN_SLACK
    planner = Planner(None, PlannerConfig(**only))
    kept = planner._best_candidate(problem, [path], "project", {})
    assert kept.passed and kept.source == "network:0"
    assert verify(problem, kept.trajectory).feasible
    assert body_gap(kept.trajectory) >= problem.clearance - MARGIN_SLACK


@pytest.mark.parametrize(
    ("goal", "bend", "stalls"),
    [([1.704, 0.235], [-0.367, 0.031], False), ([2.114, -0.048], [0.345, -0.168], True)],
    ids=["speed", "torque"],
)
def test_a_projection_over_the_limits_slows_the_path_down_only_there(goal, bend, stalls):
    # Bent paths from rest to rest: one whose projected knots come out over the speed
    # limits, one whose projection clips a torque at its limit and stalls. Retimed with
    # the limits lowered where it happened (the local rounds), each passes faster than
    # stretched in time as a whole.
    from scipy.interpolate import BSpline

    from armtraj.planner.path import _clamped_knots
    from armtraj.planner.pipeline import Hypothesis

    problem = Problem.from_dict(
        {"schema": "armtraj.problem/1", "arm": "hera", "start": [2.356, 0.0], "goal": goal}
    )
    m = 16
    w = np.concatenate([[0.0, 0.0], np.linspace(0.0, 1.0, m - 2)[1:-1], [1.0, 1.0]])[:, None]
    line = np.asarray(problem.start) + w * (np.asarray(problem.goal) - np.asarray(problem.start))
    path = BSpline(_clamped_knots(m), line + np.sin(np.pi * w) * bend, 3)
    found = {}
    for rounds in (0, 3):
        config = PlannerConfig(fallback=False, local_rounds=rounds, optimise_paths=0)
        planner = Planner(None, config)  # the rounds on this path, not an optimised one
        found[rounds] = planner._best_candidate(
            problem, [Hypothesis("network:0", path)], "project", {}
        )
        assert found[rounds].passed
    retimed = planner._retimer(problem).retime(problem, planner._cleared(problem, path), 50)
    cfg = planner.config
    projector = planner._projector(problem)
    _, residual = projector.project(problem, retimed, cfg.project_stretch, cfg.project_iterations)
    assert (residual > 1e-8) == stalls  # the torque's case, or the speed's
    assert found[3].trajectory.t_f < 0.97 * found[0].trajectory.t_f
    assert verify(problem, found[3].trajectory).feasible


def test_a_hypothesis_through_a_circle_gives_way_to_the_grids_path():
    # The straight line through a circle in the middle of the links' sweep: the clearing
    # cannot take it out (it would have to go round the other way); the grid's shortest
    # path is planned instead and passes. Without the replacement the line is projected
    # and fails the check.
    from armtraj.arm import joint_positions_np
    from armtraj.planner.path import line_path
    from armtraj.planner.pipeline import Hypothesis

    free = Problem.from_dict(
        {"schema": "armtraj.problem/1", "arm": "hera", "start": [2.356, 0.0], "goal": [0.6, 0.0]}
    )
    tool = joint_positions_np(free.arm, np.array([1.478, 0.0]))[-1]  # halfway along the line
    problem = replace(free, circles=((float(tool[0]), float(tool[1]), 0.03),))
    only = {"fallback": False, "straight": False, "optimise_paths": 0}  # these paths alone
    planner = Planner(None, PlannerConfig(**only))
    line = Hypothesis("network:0", line_path(problem.start, problem.goal, planner.config.path))
    assert planner._cuts_a_circle(problem, planner._cleared(problem, line.path))
    found = planner._best_candidate(problem, [line], "project", {})
    assert found.passed and found.source == "grid"
    assert verify(problem, found.trajectory).feasible
    kept = Planner(None, PlannerConfig(replace_uncleared=False, **only))
    failed = kept._best_candidate(problem, [line], "project", {})
    assert not failed.passed and "circle" in failed.report.reason


def test_raw_mode_rescues_its_failed_prediction_with_the_networks_paths_projected():
    """The prediction as it is fails the check (its torques are not exact); the rescue plans
    the network's paths in `project` mode before the joint-space grid's path. Paper case 3:
    the grid's path goes the long way round (+98% over the exact optimum); the network's
    paths, projected, come within 1%."""
    problem = load_case(3)
    traj = Planner(None).plan(problem, mode="raw")
    assert traj.status == "ok" and verify(problem, traj).feasible
    assert traj.plan.answered_by == "rescue" and traj.plan.rejected.method == "raw"
    assert traj.plan.source.startswith("network:"), traj.plan.source
    assert traj.t_f < 1.01 * 0.3277, traj.t_f


def test_where_no_way_keeps_the_clearance_the_planner_gives_way_and_says_so():
    """Benchmark task 142 of hera-reach seed 0: its first circle lies beyond link 1's reach
    by 1.8 mm, less than the 5 mm clearance, across a band of shoulder angles between start
    and goal, so no path keeps the clearance. Every hypothesis fails and the rescue's grid
    finds no way; with the clearance given way the network's paths plan and pass, before the
    exact solver (whose 4-start optimum, 5.3 s, keeps 5 mm only at its knots and jumps the
    band between two of them). The answer keeps the smaller clearance at its knots and
    says so."""
    from armtraj.ocp.seeds import grid_path

    problem = Problem.from_dict(
        {
            "schema": "armtraj.problem/1",
            "arm": "hera",
            "start": [2.356, 0.0],
            "goal": [1.3134289177713467, 0.1018148947225157],
            "circles": [
                [-0.07000520818318147, 0.15296568128673216, 0.036410565416701374],
                [0.13052767565612, 0.017171342289049752, 0.03854509067575455],
                [-0.1003924691596294, 0.03736961141772251, 0.018210563849259856],
            ],
            "body": "hera",
        }
    )
    config = PlannerConfig()
    assert grid_path(problem, config.rescue) is None
    traj = Planner(None, config).plan(problem, "project")
    assert traj.status == "ok" and verify(problem, traj).feasible
    kept = traj.plan.clearance
    assert traj.plan.answered_by == "rescue" and traj.plan.rejected is not None
    assert kept is not None and kept < problem.clearance
    assert f"gave way to {1e3 * kept:g} mm" in traj.message
    assert traj.to_dict()["clearance_kept"] == kept
    gaps = circle_gaps(problem.arm, traj.q, problem.circles_array)
    assert kept - MARGIN_SLACK <= gaps.min() < problem.clearance - MARGIN_SLACK
    assert traj.t_f < 2.0  # not stretched to jump the band between two knots
    with pytest.raises(ValueError, match="give_way"):
        PlannerConfig(give_way=(1.0,))


def _counting_second_solves(monkeypatch, index: int) -> tuple[Problem, Planner, list]:
    """Seed-0 hera-reach task ``index``, a planner without the fallback that answers with
    its refinements (not with an optimised path's projection where that is faster), and a
    list that grows by one at each IPOPT solve again with the body's rows
    (`resolve_with_body`)."""
    import armtraj.planner.pipeline as pipeline

    problem = get_distribution("hera-reach").samples(0, index + 1)[index]
    resolved: list = []
    resolve = pipeline.resolve_with_body
    monkeypatch.setattr(
        pipeline, "resolve_with_body", lambda *a, **k: resolved.append(1) or resolve(*a, **k)
    )
    config = PlannerConfig(fallback=False, refine_optimised="off")
    return problem, Planner(None, config), resolved


def test_a_refinement_that_sank_into_the_body_is_projected_out_of_it(monkeypatch):
    """Benchmark task 162 of hera-reach seed 0: IPOPT's refinement without the body's rows
    sinks into the body's clearance. Its path, planned as a `project` hypothesis, comes within
    `OUT_OF_BODY_WITHIN` of that answer's t_f, and the refinement ends there, without the
    second solve from inside the body (69 iterations of small steps). Where it does not
    come that close, the body's rows are solved for as before."""
    import armtraj.planner.pipeline as pipeline

    problem, planner, resolved = _counting_second_solves(monkeypatch, 162)
    projected = planner.plan(problem, "refine")
    assert projected.status == "ok" and verify(problem, projected).feasible
    assert "projected out of the body" in projected.message and not resolved
    assert body_gaps(problem.arm, projected.q, problem.body).min() >= (
        problem.clearance - MARGIN_SLACK
    )
    # the exact 4-start optimum of the benchmark's reference (`armtraj eval --starts 4`)
    assert projected.t_f <= pipeline.OUT_OF_BODY_WITHIN * 1.148482

    # never that close: the rows are solved for, and the faster answer that passes is kept
    monkeypatch.setattr(pipeline, "OUT_OF_BODY_WITHIN", 1.0)
    solved = planner.plan(problem, "refine")
    assert resolved == [1]
    assert solved.status == "ok" and verify(problem, solved).feasible
    assert solved.t_f <= projected.t_f


def test_an_answer_projected_out_of_the_body_within_a_percent_ends_the_refinement(
    monkeypatch,
):
    """Seed-0 task 53: the path of IPOPT's answer without the body's rows, projected out of
    the body, comes 0.33% over that answer's t_f. That is kept (`OUT_OF_BODY_WITHIN` 1.01; at
    1.003 IPOPT solved again from inside the body), and the second solve finds no answer
    faster by as much as 0.05% (on seeds 0, 3 and 5 none did)."""
    import armtraj.planner.pipeline as pipeline

    problem, planner, resolved = _counting_second_solves(monkeypatch, 53)
    kept = planner.plan(problem, "refine")
    assert kept.status == "ok" and verify(problem, kept).feasible
    assert "projected out of the body" in kept.message and not resolved
    monkeypatch.setattr(pipeline, "OUT_OF_BODY_WITHIN", 1.003)
    solved = planner.plan(problem, "refine")
    assert resolved == [1] and solved.status == "ok"
    assert kept.t_f <= 1.0005 * solved.t_f


def test_the_second_solve_with_the_bodys_rows_starts_from_the_plan_out_of_the_body(
    monkeypatch,
):
    """Seed-0 task 86: IPOPT's answer without the body's rows sinks into the body, and its
    path projected out of the body comes more than 1% slower, so IPOPT solves again with the
    rows. It starts from that plan, which keeps the body's clearance, not from the sunk
    answer inside the body, and ends 0.7% faster than from there."""
    import armtraj.planner.pipeline as pipeline

    problem, planner, resolved = _counting_second_solves(monkeypatch, 86)
    starts = []
    resolve = pipeline.resolve_with_body
    monkeypatch.setattr(
        pipeline,
        "resolve_with_body",
        lambda ocp_of, task, first, start=None: (
            starts.append(start) or resolve(ocp_of, task, first, start)
        ),
    )
    planned = planner.plan(problem, "refine")
    assert planned.status == "ok" and verify(problem, planned).feasible
    assert len(starts) == 1 and starts[0] is not None
    assert body_gaps(problem.arm, starts[0].q, problem.body).min() >= (
        problem.clearance - MARGIN_SLACK
    )
    monkeypatch.setattr(
        pipeline,
        "resolve_with_body",
        lambda ocp_of, task, first, start=None: resolve(ocp_of, task, first),
    )
    inside = planner.plan(problem, "refine")
    assert inside.status == "ok" and planned.t_f < 0.997 * inside.t_f


def test_refine_mode_leaves_a_projection_that_failed_the_check_unrefined(monkeypatch):
    """Benchmark task 22 of hera-reach seed 0 has no solution (the certificate proves it):
    no candidate passes the check, and IPOPT from the most promising one would fail at its
    iteration cap (300 ms). The failed candidate goes on to the fallback chain unrefined."""
    import armtraj.planner.pipeline as pipeline

    refined = []
    refine = pipeline.Planner._refined
    monkeypatch.setattr(
        pipeline.Planner, "_refined", lambda *a, **k: refined.append(1) or refine(*a, **k)
    )
    problem = get_distribution("hera-reach").samples(0, 23)[22]
    planner = Planner(None, PlannerConfig(fallback=False, rescue=None, give_way=()))
    failed = planner.plan(problem, "refine")
    assert failed.status != "ok" and failed.plan.answered_by == "none"
    assert not refined and "refine_s" not in failed.plan.stages
    proved = Planner(None, PlannerConfig(rescue=None, give_way=())).plan(problem, "refine")
    assert proved.status == "infeasible" and proved.plan.answered_by == "certificate"
    assert not refined


@pytest.mark.parametrize("mode", ["project", "refine"])
def test_the_line_at_the_speed_bound_answers_before_the_network_is_asked(mode):
    """Where the line is free and the task limited by speed alone, the line timed at the
    speed bound is projected and checked before anything is predicted: within 0.05% of the
    bound (and so of the exact optimum) in both modes, its knots within the exact OCP's
    speed back-off, without IPOPT; where its check fails, the task is planned as without it."""
    problem = get_distribution("hera-reach").samples(0, 1)[0]  # one circle, far from the line
    bound = speed_bound(problem, 50)
    planner = Planner(None, PlannerConfig(fallback=False))
    traj = planner.plan(problem, mode)
    assert traj.status == "ok" and verify(problem, traj).feasible
    assert AT_BOUND in traj.message and traj.iterations == 0
    assert traj.method == ("refined" if mode == "refine" else "projected")
    assert traj.plan.source == "straight" and traj.plan.hypotheses == 1
    assert "predict_s" not in traj.plan.stages and traj.plan.candidates == 1
    assert bound < traj.t_f <= (1 + 5e-4) * bound
    # its knots keep the exact OCP's back-off from the speed limits
    knots = np.max(np.abs(traj.qd) / np.asarray(problem.arm.velocity_limit), axis=1)
    assert SQUEEZE_SPEED - 1e-4 < knots.max() <= 1 - OCPConfig().speed_backoff
    # the same task with a circle on the tool's way halfway along the line: the network is
    # asked
    halfway = (np.asarray(problem.start) + np.asarray(problem.goal)) / 2
    x, y = joint_positions_np(problem.arm, halfway)[-1]
    blocked = replace(problem, circles=problem.circles + ((float(x), float(y), 0.02),))
    assert not _line_is_free(blocked)
    other = planner.plan(blocked, mode)
    assert AT_BOUND not in other.message and "predict_s" in other.plan.stages

    checks = planner._timed_check

    def fails_at_the_bound(problem, cand, stages):  # as if the line missed the goal
        report = checks(problem, cand, stages)
        if cand.message == AT_BOUND:
            return replace(report, feasible=False, reason="goal")
        return report

    planner._timed_check = fails_at_the_bound
    again = planner.plan(problem, mode)
    assert again.status == "ok" and verify(problem, again).feasible
    assert AT_BOUND not in again.message and "predict_s" in again.plan.stages
    assert again.t_f <= 1.005 * bound


def test_a_task_for_another_arm_is_refused_even_where_its_line_would_answer():
    """The model is for 2-joint arms: a 3-joint task is bad input before anything is planned,
    whether or not its straight line at the speed bound would pass without the network."""
    task = Problem(planar3_arm(), (0.3, 0.2, -0.1), (0.5, -0.1, 0.2), body=None)
    planner = Planner(None, PlannerConfig(fallback=False))
    with pytest.raises(ValueError, match="the model is for 2-joint arms, the task has 3"):
        planner.plan_batch([task], "project")


def test_a_task_whose_goal_is_its_start_is_planned_in_every_mode():
    """No travel: nothing to time at the speed bound (which is 0); the planner answers with a
    verified trajectory as for any task, never a division by zero (raw by its rescue, as
    almost always)."""
    task = get_distribution("hera-reach").sample(0, 3)
    still = replace(task, goal=task.start)
    planner = Planner()
    for mode in MODES:
        planned = planner.plan(still, mode)
        assert planned.status == "ok", (mode, planned.message)
        assert verify(still, planned).feasible


def test_tool_speed_limited_tasks_are_answered_by_their_candidates():
    """A 0.25 m/s tool-speed limit (comfortable near people): the projection's knots and the
    check between them come out over the tool's limit as over the joints', and the same
    repairs (local slow-downs, a stretch) bring them within it, instead of the fallback.
    Before, three of these seven solvable tasks failed the check on the tool's speed."""
    from armtraj.arm import tool_velocity_np

    planner = Planner(None, PlannerConfig(fallback=False))
    for task in get_distribution("hera-reach").samples(0, 7):
        limited = replace(task, tool_speed_limit=0.25)
        planned = planner.plan(limited, "project")
        assert planned.status == "ok", planned.message
        assert verify(limited, planned).feasible
        tool = np.linalg.norm(tool_velocity_np(limited.arm, planned.q, planned.qd), axis=1)
        assert tool.max() <= 0.25


def test_the_tool_line_speeds_up_tasks_limited_by_the_tools_speed():
    """With a 0.25 m/s tool limit the fastest motion keeps the tool's path short: the tool
    line as a hypothesis answers one of the first seven seed-0 tasks 9% faster, none slower
    by more than 0.1%."""
    drawn = get_distribution("hera-reach").samples(0, 7)
    tasks = [replace(t, tool_speed_limit=0.25) for t in drawn]
    with_line = Planner(None, PlannerConfig(fallback=False))
    without = Planner(None, PlannerConfig(fallback=False, tool_line=False))
    ratios = [with_line.plan(t, "project").t_f / without.plan(t, "project").t_f for t in tasks]
    assert max(ratios) < 1.001 and min(ratios) < 0.95


def test_a_projection_cutting_only_the_circles_margin_is_cleared_again_before_its_repairs(
    monkeypatch,
):
    """Seed-0 task 83: its first projections come inside a circle's margin, and each was
    repaired for speed (three more projections and two checks) before the margin round
    cleared the path again and made them anew (`PlannerConfig.margin_first`): 20
    projections, 11 without the repairs that are thrown away, and the same t_f."""
    from armtraj.planner.projection import Projector

    task = get_distribution("hera-reach").samples(0, 84)[83]
    original, calls = Projector.project, []

    def counted(self, *args, **kwargs):
        calls.append(1)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(Projector, "project", counted)
    planned = {}
    for first in (False, True):
        calls.clear()
        planner = Planner(None, PlannerConfig(fallback=False, margin_first=first))
        planned[first] = planner.plan(task, "project"), len(calls)
    (before, many), (after, few) = planned[False], planned[True]
    assert after.status == "ok" and verify(task, after).feasible
    assert after.t_f == pytest.approx(before.t_f, rel=1e-3)
    assert few <= 0.6 * many
