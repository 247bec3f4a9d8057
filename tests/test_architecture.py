"""The shape of the code: dependencies point one way, modules talk through public names.

Read from the source with ``ast`` (nothing is imported): every import of an
era_sim / era_controller module, at module level or inside a function, is an
edge of the graph that must have no cycle; the simulator core imports no ROS
and no controller; and no module imports another module's ``_private`` name.
"""

from __future__ import annotations

import ast
import os

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGES = {"era_sim": os.path.join(ROOT, "src", "era_sim", "era_sim"),
            "era_controller": os.path.join(ROOT, "src", "era_controller", "era_controller")}
#: the simulator core: no rclpy, no message packages, no controller, no torch
CORE = ("era_sim.params", "era_sim.layout", "era_sim.model", "era_sim.rollout", "era_sim.env",
        "era_sim.session", "era_sim.render", "era_sim.figures", "era_sim.rt")


def _modules():
    for pkg, base in PACKAGES.items():
        for dirpath, _, files in os.walk(base):
            for f in files:
                if f.endswith(".py"):
                    rel = os.path.relpath(os.path.join(dirpath, f), base)[:-3].replace(os.sep, ".")
                    name = pkg if rel == "__init__" else f"{pkg}.{rel.removesuffix('.__init__')}"
                    yield name, os.path.join(dirpath, f)


MODULES = dict(_modules())


def _imports(name, path):
    """(imported module, imported names, line) for every import in the file."""
    tree = ast.parse(open(path, encoding="utf-8").read(), path)
    is_pkg = path.endswith("__init__.py")
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, [], node.lineno
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = name.split(".")
                base = parts if is_pkg else parts[:-1]
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            yield mod, [a.name for a in node.names], node.lineno


def _resolve(mod, names):
    """The project modules an import statement loads (a module, or names that are submodules)."""
    out = []
    if mod in MODULES:
        out.append(mod)
    for n in names:
        if f"{mod}.{n}" in MODULES:
            out.append(f"{mod}.{n}")
    return out


GRAPH = {m: sorted({t for mod, names, _ in _imports(m, p) for t in _resolve(mod, names)} - {m})
         for m, p in MODULES.items()}


def _parents(m):
    parts = m.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts))]


def test_no_import_cycle_function_local_imports_included():
    # importing a submodule runs its packages' __init__ first: those are edges too
    graph = {m: set(GRAPH[m]) | {p for t in GRAPH[m] for p in _parents(t) if p in MODULES and p != m
                                 and not m.startswith(p + ".")}
             for m in GRAPH}
    colour, stack, cycles = {}, [], []

    def visit(m):
        colour[m] = 1
        stack.append(m)
        for t in sorted(graph[m]):
            if colour.get(t) == 1:
                cycles.append(stack[stack.index(t):] + [t])
            elif t not in colour:
                visit(t)
        stack.pop()
        colour[m] = 2

    for m in sorted(graph):
        if m not in colour:
            visit(m)
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


@pytest.mark.parametrize("mod", CORE)
def test_the_core_imports_no_ros_no_torch_and_no_controller(mod):
    bad = [(m, line) for m, _, line in _imports(mod, MODULES[mod])
           if m.split(".")[0] in ("rclpy", "era_msgs", "torch", "era_controller", "rcl_interfaces")]
    assert not bad, f"{mod} imports {bad}"


def test_the_policy_registry_knows_no_format():
    deps = GRAPH["era_controller.policies"]
    assert not [d for d in deps if d.startswith(("era_controller.learning", "era_controller.peers",
                                                   "era_controller.artifacts"))], deps


def test_no_module_imports_another_modules_private_names():
    bad = []
    for m, p in MODULES.items():
        for mod, names, line in _imports(m, p):
            for n in names:
                if n.startswith("_") and not n.startswith("__") and mod.split(".")[0] in PACKAGES:
                    bad.append(f"{m}:{line} imports {mod}.{n}")
    assert not bad, bad


def test_ray_is_imported_by_the_distributed_module_alone():
    importers = sorted({m for m, p in MODULES.items() for mod, _, _ in _imports(m, p) if mod.split(".")[0] == "ray"})
    assert importers == ["era_controller.distributed"], importers


def test_the_distributed_module_imports_ray_only_when_a_pool_connects():
    # module-level imports run for every user of the module (the CLI parsers, the nodes' evaluate);
    # the nodes and the demo never running a --ray path is checked in test_ray (in a fresh process)
    tree = ast.parse(open(MODULES["era_controller.distributed"], encoding="utf-8").read())
    top = [a.name for node in tree.body if isinstance(node, ast.Import) for a in node.names]
    top += [node.module or "" for node in tree.body if isinstance(node, ast.ImportFrom)]
    assert top and not [m for m in top if m.split(".")[0] == "ray"], top
