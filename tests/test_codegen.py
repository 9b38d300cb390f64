"""Compiled CasADi functions and their numpy buffer calls (armtraj.codegen)."""

from __future__ import annotations

import shutil
import time

import casadi as ca
import numpy as np
import pytest

from armtraj.codegen import BufferedFunction, cache_dir, compiled


def _function() -> ca.Function:
    x = ca.SX.sym("x", 3, 2)
    y = ca.SX.sym("y")
    kernel = ca.Function("kernel", [x, y], [ca.sin(x) * y, ca.sum1(x)])
    X, Y = ca.MX.sym("X", 3, 8), ca.MX.sym("Y", 1, 4)
    return ca.Function("codegen_test", [X, Y], kernel.map(4)(X, Y))


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("ARMTRAJ_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv("ARMTRAJ_CODEGEN", raising=False)
    return tmp_path


def test_compiled_function_matches_the_virtual_machine_and_is_cached(cache):
    fn = _function()
    rng = np.random.default_rng(0)
    X, Y = rng.normal(size=(3, 8)), rng.normal(size=(1, 4))
    # armtraj's machines and CI have a C compiler; without one this test says so (the VM
    # fallback is tested below with the compiler hidden)
    assert shutil.which("cc") or shutil.which("gcc"), "no C compiler: install gcc"
    fast = compiled(fn)
    assert fast.is_a("External")
    for want, got in zip(fn(X, Y), fast(X, Y), strict=True):
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-14)
    (library,) = (cache_dir() / "codegen").glob("codegen_test-*.so")
    stamp = library.stat().st_mtime_ns
    compiled(fn)  # a second build finds the library and does not compile again
    assert library.stat().st_mtime_ns == stamp
    assert list((cache_dir() / "codegen").iterdir()) == [library]  # no partial files left


def test_without_a_compiler_the_function_runs_in_the_vm(cache, monkeypatch):
    monkeypatch.setenv("ARMTRAJ_CODEGEN", "0")
    fn = compiled(_function())
    assert not fn.is_a("External")
    assert not (cache / "codegen").exists()


def test_a_failing_compiler_warns_and_falls_back(cache, monkeypatch, tmp_path):
    broken = tmp_path / "cc"
    broken.write_text("#!/bin/sh\nexit 1\n")
    broken.chmod(0o755)
    monkeypatch.setenv("CC", str(broken))
    with pytest.warns(RuntimeWarning, match="compiling codegen_test failed"):
        fn = compiled(_function())
    assert not fn.is_a("External")
    X, Y = np.ones((3, 8)), np.ones((1, 4))
    np.testing.assert_allclose(np.asarray(fn(X, Y)[1]), np.full((1, 8), 3.0))


def test_buffered_call_matches_the_dm_call_and_returns_fresh_arrays(cache):
    fn = compiled(_function())
    call = BufferedFunction(fn)
    rng = np.random.default_rng(1)
    X, Y = rng.normal(size=(3, 8)), rng.normal(size=(1, 4))
    first = call(X, Y)
    for want, got in zip(fn(X, Y), first, strict=True):
        assert got.shape == want.shape
        np.testing.assert_allclose(got, np.asarray(want), rtol=1e-14)
    kept = first[0].copy()
    call(2 * X, Y)
    np.testing.assert_array_equal(first[0], kept)  # outputs are not overwritten by later calls
    with pytest.raises(ValueError):
        call(X)


def test_buffered_call_rejects_sparse_outputs():
    x = ca.SX.sym("x", 3)
    with pytest.raises(ValueError, match="sparse"):
        BufferedFunction(ca.Function("diag", [x], [ca.diag(x)]))


def _small_ocp():
    """A hera task with two circles and the body on a 6-interval grid: its NLP compiles in
    seconds."""
    from armtraj.datagen.distributions import get_distribution
    from armtraj.ocp.seeds import SeedConfig, path_guess, seed_paths
    from armtraj.ocp.structure import OCPConfig, Structure
    from armtraj.ocp.transcription import MinTimeOCP

    problem = get_distribution("hera-reach").samples(3, 9)[8]
    structure = Structure.of(problem)
    ocp = MinTimeOCP(structure, OCPConfig(N=6))
    guess = path_guess(problem, seed_paths(problem, SeedConfig(), 1)[0], ocp.N, SeedConfig())
    return ocp, problem, guess, lambda: MinTimeOCP(structure, OCPConfig(N=6))


def test_the_solver_on_the_compiled_nlp_takes_the_vms_iterates(cache):
    ocp, problem, guess, again = _small_ocp()
    in_vm = ocp.solve(problem, guess).trajectory  # while the background build runs
    twin = again()  # the same NLP in this process: a second builder, which leaves it to the first
    twin.solve(problem, guess)
    assert ocp.wait_compiled(timeout_s=300), ocp._nlp_build.failed()
    assert twin.wait_compiled(timeout_s=60)
    fast = ocp.solve(problem, guess).trajectory
    assert fast.status == in_vm.status == "ok"
    assert fast.iterations == in_vm.iterations
    assert fast.t_f == in_vm.t_f  # the same operations in the same order: the same bits
    np.testing.assert_array_equal(fast.q, in_vm.q)
    later = again()  # a later OCP of the same NLP loads the library, builds nothing
    assert later._nlp_build.ready() is not None and later._nlp_build._builder is None
    assert sorted(p.suffix for p in (cache / "nlp").iterdir()) == [".lock", ".slot", ".so"]


def test_a_failed_nlp_build_is_recorded_and_the_vm_solves(cache, monkeypatch, tmp_path):
    broken = tmp_path / "cc"
    broken.write_text("#!/bin/sh\necho 'no space left' >&2\nexit 1\n")
    broken.chmod(0o755)
    monkeypatch.setenv("CC", str(broken))
    ocp, problem, guess, again = _small_ocp()
    assert not ocp.wait_compiled(timeout_s=300)
    assert "no space left" in ocp._nlp_build.failed()
    assert ocp.solve(problem, guess).trajectory.status == "ok"
    assert again()._nlp_build._builder is None  # not tried again


def test_codegen_kernels_leaves_the_nlp_in_the_vm(cache, monkeypatch):
    monkeypatch.setenv("ARMTRAJ_CODEGEN", "kernels")
    ocp, problem, guess, _ = _small_ocp()
    assert ocp.solve(problem, guess).trajectory.status == "ok"
    assert not ocp.wait_compiled(timeout_s=5)
    assert not (cache / "nlp").exists()
    assert compiled(_function()).is_a("External")  # the kernels are still compiled


def test_an_nlp_over_the_size_cap_is_left_to_the_vm(cache, monkeypatch):
    from armtraj import codegen

    ocp, *_ = _small_ocp()
    nlp = ocp._nlp
    fn = ca.Function("nlp", [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]], ["x", "p"], ["f", "g"])
    library = cache / "nlp" / "nlp-test.so"
    library.parent.mkdir()
    source = library.with_suffix(".casadi")
    source.write_text(fn.serialize())
    monkeypatch.setattr(codegen, "NLP_MAX_C_BYTES", 1000)
    monkeypatch.chdir(cache)  # the build works in a folder of its own and leaves this one
    codegen._build_nlp(source, library, "cc")  # in this process: the cap patched
    assert not library.exists() and not source.exists()
    assert "over NLP_MAX_C_BYTES" in library.with_suffix(".failed").read_text()


def test_an_ocp_without_the_deadline_callback_takes_the_same_iterates(cache, monkeypatch):
    monkeypatch.setenv("ARMTRAJ_CODEGEN", "kernels")  # the VM: no NLP build to wait for
    from armtraj.ocp.structure import OCPConfig
    from armtraj.ocp.transcription import MinTimeOCP

    ocp, problem, guess, _ = _small_ocp()
    plain = MinTimeOCP(ocp.structure, OCPConfig(N=6), stoppable=False)
    with_callback, without = ocp.solve(problem, guess), plain.solve(problem, guess)
    assert with_callback.trajectory.status == without.trajectory.status == "ok"
    assert with_callback.trajectory.iterations == without.trajectory.iterations
    assert with_callback.trajectory.t_f == without.trajectory.t_f
    with pytest.raises(ValueError, match="stoppable"):
        plain.solve(problem, guess, deadline=time.perf_counter() + 1.0)
