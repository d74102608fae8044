"""The package's imports point one way: each unit (a top-level module or a sub-package) imports only units of
lower layers (or itself), so no module or sub-package cycle can form. Every import counts, those inside
functions included. A new unit must be given a layer here.

The layers, bottom to top (why: each one builds on what is below it):

* facts and files: scalars, io_utils, scene_config, tasks, seeds, ray_jobs; the hand's description; the
  geometry helpers and the point-cloud encoder (which the env's student observation runs);
* the clutter layouts; the hand agents; which hand a policy runs on (hand_options); the envs;
* everything that acts on an env (policies: the controllers, the trained networks and their files, the
  policy-spec registry) and the point-cloud pipeline (perception);
* the one evaluator (eval): the trainers select their checkpoints with it, so it sits below them;
* the trainers: rl (teachers, PPO, baselines), then distill (students, which clone rl's teachers);
* the package's facade (``dexsingrasp_ms/__init__.py``), which nothing inside imports.

Nothing in the package imports scripts/, baselines/ or research/.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "dexsingrasp_ms"

LAYER = {
    "scalars": 0, "io_utils": 0, "scene_config": 0, "tasks": 0, "seeds": 0, "ray_jobs": 0,
    "robot_description": 1, "geometry": 1, "pose_reader": 1, "cloud_encoder": 1,
    "control": 2,
    "clutter": 3,
    "agents": 4,
    "hand_options": 5,
    "envs": 6,
    "policies": 7, "perception": 7,
    "eval": 8,
    "rl": 9,
    "distill": 10,
    "": 11,  # dexsingrasp_ms/__init__.py
}  # fmt: skip


def _modules() -> dict[str, Path]:
    out = {}
    for path in PKG.rglob("*.py"):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _imports(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The package modules ``name`` imports (any ``import`` statement, at any depth)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in modules else mod for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in modules and "." in t:
                t = t.rpartition(".")[0]
            if t in modules and t != name:
                found.add(t)
    return found


def _unit(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: _imports(name, path, modules) for name, path in modules.items()}


def test_every_unit_has_a_layer():
    units = {_unit(m) for m in _modules()}
    assert not units - set(LAYER), f"give these units a layer in tests/test_imports.py: {sorted(units - set(LAYER))}"


def test_imports_point_down_the_layers():
    upward = []
    for name, deps in _graph().items():
        for dep in deps:
            a, b = _unit(name), _unit(dep)
            if a != b and LAYER.get(b, -1) >= LAYER.get(a, -1):
                upward.append(f"{name} -> {dep}  ({a or 'dexsingrasp_ms'} layer {LAYER.get(a)}, "
                              f"{b or 'dexsingrasp_ms'} layer {LAYER.get(b)})")  # fmt: skip
    assert not upward, "imports that do not point down the layers:\n" + "\n".join(sorted(upward))


def test_no_module_cycle():
    graph = _graph()
    index, low, stack, on, cycles = {}, {}, [], set(), []

    def visit(v):  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    assert not cycles, f"import cycles: {cycles}"


def test_the_package_imports_no_script_or_research_code():
    for path in PKG.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and not node.level:
                names = [node.module or ""]
            bad = [n for n in names if n.split(".")[0] in ("scripts", "baselines", "research", "tests")]
            assert not bad, f"{path.relative_to(ROOT)} imports {bad}"


def test_the_checker_sees_an_upward_import(tmp_path, monkeypatch):
    """The checker itself: a function-level import of a higher layer is found."""
    modules = {"dexsingrasp_ms.envs.x": tmp_path / "x.py", "dexsingrasp_ms.rl.y": tmp_path / "y.py"}
    modules["dexsingrasp_ms.envs.x"].write_text("def f():\n    from dexsingrasp_ms.rl.y import g\n")
    assert _imports("dexsingrasp_ms.envs.x", modules["dexsingrasp_ms.envs.x"], modules) == {"dexsingrasp_ms.rl.y"}
