"""A small mutation run: does the test suite notice one-token bugs in the files that decide verdicts?

    python tools/mutation.py [--per-file N] [--seed S] [--only FILE]

For each target file every mutation site is listed (a comparison flipped to its neighbour, an
arithmetic operator swapped, a number scaled by ten, ``and``/``or`` swapped, a ``not`` dropped,
a constant ``True``/``False`` negated), ``N`` of them are drawn with the seed, and for each one the
file is rewritten in a scratch copy of the checkout (``git worktree``-free: a plain copy under a
temporary directory) and the file's tests are run. A mutant that makes a test fail (or time
out) is killed; one that passes survives, and is printed with its line so that a person can
decide whether it is equivalent (no behaviour change) or a test is missing. Prints one line per
mutant and a summary; writes nothing into the checkout.
"""

from __future__ import annotations

import argparse
import ast
import os
import random
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: target file -> the tests that cover it (fast selection: no `slow` tests).
TARGETS = {
    "synth/rr.py": ["tests/test_rr.py", "tests/test_rr_ik.py", "tests/test_hand.py"],
    "simgen/sim.py": ["tests/test_simgen_sim.py", "tests/test_physics.py", "tests/test_urdf.py"],
    "validate/physics.py": ["tests/test_physics.py", "tests/test_pipeline_stages.py"],
    "validate/tolerance.py": ["tests/test_validate.py", "tests/test_fit.py", "tests/test_task_strict.py"],
    "hands_kernel/rundir.py": ["tests/test_output_safety.py", "tests/test_simgen_cli.py", "tests/test_hostile.py"],
}

_COMPARE = {ast.Lt: ast.LtE, ast.LtE: ast.Lt, ast.Gt: ast.GtE, ast.GtE: ast.Gt, ast.Eq: ast.NotEq,
            ast.NotEq: ast.Eq, ast.Is: ast.IsNot, ast.IsNot: ast.Is, ast.In: ast.NotIn, ast.NotIn: ast.In}
_BINOP = {ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult, ast.FloorDiv: ast.Mult,
          ast.Pow: ast.Mult}


class _Sites(ast.NodeVisitor):
    """Every mutation site: ``(lineno, col, kind, description)``, in source order."""

    def __init__(self) -> None:
        self.sites: list[tuple[int, int, str, str]] = []
        self._doc: set[int] = set()

    def visit_FunctionDef(self, node):  # docstrings are no code
        if node.body and isinstance(node.body[0], ast.Expr) and isinstance(node.body[0].value, ast.Constant):
            self._doc.add(id(node.body[0].value))
        self.generic_visit(node)

    visit_AsyncFunctionDef = visit_FunctionDef
    visit_ClassDef = visit_FunctionDef
    visit_Module = visit_FunctionDef

    def visit_Compare(self, node):
        for i, op in enumerate(node.ops):
            if type(op) in _COMPARE:
                self.sites.append((node.lineno, node.col_offset, f"compare:{i}",
                                   f"{type(op).__name__} -> {_COMPARE[type(op)].__name__}"))
        self.generic_visit(node)

    def visit_BinOp(self, node):
        if type(node.op) in _BINOP:
            self.sites.append((node.lineno, node.col_offset, "binop",
                               f"{type(node.op).__name__} -> {_BINOP[type(node.op)].__name__}"))
        self.generic_visit(node)

    def visit_BoolOp(self, node):
        self.sites.append((node.lineno, node.col_offset, "boolop", f"{type(node.op).__name__} swapped"))
        self.generic_visit(node)

    def visit_UnaryOp(self, node):
        if isinstance(node.op, ast.Not):
            self.sites.append((node.lineno, node.col_offset, "not", "not dropped"))
        self.generic_visit(node)

    def visit_Constant(self, node):
        if id(node) in self._doc or isinstance(node.value, str):
            return
        if isinstance(node.value, bool):
            self.sites.append((node.lineno, node.col_offset, "bool", f"{node.value} -> {not node.value}"))
        elif isinstance(node.value, (int, float)) and not isinstance(node.value, bool):
            self.sites.append((node.lineno, node.col_offset, "number", f"{node.value!r} -> {_scaled(node.value)!r}"))


def _scaled(v):
    return 1 if v == 0 else v * 10


class _Apply(ast.NodeTransformer):
    def __init__(self, site) -> None:
        self.line, self.col, self.kind, _ = site

    def _here(self, node) -> bool:
        return getattr(node, "lineno", None) == self.line and getattr(node, "col_offset", None) == self.col

    def visit_Compare(self, node):
        self.generic_visit(node)
        if self._here(node) and self.kind.startswith("compare:"):
            i = int(self.kind.split(":")[1])
            node.ops[i] = _COMPARE[type(node.ops[i])]()
        return node

    def visit_BinOp(self, node):
        self.generic_visit(node)
        if self._here(node) and self.kind == "binop":
            node.op = _BINOP[type(node.op)]()
        return node

    def visit_BoolOp(self, node):
        self.generic_visit(node)
        if self._here(node) and self.kind == "boolop":
            node.op = ast.Or() if isinstance(node.op, ast.And) else ast.And()
        return node

    def visit_UnaryOp(self, node):
        self.generic_visit(node)
        if self._here(node) and self.kind == "not":
            return node.operand
        return node

    def visit_Constant(self, node):
        if self._here(node) and self.kind == "bool":
            return ast.copy_location(ast.Constant(not node.value), node)
        if self._here(node) and self.kind == "number":
            return ast.copy_location(ast.Constant(_scaled(node.value)), node)
        return node


def sites_of(path: Path) -> list[tuple[int, int, str, str]]:
    v = _Sites()
    v.visit(ast.parse(path.read_text()))
    return v.sites


def mutant_source(path: Path, site) -> str:
    tree = _Apply(site).visit(ast.parse(path.read_text()))
    return ast.unparse(ast.fix_missing_locations(tree))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-file", type=int, default=25)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", default=None, help="one target file")
    ap.add_argument("--timeout", type=float, default=600.0)
    args = ap.parse_args(argv)
    targets = {k: v for k, v in TARGETS.items() if args.only in (None, k)}
    scratch = Path(tempfile.mkdtemp(prefix="mutation-"))
    copy = scratch / "repo"
    shutil.copytree(ROOT, copy, ignore=shutil.ignore_patterns(".git", ".venv", "runs", "__pycache__", "*.egg-info"))
    env = dict(os.environ, PYTHONPATH=str(copy), PYTHONDONTWRITEBYTECODE="1")
    totals = {"killed": 0, "survived": 0}
    survivors = []
    try:
        for rel, tests in targets.items():
            src = ROOT / rel
            sites = sites_of(src)
            chosen = sorted(random.Random(f"{args.seed}:{rel}").sample(sites, min(args.per_file, len(sites))))
            for site in chosen:
                (copy / rel).write_text(mutant_source(src, site))
                try:
                    r = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider",
                                        "-m", "not slow", *tests], cwd=copy, env=env, capture_output=True,
                                       text=True, timeout=args.timeout)
                    killed = r.returncode != 0
                except subprocess.TimeoutExpired:
                    killed = True
                line = src.read_text().splitlines()[site[0] - 1].strip()
                verdict = "killed" if killed else "SURVIVED"
                totals["killed" if killed else "survived"] += 1
                print(f"{verdict:8} {rel}:{site[0]} {site[3]:28} | {line[:90]}", flush=True)
                if not killed:
                    survivors.append((rel, site, line))
            shutil.copy(src, copy / rel)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    n = totals["killed"] + totals["survived"]
    print(f"mutants: {n}, killed {totals['killed']}, survived {totals['survived']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
