"""``binary-hands design``: the task under every hand type, ranked by the best design's verdict.

Oracles: ``binary-hands run`` of the same task (its own files, read here directly), the ranking
rule checked on the raw values, pre-designed pairs checked against the candidate count they imply,
and the sequential design against the one on Dask workers.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from binary_hands.cli import main
from binary_hands.design import DESIGN, PLOT, hand_types
from synth import families
from synth.task import load_task, task_from_dict
from synth.topology import parse

HAND4 = "2-(1-(1,1),1-(1,1))"


def run(*argv) -> int:
    return main([str(a) for a in argv])


@pytest.fixture(scope="module")
def paper(tmp_path_factory):
    """``design --example paper`` on the paper's own topology (its three fingertip assignments) and
    ``run --example paper``, each in its own directory."""
    root = tmp_path_factory.mktemp("design")
    assert run("design", "--example", "paper", "--types", HAND4, "-o", root / "d", "--quiet") == 0
    code = run("run", "--example", "paper", "-o", root / "r", "--no-record", "--no-plots")
    verdicts = [json.loads((root / "r" / f).read_text())["passed"] for f in ("validation.json", "physics.json")]
    assert code == (0 if all(verdicts) else 1)
    return root


def test_the_tasks_own_hand_has_the_verdicts_of_run(paper):
    table = json.loads((paper / "d" / DESIGN).read_text())
    own = [r for r in table["types"] if r["own"]]
    assert len(own) == 1 and own[0]["fingertips"] == [1, 2, 3, 4] and own[0]["topology"] == HAND4
    own = own[0]
    val = json.loads((paper / "r" / "validation.json").read_text())
    phys = json.loads((paper / "r" / "physics.json").read_text())
    emb = json.loads((paper / "r" / "embodiment.json").read_text())
    assert own["gates"]["kinematic"] == {"passed": val["counts"]["passed"],
                                        "checked": val["counts"]["passed"] + val["counts"]["failed"]}
    assert own["gates"]["physics"] == {"passed": sum(c["passed"] for c in phys["candidates"]),
                                      "checked": len(phys["candidates"])}
    by_id = {c["id"]: c for c in phys["candidates"]}
    assert sorted(d["id"] for d in own["designs"]) == sorted(by_id)
    for d in own["designs"]:
        c = by_id[d["id"]]
        assert d["physics"] == c["passed"]
        assert d["clearance"] == pytest.approx(c["min_clearance"], rel=1e-9, abs=1e-12)
        # the largest torque a joint needs along the motion (inverse dynamics), the mass with actuators
        assert d["peak_torque"] == pytest.approx(max(j["peak_torque_nm"] for j in c["drive"]["joints"]), rel=1e-9)
        assert d["mass"] == pytest.approx(c["drive"]["hand_mass_kg"], rel=1e-9)
        assert d["buildable"] == next(e["buildable"] for e in emb["candidates"] if e["id"] == d["id"])
    # run's verdict: the best design is the passing one with the largest clearance (gates, then figures)
    passing = [c for c in phys["candidates"] if c["passed"]]
    assert passing and own["best"]["id"] == max(passing, key=lambda c: c["min_clearance"])["id"]
    assert own["rank"] == 1 and table["passed"]


def _key(d):
    """A design's verdict by the documented rule: its gates in order (pass, not checked, fail),
    then more clearance."""
    gate = {True: 0, None: 1, False: 2}
    return (gate[d["kinematic"]], gate[d["physics"]], gate[d["buildable"]], -d["clearance"])


def test_ranking_follows_the_best_designs_verdicts(paper):
    table = json.loads((paper / "d" / DESIGN).read_text())
    rows = table["types"]
    assert [r["rank"] for r in rows] == list(range(1, len(rows) + 1))
    assert (paper / "d" / PLOT).stat().st_size > 1000
    for r in rows:
        best = r["best"]
        # the best design: no checked design of the row has a better (gate, clearance) verdict
        for d in r["designs"]:
            assert _key(d) >= _key(best)
    for a, b in zip(rows, rows[1:], strict=False):
        assert _key(a["best"]) <= _key(b["best"])


def test_pre_designed_pairs_follow_their_fingertips(paper):
    table = json.loads((paper / "d" / DESIGN).read_text())
    for r in table["types"]:
        topo = parse(r["topology"])
        kept = r["pre_designed"]["kept"]
        # the grippers S4-S5 (fingertips 1-2) and S6-S7 (3-4) stay only where those pairs are splits
        assert kept == ([4, 5, 6, 7] if r["fingertips"] in ([1, 2, 3, 4], [3, 4, 1, 2]) else [])
        assert r["candidate_count"] == families.candidate_count(topo, kept)


def test_hand_types_of_a_task(tmp_path):
    src = tmp_path / "t.json"
    assert run("task", "random", HAND4, "--seed", 2, "--pre-designed", 1, "-o", src) == 0
    task = load_task(src)
    kinds = hand_types(task)
    assert len(kinds) == 15 and sum(h.own for h in kinds) == 1
    assert {h.topology.notation for h in kinds} == {HAND4, "2-(1-(1-(1,1),1),1)"}
    for h in kinds:
        t = task_from_dict(h.task, "<hand type>")  # every derived task is a valid task
        assert [f["name"] for f in h.task["fingertips"]] == [f"f{i + 1}" for i in h.order]
        assert t.poses.shape == task.poses.shape
        # pre-designed pair (6, 7) is fingertips 3-4's: kept where 3 and 4 are a split's two branches
        # (the two-leaf splits: the first two leaves in both trees, the last two in the balanced one)
        pair = set(h.order[:2]) == {2, 3} or (h.topology.notation == HAND4 and set(h.order[2:]) == {2, 3})
        assert bool(h.kept) == pair, (h.topology.notation, h.order, h.kept)
    chosen = hand_types(task, [f"{HAND4}:1,3,2,4"])
    assert len(chosen) == 1 and chosen[0].order == (0, 2, 1, 3) and not chosen[0].own


def test_design_on_dask_is_the_design_here(tmp_path, client):
    from binary_hands.design import design

    src = tmp_path / "t.json"
    assert run("task", "random", "2-(1-(1,1),1)", "--seed", 3, "-o", src) == 0
    here = design(src, tmp_path / "here", top=1)
    there = design(src, tmp_path / "there", top=1, client=client)
    assert here.table["types"] == there.table["types"]
    assert len(here.table["types"]) == 3
    assert all(r["gates"]["kinematic"]["passed"] == 8 and r["gates"]["physics"]["checked"] == 1
               for r in here.table["types"])


def test_design_outputs_are_one_atomic_directory(tmp_path, capsys):
    src = tmp_path / "t.json"
    assert run("task", "random", "2-(1,1)", "--seed", 1, "-o", src) == 0
    out = tmp_path / "d"
    assert run("design", src, "-o", out, "--no-physics", "--quiet") == 0
    assert run("design", src, "-o", out, "--no-physics", "--quiet") == 2
    assert "exists" in capsys.readouterr().err
    (out / "notes.txt").write_text("mine")
    assert run("design", src, "-o", out, "--no-physics", "--quiet", "--force") == 2
    assert "notes.txt" in capsys.readouterr().err and (out / "notes.txt").read_text() == "mine"
    (out / "notes.txt").unlink()
    assert run("design", src, "-o", out, "--no-physics", "--quiet", "--force") == 0
    manifest = json.loads((out / ".binary-hands-run.json").read_text())
    assert "types/01/candidates.npz" in manifest["files"] and DESIGN in manifest["files"]


def test_a_hand_type_that_has_no_design_is_a_row_not_a_crash(tmp_path, capsys):
    # The paper's grippers on the wrong fingertips give a planar first split: that hand type (the
    # task's own) is refused, its reason in the table; the other (fingertips 1-4 and 2-3 paired,
    # no gripper kept) still runs, and passes.
    from binary_hands import examples

    raw = examples.get("paper").task()
    raw["fingertips"] = [raw["fingertips"][i] for i in (0, 2, 1, 3)]
    fa = raw["fixed_axes"]
    raw["fixed_axes"] = {"4": fa["4"], "5": fa["6"], "6": fa["5"], "7": fa["7"]}
    src = tmp_path / "p.json"
    src.write_text(json.dumps(raw))
    code = run("design", src, "--types", f"{HAND4}:1,2,3,4", "--types", f"{HAND4}:1,4,2,3", "-o",
               tmp_path / "d", "--no-physics", "--quiet")
    out = capsys.readouterr().out
    assert code == 0 and "refused: " in out and "no design: splitting stage 1" in out
    table = json.loads((tmp_path / "d" / DESIGN).read_text())
    assert [r["error"] is None for r in table["types"]] == [True, False]  # the refused one ranks last
    assert table["types"][1]["own"] and table["types"][0]["fingertips"] == [1, 4, 2, 3]
    assert Path(tmp_path / "d" / table["types"][0]["run_dir"] / "validation.json").is_file()
