"""Compiled CasADi functions and their numpy buffer calls (armtraj.codegen)."""

from __future__ import annotations

import shutil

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
