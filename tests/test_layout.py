"""The layout as an architecture: no import cycles, lazy imports only for heavy libraries,
libraries never import the CLI, public names never shadowed, the README's example runs, and
nothing armtraj runs writes into the caller's folder."""

from __future__ import annotations

import ast
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: import package -> source folder (pyproject's package-dir)
FOLDERS = {
    "armtraj": ROOT / "armtraj",
    "armtraj.datagen": ROOT / "datagen",
    "armtraj.models": ROOT / "models",
    "armtraj.envs": ROOT / "envs",
    "armtraj.train": ROOT / "train",
    "armtraj.eval": ROOT / "eval",
}
#: Libraries that may be imported inside a function: heavy and optional at run time, and the
#: project modules that import them at module level.
HEAVY = ("torch", "stable_baselines3", "ray", "matplotlib", "safetensors")
HEAVY_PROJECT = ("armtraj.models", "armtraj.train")


def _modules() -> dict[str, Path]:
    mods = {}
    for package, folder in FOLDERS.items():
        for path in folder.rglob("*.py"):
            rel = path.relative_to(folder).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            name = ".".join([package, *parts])
            if (
                package == "armtraj"
                and parts
                and parts[0] in {p.split(".")[1] for p in FOLDERS if p != "armtraj"}
            ):
                continue
            mods[name] = path
    return mods


def _type_checking_lines(tree: ast.AST) -> set[int]:
    lines = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for sub in ast.walk(node):
                if hasattr(sub, "lineno"):
                    lines.add(sub.lineno)
    return lines


def _imports(name: str, path: Path, modules: dict[str, Path]):
    """(target module, function-level?) for every import in the module's source."""
    tree = ast.parse(path.read_text())
    skip = _type_checking_lines(tree)
    nested = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            for sub in ast.walk(node):
                if isinstance(sub, (ast.Import, ast.ImportFrom)):
                    nested.add(id(sub))
    found = []
    for node in ast.walk(tree):
        if not isinstance(node, (ast.Import, ast.ImportFrom)) or node.lineno in skip:
            continue
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        else:
            base = node.module or ""
            if node.level:
                pkg = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
                for _ in range(node.level - 1):
                    pkg = pkg.rsplit(".", 1)[0]
                base = f"{pkg}.{base}" if base else pkg
            # `from package import submodule` imports the submodule
            targets = [
                f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names
            ]
        for target in targets:
            found.append((target, id(node) in nested, node.lineno))
    return found


def _graph():
    modules = _modules()
    edges, lazy = {m: set() for m in modules}, []
    for name, path in modules.items():
        for target, nested, line in _imports(name, path, modules):
            if nested:
                lazy.append((name, target, line))
            while target and target not in modules:  # `import a.b.c` -> the deepest module
                target = target.rpartition(".")[0]
            if target and target != name:
                edges[name].add(target)
    return modules, edges, lazy


def test_the_import_graph_has_no_cycle_function_level_imports_included():
    _, edges, _ = _graph()
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for t in sorted(edges[m]):
            if state.get(t) == 1:
                cycle = stack[stack.index(t) :] + [t]
                pytest.fail("import cycle: " + " -> ".join(cycle))
            if t not in state:
                visit(t)
        stack.pop()
        state[m] = 2

    for m in sorted(edges):
        if m not in state:
            visit(m)
    assert len(edges) > 40  # the graph was really built


def test_function_level_imports_are_only_for_heavy_libraries():
    _, _, lazy = _graph()
    allowed = HEAVY + HEAVY_PROJECT
    bad = [
        f"{m}:{line} imports {t}"
        for m, t, line in lazy
        if not any(t == a or t.startswith(a + ".") for a in allowed)
    ]
    assert not bad, "\n".join(bad)


def test_libraries_never_import_the_cli():
    _, edges, _ = _graph()
    bad = [
        f"{m} -> {t}"
        for m, ts in edges.items()
        for t in ts
        if t.startswith("armtraj.cli") and not m.startswith("armtraj.cli")
    ]
    assert not bad, bad


def test_public_names_are_not_shadowed_by_submodules():
    modules = _modules()
    import importlib

    for package in [m for m, p in modules.items() if p.name == "__init__.py"]:
        mod = importlib.import_module(package)
        for name in getattr(mod, "__all__", []):
            assert f"{package}.{name}" not in modules, f"{package}.{name} is also a submodule"
    for name in modules:  # every module imported: no submodule may replace a public name
        if not name.endswith("__main__"):
            importlib.import_module(name)
    import armtraj

    for name in armtraj.__all__:
        assert type(getattr(armtraj, name)).__name__ != "module", name
    assert callable(armtraj.verify) and callable(armtraj.solve) and callable(armtraj.plan)


def _readme_example() -> str:
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert blocks, "the README has a Python example"
    return blocks[0]


def test_the_readme_python_example_runs_as_written(tmp_path):
    from armtraj.paper import case_path

    (tmp_path / "problem.json").write_text(case_path(1).read_text())
    code = "import armtraj.ocp.exact, armtraj.check.verifier\n" + _readme_example()
    res = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=600
    )
    assert res.returncode == 0, res.stderr[-3000:]
    saved = json.loads((tmp_path / "traj.json").read_text())
    assert saved["status"] == "ok" and len(saved["tau"]) == len(saved["t"]) - 1


def _listing(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


def test_commands_write_only_what_was_asked_for(tmp_path):
    """solve, plan and datagen run in an empty folder: afterwards it holds their outputs."""
    from armtraj.paper import case_path

    work = tmp_path / "work"
    work.mkdir()
    problem = tmp_path / "p.json"
    problem.write_text(case_path(1).read_text())
    cli = [sys.executable, "-m", "armtraj.cli"]
    env = {"ARMTRAJ_CACHE_DIR": str(tmp_path / "cache"), "PATH": "/usr/bin:/bin"}
    import os

    env = {**os.environ, **env}
    for args in (
        ["solve", str(problem), "-o", "solved.json"],
        ["plan", str(problem), "-o", "planned.json", "--mode", "project"],
        ["datagen", "--n", "2", "--seed", "5", "--out", "data", "--progress", "none"],
    ):
        res = subprocess.run(cli + args, cwd=work, capture_output=True, text=True, env=env)
        assert res.returncode in (0, 1), res.stderr[-2000:]
    top = {p.name for p in work.iterdir()}
    assert top == {"solved.json", "planned.json", "data"}, top
