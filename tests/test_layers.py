"""Layers: every module of rcrid, rcrid.codegen and rcrid.hil belongs to one layer, nothing
imports a higher layer, and no modules import each other in a cycle.

The import graph is read from the source (an AST walk, function-level imports included),
so a lazy import cannot hide an upward edge. A module missing from :data:`LAYER` fails the
test: a new module must be placed in a layer. The layers, lowest first, are described in
``docs/architecture.md``.

The one reference that goes up is deliberate and invisible to the walk: ``rcrid/__init__.py``
re-exports the verbs of :mod:`rcrid.api` (application layer) on first attribute access
through ``importlib.import_module``, so that ``import rcrid`` stays light and ``rcrid.X``
works. The package itself holds only ``__version__``, which every layer may import.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
#: import name -> source folder
ROOTS = {"rcrid": REPO / "rcrid", "rcrid.codegen": REPO / "codegen", "rcrid.hil": REPO / "hil"}

CORE, SIM, HIL, CASES, APP = range(5)
NAMES = {CORE: "core numerics", SIM: "simulation and code generation", HIL: "HIL",
         CASES: "plant cases", APP: "application"}

_core = """rcrid rcrid.errors rcrid.blas rcrid.safeio rcrid.jsonable rcrid.quantizer rcrid.cnames
rcrid.units rcrid.progress rcrid.lti rcrid.frf rcrid.multisine rcrid.estimation rcrid.scenarios
rcrid.plants rcrid.controllers rcrid.weights rcrid.closedloop rcrid.coprime rcrid.fit
rcrid.rmfd rcrid.modelset rcrid.ordersel rcrid.skewmu rcrid.genplant rcrid.hinf rcrid.dk
rcrid.evaluate rcrid.reduction rcrid.ctrlio rcrid.cachefile"""
_sim = """rcrid.sim rcrid.sim.loop rcrid.sim.reference rcrid.sim.results rcrid.sim.fmu
rcrid.sim.master rcrid.sim.runner rcrid.sim.setup rcrid.clexperiment
rcrid.codegen rcrid.codegen.discretize rcrid.codegen.realization rcrid.codegen.csource
rcrid.codegen.cbinding rcrid.codegen.fmu rcrid.codegen.controllerfmu rcrid.codegen.plantfmu
rcrid.codegen.cosimrunner rcrid.codegen.artifacts"""
_hil = """rcrid.hil rcrid.hil.dbc rcrid.hil.e2e rcrid.hil.layout rcrid.hil.target rcrid.hil.plant
rcrid.hil.controller rcrid.hil.node rcrid.hil.ctrlproc rcrid.hil.vbus rcrid.hil.socketbus
rcrid.hil.faults rcrid.hil.runner rcrid.hil.remote rcrid.hil.compiled rcrid.hil.reference
rcrid.hil.record rcrid.hil.rehearsal"""
_cases = """rcrid.cases rcrid.cases.base rcrid.cases.three_mass rcrid.cases.two_mass
rcrid.cases.reticle_stage rcrid.cases.state_space rcrid.cases.frf rcrid.cases.fmu"""
_app = """rcrid.study rcrid.logsetup rcrid.runfolder rcrid.pipeline rcrid.stages rcrid.sweep
rcrid.report rcrid.cexp
rcrid.plots rcrid.verify rcrid.junit rcrid.api rcrid.cli rcrid.__main__ rcrid.commands
rcrid.commands.run rcrid.commands.study rcrid.commands.demo rcrid.commands.sweep
rcrid.commands.cexp rcrid.commands.codegen rcrid.commands.build_fmus rcrid.commands.cosim
rcrid.commands.hil"""

#: module -> layer
LAYER = {m: layer for layer, text in ((CORE, _core), (SIM, _sim), (HIL, _hil),
                                      (CASES, _cases), (APP, _app)) for m in text.split()}


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg, root in ROOTS.items():
        for f in sorted(root.rglob("*.py")):
            if "__pycache__" in f.parts:
                continue
            parts = [p for p in f.relative_to(root).with_suffix("").parts if p != "__init__"]
            mods[".".join([pkg, *parts])] = f
    return mods


MODULES = _modules()


def _imports(name: str, path: Path) -> set[str]:
    """The modules of the project that ``name`` imports anywhere in its source."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module
            targets = [mod] + [f"{mod}.{a.name}" for a in node.names]
        else:
            continue
        out.update(t for t in targets if t in MODULES and t != name)
    return out


GRAPH = {name: _imports(name, path) for name, path in MODULES.items()}


def test_every_module_has_a_layer():
    missing = sorted(set(MODULES) - set(LAYER))
    assert not missing, (f"modules without a layer: {missing}; add them to LAYER in "
                         "tests/test_layers.py and to docs/architecture.md")
    stale = sorted(set(LAYER) - set(MODULES))
    assert not stale, f"LAYER names modules that do not exist: {stale}"


def test_nothing_imports_a_higher_layer():
    up = [f"{a} ({NAMES[LAYER[a]]}) -> {b} ({NAMES[LAYER[b]]})"
          for a, deps in sorted(GRAPH.items()) for b in sorted(deps)
          if a in LAYER and b in LAYER and LAYER[b] > LAYER[a]]
    assert not up, "upward imports:\n" + "\n".join(up)


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index, low, on, stack, out = {}, {}, set(), [], []
    counter = 0
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
    return out


def test_no_import_cycles():
    cycles = _cycles(GRAPH)
    assert not cycles, "modules that import each other: " + "; ".join(
        " <-> ".join(c) for c in cycles)


@pytest.mark.parametrize("graph, expect", [
    ({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}, [["a", "b", "c"]]),
    ({"a": {"b"}, "b": set(), "c": {"b"}}, []),
])
def test_the_cycle_finder_finds_cycles(graph, expect):
    assert _cycles(graph) == expect


def test_the_walk_sees_function_level_and_relative_imports(tmp_path):
    """The walk counts an import inside a function and resolves ``from . import x``."""
    p = tmp_path / "m.py"
    p.write_text("def f():\n    from rcrid.sim import loop\n    from . import lti\n")
    assert _imports("rcrid.mod", p) == {"rcrid.sim", "rcrid.sim.loop", "rcrid", "rcrid.lti"}
