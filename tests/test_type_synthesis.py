"""Type synthesis (synth.type_synthesis, ``binary-hands types``) against an independent enumeration.

The oracle builds every *ordered* tree (children in every order, every joint count per edge),
identifies isomorphic ones by a canonical form of its own (sorted nested tuples, not the
module's notation order), takes ``m`` from Eq. (2) in exact fractions, and decides solvability
with :func:`synth.solvability.solvability_brute_force`, which lists every subgraph (root and
re-rooted fingertip subsets) and shares nothing with the dynamic program but Eq. (2) itself
(:func:`synth.solvability.positions`) and the argument checks.
"""

from __future__ import annotations

import functools
import json
import random
from fractions import Fraction
from itertools import product

import numpy as np
import pytest
from test_task_authoring import truth_match, truth_tolerance

from binary_hands.cli import main
from hands_kernel.errors import InputError
from synth import families
from synth.solvability import is_solvable, solvability, solvability_brute_force
from synth.topology import parse
from synth.type_synthesis import (
    binary_hands_with,
    canonical,
    fingertip_orders,
    labelled_key,
    list_types,
    map_fixed_axes,
    order_count,
)


# ----------------------------------------------------------------------------- the oracle
def _compositions(total: int, parts: int, low: list[int]):
    """Ordered tuples of ``parts`` integers, part ``i`` at least ``low[i]``, summing to ``total``."""
    if parts == 0:
        if total == 0:
            yield ()
        return
    for first in range(low[0], total - sum(low[1:]) + 1):
        for rest in _compositions(total - first, parts - 1, low[1:]):
            yield (first, *rest)


@functools.cache
def _ordered_trees(leaves: int, joints: int) -> tuple:
    """Every ordered planted tree as a nested tuple ``(j, (children...))``: each edge at least one
    joint, each inner vertex at least two children."""
    return tuple(_ordered(leaves, joints))


def _ordered(leaves: int, joints: int):
    if leaves == 1:
        if joints >= 1:
            yield (joints, ())
        return
    for j in range(1, joints):
        rest = joints - j
        for k in range(2, leaves + 1):
            for split in _compositions(leaves, k, [1] * k):
                # each child tree needs at least as many joints as fingertips (+1 for an inner vertex)
                low = [1 if n == 1 else n + 1 for n in split]
                for js in _compositions(rest, k, low):
                    for kids in product(*(_ordered_trees(n, J) for n, J in zip(split, js, strict=True))):
                        yield (j, kids)


@functools.cache
def _oracle_canonical(t) -> tuple:
    return (t[0], tuple(sorted(_oracle_canonical(c) for c in t[1])))


def _oracle_notation(t) -> str:
    return str(t[0]) if not t[1] else f"{t[0]}-(" + ",".join(_oracle_notation(c) for c in t[1]) + ")"


def _eq2(J: int, b: int) -> Fraction | None:
    """Eq. (2) without constraints, written out again: ``4 J / (6 b - J) + 1`` when finite."""
    return Fraction(4 * J, 6 * b - J) + 1 if 6 * b - J > 0 else None


def _oracle_solvable(tree, M: int) -> bool:
    """Every subgraph listed (bit masks over the edges): the root subgraph of each fingertip set,
    and each set of two or more seen from one of its fingertips (the union of the paths between
    them: symmetric differences of root paths). Solvable: ``m = M`` and no ``m_i`` below it."""
    joints: list[int] = []
    paths: list[int] = []

    def walk(t, path: int) -> None:
        e = len(joints)
        joints.append(t[0])
        path |= 1 << e
        if not t[1]:
            paths.append(path)
        for c in t[1]:
            walk(c, path)

    walk(tree, 0)
    B = len(paths)

    def count(mask: int) -> int:
        return sum(j for e, j in enumerate(joints) if mask >> e & 1)

    if _eq2(sum(joints), B) != M:
        return False
    for F in range(1, 1 << B):
        tips = [i for i in range(B) if F >> i & 1]
        union = 0
        for i in tips:
            union |= paths[i]
        values = [_eq2(count(union), len(tips))]
        if len(tips) >= 2:
            rel = 0
            for g in tips[1:]:
                rel |= paths[tips[0]] ^ paths[g]
            values.append(_eq2(count(rel), len(tips) - 1))
        if any(v is not None and 0 < v < M for v in values):
            return False
    return True


def _oracle(B: int, M: int) -> set[tuple]:
    """Canonical forms (the oracle's) of every solvable wristed tree with ``B`` tips and ``m = M``."""
    found = set()
    for J in range(1, 6 * B):  # 6B - J > 0, or m is no positive rational
        if _eq2(J, B) != M:
            continue
        classes = {_oracle_canonical(t): t for t in _ordered_trees(B, J)}
        found |= {key for key, t in classes.items() if _oracle_solvable(t, M)}
    return found


def test_the_oracles_solvability_is_the_brute_force_of_synth():
    # Two subgraph listings written apart agree (and neither is the dynamic program).
    rng = random.Random(3)
    for B, J in ((3, 6), (4, 8), (3, 9), (4, 12)):
        trees = list({_oracle_canonical(t): t for t in _ordered_trees(B, J)}.values())
        for t in rng.sample(trees, min(25, len(trees))):
            bf = solvability_brute_force(parse(_oracle_notation(t)))
            m = _eq2(J, B)
            assert _oracle_solvable(t, m) == bool(bf["solvable"])


def _key_of(notation: str) -> tuple:
    """The oracle's canonical form of a notation (parsed by the oracle's own little parser)."""
    pos = 0

    def edge():
        nonlocal pos
        start = pos
        while pos < len(notation) and notation[pos].isdigit():
            pos += 1
        j = int(notation[start:pos])
        kids = []
        if pos < len(notation) and notation[pos] == "-":
            pos += 2  # "-("
            kids.append(edge())
            while notation[pos] == ",":
                pos += 1
                kids.append(edge())
            pos += 1  # ")"
        return (j, tuple(sorted(kids)))

    return edge()


@pytest.mark.parametrize("B", [1, 2, 3, 4, 5])
@pytest.mark.parametrize("M", [2, 3, 4, 5])
def test_types_equal_an_independent_enumeration(B, M):
    listing = list_types(B, M)
    notations = [t.topology.notation for t in listing.types]
    assert len(set(notations)) == len(notations), "a topology listed twice"
    mine = {_key_of(n) for n in notations}
    assert len(mine) == len(notations), "two listed notations are the same tree"
    expected = _oracle(B, M)
    assert len(listing.types) == len(expected)
    assert mine == expected


def test_oracle_is_not_empty_where_it_matters():
    # The comparison above is only worth something where trees exist: counts seen here.
    assert [len(_oracle(B, 3)) for B in (1, 2, 3, 4)] == [1, 2, 6, 21]
    assert len(_oracle(5, 2)) == 1 and len(_oracle(3, 4)) == 0


def test_is_solvable_is_the_full_verdict():
    rng = random.Random(5)
    for B, M in ((3, 3), (4, 3), (3, 5), (4, 5)):
        listing = list_types(B, M)
        for t in rng.sample(listing.types, min(8, len(listing.types))):
            sv = solvability(t.topology)
            assert sv.solvable and sv.m == M
    for n in ("2-(2,1-(3,3,3),2)", "0-(2,3,3)", "3-(4,4,5,5,5)", "2-(1-(1,1),1-(1,1))"):
        t = parse(n)
        assert is_solvable(t) == (solvability(t).solvable, solvability(t).m)


# ----------------------------------------------------------------------------- canonical form
def _shuffled(notation: str, rng: random.Random) -> str:
    t = _key_of(notation)

    def shuffle(x):
        kids = [shuffle(c) for c in x[1]]
        rng.shuffle(kids)
        return (x[0], tuple(kids))

    return _oracle_notation(shuffle(t))


def test_canonical_is_one_per_isomorphism_class():
    rng = random.Random(1)
    for n in ("2-(2,1-(3,3,3),2)", "3-(4,4,5,5,5)", "2-(1-(1-(1,1),1),1-(1,1))", "1-(1-(1,2),2-(1,1),3)"):
        c = canonical(n).notation
        for _ in range(10):
            assert canonical(_shuffled(n, rng)).notation == c
        assert _key_of(c) == _key_of(n)  # the same tree
    assert canonical("2-(1,1-(1,1))").notation == "2-(1-(1,1),1)"


def test_covered_types_are_the_binary_hands():
    for B in range(1, 8):
        tops = binary_hands_with(B)
        assert all(families.is_binary_family(t)[0] for t in tops)
        assert len({t.notation for t in tops}) == len(tops)
    # Wedderburn-Etherington numbers: unordered rooted binary trees with B leaves
    assert [len(binary_hands_with(B)) for B in range(1, 9)] == [1, 1, 1, 2, 3, 6, 11, 23]
    for B in range(1, 6):
        listed = [t.topology.notation for t in list_types(B, 3).types if t.covered]
        assert sorted(listed) == sorted(t.notation for t in binary_hands_with(B))


# ----------------------------------------------------------------------------- fingertip orders
def test_fingertip_orders_are_the_distinct_labelled_hands():
    for B in range(2, 6):
        total = 0
        for t in binary_hands_with(B):
            orders = fingertip_orders(t)
            assert orders[0] == tuple(range(B))
            assert len(orders) == order_count(t)
            assert len({labelled_key(t, o) for o in orders}) == len(orders)
            total += len(orders)
        # leaf-labelled rooted binary trees: (2B - 3)!!
        assert total == int(np.prod(np.arange(2 * B - 3, 0, -2)))
    t = parse("2-(1-(1,1),1-(1,1))")
    assert labelled_key(t, (0, 1, 2, 3)) == labelled_key(t, (3, 2, 1, 0))  # the same pairs {1,2}, {3,4}
    assert labelled_key(t, (0, 1, 2, 3)) != labelled_key(t, (0, 2, 1, 3))


def test_fixed_axes_follow_their_fingertips():
    hand4, chain = parse("2-(1-(1,1),1-(1,1))"), parse("2-(1-(1-(1,1),1),1)")
    fixed = {4: "S4", 5: "S5", 6: "S6", 7: "S7"}  # the grippers of fingertips 1-2 and 3-4
    assert map_fixed_axes(fixed, hand4, hand4, (0, 1, 2, 3)) == (fixed, [])
    # fingertips 1-3 and 2-4 paired: no gripper left
    assert map_fixed_axes(fixed, hand4, hand4, (0, 2, 1, 3)) == ({}, [4, 5, 6, 7])
    # the pairs swapped: the same grippers on the other branch
    assert map_fixed_axes(fixed, hand4, hand4, (2, 3, 0, 1)) == ({4: "S6", 5: "S7", 6: "S4", 7: "S5"}, [])
    # the chain hand keeps 1-2 as its deepest split (edges 6, 7); 3 and 4 are no pair there
    assert map_fixed_axes(fixed, hand4, chain, (0, 1, 2, 3)) == ({6: "S4", 7: "S5"}, [6, 7])
    # the wrist is the wrist in every hand
    assert map_fixed_axes({0: "W0", 1: "W1"}, hand4, chain, (3, 1, 0, 2)) == ({0: "W0", 1: "W1"}, [])


# ----------------------------------------------------------------------------- the command
def test_types_command_json_and_text(capsys):
    assert main(["types", "--fingertips", "3", "--positions", "3", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["count"] == 6 and out["joints"] == 6
    covered = [t for t in out["types"] if t["covered"]["exact"]]
    assert [t["notation"] for t in covered] == ["2-(1-(1,1),1)"] and covered[0]["candidates"] == 8
    assert main(["types", "--fingertips", "4", "--positions", "5"]) == 0
    text = capsys.readouterr().out
    assert "168 solvable topologies" in text and "fit:" in text and "2-(1-(1,1),1-(1,1))" in text
    assert main(["types", "--fingertips", "4", "--positions", "4"]) == 0
    assert "not an integer" in capsys.readouterr().out


@pytest.mark.parametrize("argv,message", [
    (["--fingertips", "0", "--positions", "3"], "--fingertips 0"),
    (["--fingertips", "2", "--positions", "46"], "at most 45"),
    (["--fingertips", "2", "--positions", "1"], "--positions 1"),
    (["--fingertips", "6", "--positions", "5"], "18 joints, more than --max-joints 15"),
    (["--fingertips", "3", "--positions", "3", "--max-joints", "40"], "--max-joints 40"),
])
def test_types_bad_input(argv, message, capsys):
    assert main(["types", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
    values = [int(v) for v in argv[1::2]]
    with pytest.raises(InputError):  # the library refuses the same values (TopologyError is one)
        list_types(*values)


# ----------------------------------------------------------------------------- covered means solved
@pytest.mark.numerics
def test_every_covered_type_solves_a_random_task_of_its_own(tmp_path):
    from hands_kernel.candidates import load_candidates
    from synth.task import load_task

    for B in range(1, 6):
        for entry in [t for t in list_types(B, 3).types if t.covered]:
            topo = entry.topology
            task_file, run = tmp_path / f"{topo.notation}.json", tmp_path / f"run-{topo.notation}"
            assert main(["task", "random", topo.notation, "--seed", str(B), "-o", str(task_file)]) == 0
            assert main(["solve", str(task_file), "-o", str(run), "--quiet"]) == 0
            c = load_candidates(run / "candidates.npz")
            truth = json.loads((tmp_path / f"{topo.notation}.truth.json").read_text())
            assert c.count == entry.candidates and np.all(c.status == 0)
            err, est = truth_match(c, np.asarray(truth["axes"]), load_task(task_file).length_scale)
            assert err <= truth_tolerance(topo, est), (topo.notation, err, est)
