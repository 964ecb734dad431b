"""The architecture as drawn from the code (issue 12's acceptance): the import graph, the layers,
the kernel's dependencies, module sizes and self-contained docs.

The graph is read with ``ast`` from every module of the five packages, so it holds every
``import`` the code can execute, including imports inside functions (a lazy import that closes
a circle or reaches up a layer is the same design defect, only deferred).
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: Bottom to top: a module may import its own layer and the ones before it, never one after.
LAYERS = ("hands_kernel", "synth", "embody", "drive", "simgen", "validate", "cad", "binary_hands")

#: ``python -m synth|simgen|validate`` are aliases of the one CLI: each stage's ``__main__.py``
#: imports :func:`binary_hands.cli.alias_main` and nothing of the stage imports it back.
ALIAS_SHIMS = {"synth.__main__", "simgen.__main__", "validate.__main__"}

MAX_LINES = 500

#: Modules over :data:`MAX_LINES` that are one mathematical concept each, whose parts share their
#: private helpers and tolerances and would only be scattered by a split.
SINGLE_CONCEPT = {
    # the closed-form spatial RR solver: the degree-6 polynomial, its roots, the two real
    # solutions, their error estimates and the degeneracy statuses, plus RR inverse kinematics
    # that reuses the same factorisation
    "synth/rr.py",
    # Eq. (2) solvability: the dynamic program over root subgraphs and its brute-force oracle
    # share the path sets and counting rules
    "synth/solvability.py",
}

#: Modules over the limit that are to be split (issue 12) but not yet on this branch. Each entry
#: must still be over the limit: once it is split, this test fails until the entry is removed.
PENDING_SPLIT: set[str] = set()

#: Files that still point outside the repository on this branch, fixed by the docs work of issue
#: 12 (README.md and synth/__init__.py are outside this branch's ownership). The set must be
#: exactly the offenders: a new one fails, and so does a fixed one until it is removed here.
PENDING_OUTSIDE_REFERENCES: set[str] = set()


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg in LAYERS:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            mods[".".join(parts)] = path
    return mods


def _resolve(name: str, mods) -> str | None:
    """The module of ours that ``name`` (a module or a name inside one) lives in, if any."""
    while name and name not in mods:
        name = name.rpartition(".")[0]
    return name or None


def _imports(module: str, path: Path, mods) -> tuple[set[str], set[str]]:
    """``(modules of ours, top-level names of everything else)`` that ``module`` imports."""
    ours, other = set(), set()
    base = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                b = base
                for _ in range(node.level - 1):
                    b = b.rpartition(".")[0]
                mod = f"{b}.{node.module}" if node.module else b
            else:
                mod = node.module
            # `from pkg import sub` imports the submodule where there is one, else a name of pkg
            targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in mods else mod for a in node.names]
        else:
            continue
        for t in targets:
            r = _resolve(t, mods)
            if r is None:
                other.add(t.split(".")[0])
            elif r != module:
                ours.add(r)
    return ours, other


@pytest.fixture(scope="module")
def graph():
    mods = _modules()
    assert len(mods) > 50 and {"synth.dq", "hands_kernel.errors", "binary_hands.cli"} <= set(mods)
    edges, external = {}, {}
    for m, p in mods.items():
        edges[m], external[m] = _imports(m, p, mods)
    return mods, edges, external


def _circles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan, iterative)."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = 0
    for root in edges:
        if root in index:
            continue
        work = [(root, iter(sorted(edges[root])))]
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
                    work.append((w, iter(sorted(edges.get(w, ())))))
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
    return sorted(out)


def _upward(edges: dict[str, set[str]]) -> list[tuple[str, str]]:
    def layer(m: str) -> int:
        return LAYERS.index(m.split(".")[0])

    return sorted((m, t) for m, ts in edges.items() for t in ts
                  if layer(t) > layer(m) and m not in ALIAS_SHIMS)


def test_the_checks_catch_what_they_look_for():
    """The graph checks on small graphs with a known answer (so that a pass means something)."""
    assert _circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _circles({"a": {"b"}, "b": set(), "c": {"a", "b"}}) == []
    assert _circles({"a": {"b"}, "b": {"a"}, "c": {"d"}, "d": {"c"}}) == [["a", "b"], ["c", "d"]]
    assert _upward({"synth.x": {"validate.y", "hands_kernel.z"}, "validate.y": {"synth.x"},
                    "synth.__main__": {"binary_hands.cli"}}) == [("synth.x", "validate.y")]


def test_no_import_circles(graph):
    _, edges, _ = graph
    assert _circles(edges) == []


def test_no_import_reaches_up_a_layer(graph):
    _, edges, _ = graph
    assert _upward(edges) == []
    # the documented exception is real and is the only one
    for shim in ALIAS_SHIMS:
        assert edges[shim] == {"binary_hands.cli"}, (shim, edges[shim])


def test_the_kernel_needs_only_numpy_isal_and_the_standard_library(graph):
    # isal: the npz files' deflate (hands_kernel/zipwrite.py), ISA-L's, seven times zlib's speed.
    mods, edges, external = graph
    kernel = [m for m in mods if m.split(".")[0] == "hands_kernel"]
    assert kernel
    for m in kernel:
        assert all(t.startswith("hands_kernel") for t in edges[m]), (m, edges[m])
        foreign = {t for t in external[m] if t not in sys.stdlib_module_names and t != "__future__"}
        assert foreign <= ({"numpy", "isal"} if m == "hands_kernel.zipwrite" else {"numpy"}), (m, foreign)


def test_module_sizes():
    over = {}
    for _m, path in _modules().items():
        n = len(path.read_text().splitlines())
        if n > MAX_LINES:
            over[str(path.relative_to(ROOT))] = n
    unexplained = set(over) - SINGLE_CONCEPT - PENDING_SPLIT
    assert not unexplained, {k: over[k] for k in unexplained}
    assert PENDING_SPLIT <= set(over), f"split already, remove from PENDING_SPLIT: {PENDING_SPLIT - set(over)}"


def test_nothing_points_outside_the_repository():
    files = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    needle = b".." + b"/shared"  # spelt in two parts so that this file does not contain it
    offenders = set()
    for name in files.decode().split("\0"):
        path = ROOT / name
        if name and path.is_file() and needle in path.read_bytes():
            offenders.add(name)
    assert offenders == PENDING_OUTSIDE_REFERENCES


def _prints_and_argparse(tree: ast.AST) -> list:
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "print":
            found.append(("print", node.lineno))
        elif isinstance(node, ast.Import) and any(a.name.split(".")[0] == "argparse" for a in node.names):
            found.append(("argparse", node.lineno))
        elif isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "argparse":
            found.append(("argparse", node.lineno))
    return sorted(found, key=lambda f: f[1])


def test_cad_builds_on_the_layers_below_validate_and_only_the_cli_imports_it(graph):
    """cad/ (issue 28) imports embody, drive, simgen, synth and hands_kernel, not validate; of the
    other packages only binary_hands imports it; and it neither prints nor parses arguments."""
    mods, edges, _ = graph
    for m in (m for m in mods if m.split(".")[0] == "cad"):
        assert all(t.split(".")[0] != "validate" for t in edges[m]), (m, edges[m])
        assert _prints_and_argparse(ast.parse(mods[m].read_text())) == [], m
    users = {m.split(".")[0] for m, ts in edges.items() for t in ts if t.split(".")[0] == "cad"}
    assert users <= {"cad", "binary_hands"}, users


def test_validate_neither_prints_nor_parses_arguments():
    """validate/ is library code: the terminal output and the argument parsers of its commands
    live in binary_hands/commands (issue 12). The alias shim __main__.py only forwards to the CLI."""
    assert _prints_and_argparse(ast.parse("import argparse\nprint(1)\nfrom argparse import Namespace\n")) == [
        ("argparse", 1), ("print", 2), ("argparse", 3)]
    offenders = {}
    for path in sorted((ROOT / "validate").rglob("*.py")):
        found = _prints_and_argparse(ast.parse(path.read_text()))
        if found:
            offenders[str(path.relative_to(ROOT))] = found
    assert offenders == {}
