"""Hostile inputs: every case is one command of the one CLI, run in-process.

Each case asserts the exit status, that the message is one line naming the problem, and that
the file system is unchanged (apart from the files a case declares as its own outputs). The
table holds the data-loss and wrong-pass cases of the reliability review as well as parse,
option and output-location errors.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from binary_hands.cli import main
from hands_kernel.candidates import load_candidates, save_flat
from synth.families import binary_hand
from synth.groundtruth import ground_truth_task

HAND4 = binary_hand(2).notation


# ----------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def good_task() -> dict:
    task, _axes, _angles = ground_truth_task("2-(1,1)", seed=3)
    return task


@pytest.fixture(scope="module")
def solved_run(tmp_path_factory, good_task) -> Path:
    """A complete run directory made by the tool itself (task, candidates, models, validation)."""
    root = tmp_path_factory.mktemp("solved")
    (root / "task.json").write_text(json.dumps(good_task))
    code = main(["run", str(root / "task.json"), "-o", str(root / "run"), "--no-record", "--models-top", "2",
                 "--no-progress", "--no-physics"])
    assert code == 0
    return root / "run"


def snapshot(root: Path) -> dict[str, str]:
    """Every file and folder under ``root`` with a digest of its content (folders: 'dir')."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for d in dirnames:
            out[os.path.relpath(os.path.join(dirpath, d), root)] = "dir"
        for f in filenames:
            p = os.path.join(dirpath, f)
            out[os.path.relpath(p, root)] = hashlib.sha256(Path(p).read_bytes()).hexdigest()
    return out


# ----------------------------------------------------------------------------- the table
@dataclass
class Case:
    name: str
    #: builds the command line in ``ws`` (a fresh work directory); may create input files.
    argv: Callable[[Workspace], list[str]]
    status: int
    #: a regular expression the one-line message must match (searched in stderr, else stdout).
    message: str
    #: files or folders (relative to ``ws.root``) the command may create.
    creates: tuple[str, ...] = ()


@dataclass
class Workspace:
    root: Path
    task: dict
    run: Path
    extra: dict = field(default_factory=dict)

    def write(self, name: str, obj) -> str:
        p = self.root / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(obj if isinstance(obj, str) else json.dumps(obj))
        return str(p)

    def task_with(self, edit) -> dict:
        t = json.loads(json.dumps(self.task))
        edit(t)
        return t

    def copy_run(self, name: str = "run") -> Path:
        dst = self.root / name
        shutil.copytree(self.run, dst)
        return dst


def solve(ws: Workspace, task, out: str = "out", *extra) -> list[str]:
    """``solve`` of ``task`` (a dict, or the raw text of the file) written to ``ws/task.json``."""
    path = ws.write("task.json", task)
    return ["solve", path, "-o", str(ws.root / out), "--quiet", *extra]


def _set(path, value):
    def edit(t):
        obj = t
        for k in path[:-1]:
            obj = obj[k]
        obj[path[-1]] = value
    return edit


def _pose(t, i=0, k=1):
    return t["fingertips"][i]["poses"][k]


def _nested(depth: int) -> str:
    return '{"topology": "2-(1,1)", "fingertips": ' + "[" * depth + "]" * depth + "}"


def _npz_with(ws: Workspace, **changes) -> list[str]:
    run = ws.copy_run()
    # synth writes the compact layout (stage tables + indices); the flat layout of the same
    # candidates is a legitimate input too, and its per-candidate arrays are what gets corrupted.
    save_flat(run / "candidates.npz", load_candidates(run / "candidates.npz"))
    with np.load(run / "candidates.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays.update(changes)
    np.savez(run / "candidates.npz", **arrays)
    return ["replay", str(run), "--no-record"]


def _tiny_projected(ws: Workspace) -> list[str]:
    # A hand 1e-5 units in size whose pose 2 of fingertip 1 is moved by 440 times that size in
    # its dual part only: not a rigid displacement relative to the hand's own size.
    t = json.loads(json.dumps(ws.task))
    for tip in t["fingertips"]:
        for p in tip["poses"]:
            p["dq"][4:] = [x * 1e-5 for x in p["dq"][4:]]
    dq = t["fingertips"][0]["poses"][1]["dq"]
    dq[4] += 440 * 1e-5 * 5  # p.p0 no longer 0 at the hand's scale
    return solve(ws, t)


def _force_into(ws: Workspace, setup) -> list[str]:
    target = ws.root / "target"
    target.mkdir()
    setup(target)
    return solve(ws, ws.task, "target", "--force")


def _force_input_dir(ws: Workspace) -> list[str]:
    d = ws.root / "proj"
    d.mkdir()
    path = ws.write("proj/task.json", ws.task)
    return ["solve", path, "-o", str(d), "--force", "--quiet"]


def _force_input_parent(ws: Workspace) -> list[str]:
    path = ws.write("proj/sub/task.json", ws.task)
    return ["solve", path, "-o", str(ws.root / "proj"), "--force", "--quiet"]


def _under_file(ws: Workspace) -> list[str]:
    ws.write("plain.txt", "not a directory")
    return solve(ws, ws.task, "plain.txt/out")


def _swap_model(ws: Workspace) -> list[str]:
    run = ws.copy_run()
    models = sorted((run / "models").glob("cand_*.xml"))
    assert len(models) >= 2
    models[0].write_bytes(models[1].read_bytes())
    return ["replay", str(run), "--no-record"]


def _edit_model(ws: Workspace) -> list[str]:
    run = ws.copy_run()
    model = sorted((run / "models").glob("cand_*.xml"))[0]
    text = model.read_text()
    # Move the first hinge joint's position by a visible amount, fingerprint left as it was.
    m = re.search(r'(<joint name="j0"[^>]*pos=")([^" ]+)', text)
    assert m is not None
    text = text[:m.start(2)] + repr(float(m.group(2)) + 1e-3) + text[m.end(2):]
    model.write_text(text)
    return ["replay", str(run), "--no-record"]


def _sweep_spec(ws: Workspace, spec) -> list[str]:
    ws.write("tasks/good.json", ws.task)
    return ["sweep", ws.write("spec.json", spec), "-o", str(ws.root / "sweep"), "--workers", "1",
            "--no-progress"]


VALIDATE_OUT = ("run/validation.json", "run/validation.npz")

CASES = [
    # --- task files: parsing ------------------------------------------------------------
    Case("missing task file", lambda ws: ["solve", str(ws.root / "nope.json"), "-o", str(ws.root / "o")], 2,
         r"nope\.json: task file not found"),
    Case("not JSON", lambda ws: solve(ws, "{not json"), 2, r"not valid JSON"),
    Case("empty file", lambda ws: solve(ws, ""), 2, r"not valid JSON"),
    Case("top level is a list", lambda ws: solve(ws, []), 2, r"must be a JSON object"),
    Case("missing topology", lambda ws: solve(ws, ws.task_with(lambda t: t.pop("topology"))), 2,
         r"missing field 'topology'"),
    Case("missing fingertips", lambda ws: solve(ws, ws.task_with(lambda t: t.pop("fingertips"))), 2,
         r"missing field 'fingertips'"),
    Case("bad topology notation", lambda ws: solve(ws, ws.task_with(_set(["topology"], "2-(1,,1)"))), 2,
         r"topology.*expected a joint count"),
    Case("topology not covered", lambda ws: solve(ws, ws.task_with(_set(["topology"], "0-(2,3,3)"))), 2,
         r"0-\(2,3,3\)"),
    Case("wrong fingertip count", lambda ws: solve(ws, ws.task_with(_set(["topology"], HAND4))), 2,
         r"4 fingertip\(s\), the task lists 2"),
    Case("two positions", lambda ws: solve(ws, ws.task_with(
        lambda t: [tip.__setitem__("poses", tip["poses"][:2]) for tip in t["fingertips"]])), 2, r"positions?"),
    Case("unequal pose counts", lambda ws: solve(ws, ws.task_with(
        lambda t: t["fingertips"][1]["poses"].append(t["fingertips"][1]["poses"][0]))), 2,
         r"fingertip 2.*has 4 poses, fingertip 1 has 3"),
    Case("pose not an object", lambda ws: solve(ws, ws.task_with(_set(["fingertips", 0, "poses", 1], [1, 2]))), 2,
         r"fingertip 1.*pose 2"),
    Case("dq of 7 numbers", lambda ws: solve(ws, ws.task_with(lambda t: _pose(t)["dq"].pop())), 2,
         r"pose 2\.dq: expected a list of 8 numbers"),
    Case("string in a pose", lambda ws: solve(ws, ws.task_with(lambda t: _pose(t)["dq"].__setitem__(0, "1"))), 2,
         r"pose 2\.dq: expected numbers"),
    Case("bool in a pose", lambda ws: solve(ws, ws.task_with(lambda t: _pose(t)["dq"].__setitem__(0, True))), 2,
         r"pose 2\.dq: expected numbers"),
    Case("NaN in a pose", lambda ws: solve(ws, json.dumps(ws.task).replace(
        str(ws.task["fingertips"][0]["poses"][1]["dq"][0]), "NaN", 1)), 2, r"non-finite"),
    Case("Infinity in a pose", lambda ws: solve(ws, json.dumps(ws.task).replace(
        str(ws.task["fingertips"][0]["poses"][1]["dq"][0]), "-Infinity", 1)), 2, r"non-finite"),
    Case("400-digit integer", lambda ws: solve(ws, json.dumps(ws.task).replace(
        str(ws.task["fingertips"][0]["poses"][1]["dq"][5]), "9" * 400, 1)), 2, r"pose 2\.dq"),
    Case("1e200 entries", lambda ws: solve(ws, ws.task_with(
        lambda t: _pose(t)["dq"].__setitem__(5, 1e200))), 2, r"pose 2\.dq"),
    Case("quaternion not unit", lambda ws: solve(ws, ws.task_with(_set(
        ["fingertips", 0, "poses", 1], {"position": [0, 0, 0], "quaternion": [2, 0, 0, 0]}))), 2,
         r"quaternion: norm 2"),
    Case("not a rigid displacement", lambda ws: solve(ws, ws.task_with(
        lambda t: _pose(t)["dq"].__setitem__(4, _pose(t)["dq"][4] + 3.0))), 2, r"not a rigid displacement"),
    Case("tiny hand moved 440x its size", _tiny_projected, 2, r"not a rigid displacement"),
    Case("unknown top-level key", lambda ws: solve(ws, ws.task_with(_set(["fixed_axis"], {}))), 2,
         r"unknown.*fixed_axis"),
    Case("fixed_axes inside a fingertip", lambda ws: solve(ws, ws.task_with(
        _set(["fingertips", 0, "fixed_axes"], {"1": [0, 0, 1, 0, 0, 0]}))), 2, r"fingertip 1.*fixed_axes"),
    Case("unknown key in a pose", lambda ws: solve(ws, ws.task_with(
        lambda t: _pose(t).__setitem__("weight", 1))), 2, r"pose 2.*weight"),
    Case("unknown unit", lambda ws: solve(ws, ws.task_with(_set(["unit"], "inch"))), 2, r"unit.*inch"),
    Case("name not a string", lambda ws: solve(ws, ws.task_with(_set(["fingertips", 0, "name"], 5))), 2,
         r"fingertip 1.*name"),
    Case("empty pose list", lambda ws: solve(ws, ws.task_with(_set(["fingertips", 0, "poses"], []))), 2,
         r"fingertip 1.*poses"),
    Case("JSON nested 100k deep", lambda ws: solve(ws, _nested(100_000)), 2, r"nested too deeply"),
    Case("fixed_axes key not an index", lambda ws: solve(ws, ws.task_with(
        _set(["fixed_axes"], {"a": [0, 0, 1, 0, 0, 0]}))), 2, r"fixed_axes key 'a'"),
    Case("fixed_axes index out of range", lambda ws: solve(ws, ws.task_with(
        _set(["fixed_axes"], {"9": [0, 0, 1, 0, 0, 0]}))), 2, r"joint index must be 0\.\.3"),
    Case("fixed_axes zero direction", lambda ws: solve(ws, ws.task_with(
        _set(["fixed_axes"], {"2": [0, 0, 0, 0, 0, 0], "3": [0, 0, 1, 0, 0, 0]}))), 2, r"zero direction"),
    Case("fixed_axes not a line", lambda ws: solve(ws, ws.task_with(
        _set(["fixed_axes"], {"2": [0, 0, 1, 0, 0, 5], "3": [0, 0, 1, 0, 0, 0]}))), 2, r"not a Plücker line"),
    Case("one joint of a pair fixed", lambda ws: solve(ws, ws.task_with(
        _set(["fixed_axes"], {"2": [0, 0, 1, 0, 0, 0]}))), 2, r"pair|both"),
    Case("both wrist axes equal", lambda ws: solve(ws, ws.task_with(
        _set(["fixed_axes"], {"0": [0, 0, 1, 1, 0, 0], "1": [0, 0, 1, 1, 0, 0]}))), 2, r"joints? 0.*1|wrist"),
    Case("coincident positions", lambda ws: solve(ws, ws.task_with(
        lambda t: [tip["poses"].__setitem__(2, tip["poses"][1]) for tip in t["fingertips"]])), 2,
         r"no design.*coincide"),
    # --- output locations and data loss ----------------------------------------------------
    Case("existing output without --force", lambda ws: (ws.root / "out").mkdir() or solve(ws, ws.task), 2,
         r"exists"),
    Case("--force over a foreign file", lambda ws: _force_into(ws, lambda d: (d / "notes.txt").write_text("mine")),
         2, r"notes\.txt"),
    Case("--force over a foreign folder", lambda ws: _force_into(ws, lambda d: (d / "cad").mkdir()), 2, r"cad"),
    Case("--force over the task's folder", _force_input_dir, 2, r"task\.json|input"),
    Case("--force over the task's parent", _force_input_parent, 2, r"task\.json|input"),
    Case("-o . --force", lambda ws: ["solve", ws.write("task.json", ws.task), "-o", ".", "--force", "--quiet"], 2,
         r"\."),
    Case("-o under a regular file", _under_file, 2, r"plain\.txt"),
    Case("-o in a read-only file system", lambda ws: solve(ws, ws.task, "/proc/binary-hands-out"), 2,
         r"/proc/binary-hands-out"),
    Case("validate run --force over a foreign file", lambda ws: (
        (ws.root / "vr").mkdir(), (ws.root / "vr" / "keep.csv").write_text("1,2"),
        ["run", ws.write("task.json", ws.task), "-o", str(ws.root / "vr"), "--force", "--no-record"])[-1], 2,
         r"keep\.csv"),
    # --- run directories and candidates ---------------------------------------------------
    Case("replay a missing run", lambda ws: ["replay", str(ws.root / "none")], 2, r"none: run directory not found"),
    Case("replay a directory without candidates", lambda ws: ["replay", str(ws.root)], 2, r"task\.json|candidates"),
    Case("string ids in candidates.npz", lambda ws: _npz_with(ws, ids=np.array(["a", "b"] * 8)[:_n(ws)]), 2,
         r"candidates\.npz.*ids"),
    Case("float ids in candidates.npz", lambda ws: _npz_with(ws, ids=np.arange(_n(ws)) + 0.5), 2,
         r"candidates\.npz.*ids"),
    Case("object array in candidates.npz", lambda ws: _npz_with(
        ws, axes=np.array([object()] * _n(ws), dtype=object)), 2, r"candidates\.npz"),
    Case("axes of the wrong shape", lambda ws: _npz_with(ws, axes=np.zeros((_n(ws), 4, 5))), 2,
         r"candidates\.npz.*axes"),
    Case("candidates.npz not a zip", lambda ws: (
        (ws.copy_run() / "candidates.npz").write_text("junk"), ["replay", str(ws.root / "run")])[-1], 2,
         r"candidates\.npz"),
    Case("--ids not numbers", lambda ws: ["replay", str(ws.copy_run()), "--ids", "a,b"], 2, r"--ids 'a,b'"),
    Case("--ids negative", lambda ws: ["replay", str(ws.copy_run()), "--ids", "-1"], 2, r"--ids"),
    Case("--ids unknown", lambda ws: ["replay", str(ws.copy_run()), "--ids", "99999"], 2, r"99999"),
    Case("--top 0", lambda ws: ["replay", str(ws.copy_run()), "--top", "0"], 2, r"--top 0"),
    Case("--frames 100000000", lambda ws: ["replay", str(ws.copy_run()), "--frames", "100000000"], 2,
         r"--frames 100000000"),
    Case("--frames 0", lambda ws: ["replay", str(ws.copy_run()), "--frames", "0"], 2, r"--frames 0"),
    Case("--tol-pos negative", lambda ws: ["replay", str(ws.copy_run()), "--tol-pos", "-1"], 2, r"--tol-pos"),
    Case("--tol-pos nan", lambda ws: ["replay", str(ws.copy_run()), "--tol-pos", "nan"], 2, r"--tol-pos"),
    Case("models of a missing run", lambda ws: ["models", str(ws.root / "none")], 2, r"none"),
    Case("models --ids unknown", lambda ws: ["models", str(ws.copy_run()), "--ids", "99999"], 2, r"99999"),
    Case("--rank-by unknown", lambda ws: solve(ws, ws.task, "out", "--rank-by", "beauty"), 2, r"beauty"),
    Case("--top -1", lambda ws: solve(ws, ws.task, "out", "--top", "-1"), 2, r"--top -1"),
    Case("unknown example", lambda ws: ["run", "--example", "nope", "-o", str(ws.root / "x")], 2, r"nope"),
    Case("topology bad notation", lambda ws: ["topology", "2-(1,,1)"], 2, r"expected a joint count"),
    # --- sweeps --------------------------------------------------------------------------
    Case("sweep spec not JSON", lambda ws: _sweep_spec(ws, "{"), 2, r"not valid JSON"),
    Case("sweep spec nested 100k deep", lambda ws: _sweep_spec(ws, '{"tasks": ' + "[" * 100000 + "]" * 100000 + "}"),
         2, r"nested too deeply"),
    Case("sweep glob matches nothing", lambda ws: _sweep_spec(ws, {"tasks": ["none/*.json"]}), 2, r"none/\*\.json"),
    Case("sweep family count unbounded", lambda ws: _sweep_spec(
        ws, {"families": [{"topology": "2-(1,1)", "count": 100000000, "seed": 1}]}), 2, r"count"),
    Case("sweep unknown key", lambda ws: _sweep_spec(ws, {"tasks": ["tasks/good.json"], "colour": 1}), 2, r"colour"),
    # --- wrong passes --------------------------------------------------------------------
    Case("model swapped for another candidate's", _swap_model, 1, r"cand_\d+\.xml", creates=VALIDATE_OUT),
    Case("model edited by hand", _edit_model, 1, r"cand_\d+\.xml", creates=VALIDATE_OUT),
]


# ============================================================================================
# task, types and design: writing tasks and choosing the hand (kept in one block)
# ============================================================================================
_CSV_HEAD = "fingertip,position,x,y,z,qw,qx,qy,qz,unit"


def _csv_rows(ws: Workspace) -> list[list[str]]:
    """The good task's poses as CSV rows (2 fingertips, 3 positions, unit cm)."""
    from synth import dq

    t, q = dq.to_position_quaternion(np.asarray([[p["dq"] for p in tip["poses"]] for tip in ws.task["fingertips"]]))
    return [[str(i + 1), str(k + 1), *(repr(float(x)) for x in t[i, k]), *(repr(float(x)) for x in q[i, k]), "cm"]
            for i in range(t.shape[0]) for k in range(t.shape[1])]


def _from_csv(ws: Workspace, rows, head: str = _CSV_HEAD, *extra) -> list[str]:
    text = head + "\n" + "\n".join(",".join(r) for r in rows) + "\n"
    return ["task", "from-csv", ws.write("poses.csv", text), "--topology", "2-(1,1)", "-o", str(ws.root / "t.json"),
            *extra]


def _edit_row(ws: Workspace, n: int, col: int, value: str) -> list[list[str]]:
    rows = _csv_rows(ws)
    rows[n][col] = value
    return rows


def _six_fingertips(ws: Workspace) -> list[str]:
    task, _a, _b = ground_truth_task("2-(1-(1-(1,1),1),1-(1-(1,1),1))", seed=1)
    return ["design", ws.write("six.json", task), "-o", str(ws.root / "d")]


AUTHORING_CASES = [
    Case("task new bad notation", lambda ws: ["task", "new", "2-(1,,1)", "-o", str(ws.root / "t.json")], 2,
         r"expected a joint count"),
    Case("task new unknown unit", lambda ws: ["task", "new", "2-(1,1)", "--unit", "inch", "-o",
                                              str(ws.root / "t.json")], 2, r"--unit 'inch'"),
    Case("task random negative seed", lambda ws: ["task", "random", "2-(1,1)", "--seed", "-1", "-o",
                                                  str(ws.root / "t.json")], 2, r"--seed -1"),
    Case("task random too many pre-designed pairs", lambda ws: [
        "task", "random", "2-(1,1)", "--seed", "1", "--pre-designed", "9", "-o", str(ws.root / "t.json")], 2,
         r"--pre-designed 9.*2 joint pair"),
    Case("task random two positions", lambda ws: ["task", "random", "2-(1,1)", "--seed", "1", "--positions", "2",
                                                  "-o", str(ws.root / "t.json")], 2, r"--positions 2"),
    Case("task random over an existing file", lambda ws: ["task", "random", "2-(1,1)", "--seed", "1", "-o",
                                                          ws.write("t.json", "mine")], 2, r"t\.json: exists"),
    Case("task random --force over a user's file", lambda ws: [
        "task", "random", "2-(1,1)", "--seed", "1", "-o", ws.write("t.json", "mine"), "--force"], 2,
         r"t\.json: exists and was not written by binary-hands"),
    Case("task random --force over a user's truth file", lambda ws: (ws.write("t.truth.json", "mine"), [
        "task", "random", "2-(1,1)", "--seed", "1", "-o", str(ws.root / "t.json"), "--force"])[-1], 2,
         r"t\.truth\.json: exists and was not written"),
    Case("task from-csv missing file", lambda ws: ["task", "from-csv", str(ws.root / "none.csv"), "--topology",
                                                   "2-(1,1)", "-o", str(ws.root / "t.json")], 2,
         r"none\.csv: CSV file not found"),
    Case("csv missing rows", lambda ws: _from_csv(ws, _csv_rows(ws)[:-1]), 2,
         r"poses\.csv: no row for fingertip 2 position 3"),
    Case("csv duplicated pair", lambda ws: _from_csv(ws, _csv_rows(ws) + [_csv_rows(ws)[1]]), 2,
         r"poses\.csv: line 8: fingertip 1 position 2 given twice \(first on line 3\)"),
    Case("csv quaternion not unit", lambda ws: _from_csv(ws, _edit_row(ws, 3, 5, "1.5")), 2,
         r"poses\.csv: line 5: quaternion \(qw, qx, qy, qz\) has norm"),
    Case("csv mixed units", lambda ws: _from_csv(ws, _edit_row(ws, 4, 9, "mm")), 2,
         r"poses\.csv: line 6: unit 'mm' differs from 'cm' on line 2"),
    Case("csv unit column against --unit", lambda ws: _from_csv(ws, _csv_rows(ws), _CSV_HEAD, "--unit", "mm"), 2,
         r"poses\.csv: line 2: unit 'cm', but --unit mm"),
    Case("csv without a unit", lambda ws: _from_csv(ws, [r[:-1] for r in _csv_rows(ws)], _CSV_HEAD[:-5]), 2,
         r"does not say its unit"),
    Case("csv unknown column", lambda ws: _from_csv(ws, [r + ["1"] for r in _csv_rows(ws)], _CSV_HEAD + ",weight"),
         2, r"line 1: unknown column 'weight'"),
    Case("csv both orientations", lambda ws: _from_csv(ws, [r + ["1"] * 9 for r in _csv_rows(ws)], _CSV_HEAD + ","
                                                        + ",".join(f"r{i}{j}" for i in (1, 2, 3) for j in (1, 2, 3))),
         2, r"qw, qx, qy, qz or as r11\.\.r33"),
    Case("csv rotation not orthonormal", lambda ws: _from_csv(
        ws, [r[:5] + ["1", "0", "0", "0", "2", "0", "0", "0", "1", "cm"] for r in _csv_rows(ws)],
        "fingertip,position,x,y,z,r11,r12,r13,r21,r22,r23,r31,r32,r33,unit"), 2,
         r"line 2: r11\.\.r33 is not a rotation matrix"),
    Case("csv reflection", lambda ws: _from_csv(
        ws, [r[:5] + ["-1", "0", "0", "0", "1", "0", "0", "0", "1", "cm"] for r in _csv_rows(ws)],
        "fingertip,position,x,y,z,r11,r12,r13,r21,r22,r23,r31,r32,r33,unit"), 2, r"line 2: .*reflection"),
    Case("csv fingertip beyond the topology", lambda ws: _from_csv(ws, _edit_row(ws, 0, 0, "3")), 2,
         r"line 2: fingertip: '3' is not an integer 1\.\.2"),
    Case("csv header only", lambda ws: _from_csv(ws, []), 2, r"no pose rows"),
    Case("csv -o the CSV itself", lambda ws: ["task", "from-csv", ws.write("p.csv", "x"), "--topology", "2-(1,1)",
                                              "-o", str(ws.root / "p.csv"), "--force"], 2, r"p\.csv"),
    Case("task check invalid task", lambda ws: ["task", "check", ws.write("t.json", "{")], 2, r"not valid JSON"),
    Case("task check a hand this tool does not solve", lambda ws: ["task", "check", ws.write(
        "t.json", {**ws.task, "topology": "1-(1,2)"})], 1, r"NOT SOLVED BY THIS TOOL"),
    Case("task convert unknown unit", lambda ws: ["task", "convert", ws.write("t.json", ws.task), "--unit", "ft",
                                                  "-o", str(ws.root / "o.json")], 2, r"--unit 'ft'"),
    Case("task convert onto its input", lambda ws: ["task", "convert", ws.write("t.json", ws.task), "--unit", "mm",
                                                    "-o", str(ws.root / "t.json"), "--force"], 2, r"is an input"),
    Case("task without a subcommand", lambda ws: ["task"], 2, r"task"),
    Case("types no fingertips", lambda ws: ["types", "--fingertips", "0", "--positions", "3"], 2, r"--fingertips 0"),
    Case("types beyond any tree", lambda ws: ["types", "--fingertips", "3", "--positions", "70"], 2,
         r"--positions 70: no tree with 3 fingertip\(s\) reaches"),
    Case("types max-joints out of range", lambda ws: ["types", "--fingertips", "3", "--positions", "3",
                                                      "--max-joints", "99"], 2, r"--max-joints 99"),
    Case("types needs more joints than allowed", lambda ws: ["types", "--fingertips", "3", "--positions", "3",
                                                             "--max-joints", "5"], 2, r"6 joints, more than"),
    Case("design missing task", lambda ws: ["design", str(ws.root / "none.json"), "-o", str(ws.root / "d")], 2,
         r"none\.json: task file not found"),
    Case("design TASK and --example", lambda ws: ["design", ws.write("t.json", ws.task), "--example", "rr"], 2,
         r"TASK or --example"),
    Case("design uncovered --types", lambda ws: ["design", ws.write("t.json", ws.task), "--types", "1-(1,2)",
                                                 "-o", str(ws.root / "d")], 2, r"does not cover 1-\(1,2\)"),
    Case("design --types of another fingertip count", lambda ws: [
        "design", ws.write("t.json", ws.task), "--types", HAND4, "-o", str(ws.root / "d")], 2,
         r"4 fingertip\(s\), the task 2"),
    Case("design --types with a bad order", lambda ws: [
        "design", ws.write("t.json", ws.task), "--types", "2-(1,1):1,1", "-o", str(ws.root / "d")], 2,
         r"after ':' give the task's fingertips 1\.\.2"),
    Case("design --top 0", lambda ws: ["design", ws.write("t.json", ws.task), "--top", "0", "-o",
                                       str(ws.root / "d")], 2, r"--top 0"),
    Case("design bad --tolerance", lambda ws: ["design", ws.write("t.json", ws.task), "--tolerance", "1,2", "-o",
                                               str(ws.root / "d")], 2, r"--tolerance '1,2'"),
    Case("design --workers 0", lambda ws: ["design", ws.write("t.json", ws.task), "--workers", "0", "-o",
                                           str(ws.root / "d")], 2, r"--workers 0"),
    Case("design existing output", lambda ws: ((ws.root / "d").mkdir(), [
        "design", ws.write("t.json", ws.task), "-o", str(ws.root / "d")])[-1], 2, r"d: .*exists"),
    Case("design too many hand types", _six_fingertips, 2, r"in 945 ways, more than 128; choose with --types"),
    Case("design --types with too many assignments", lambda ws: [
        *_six_fingertips(ws), "--types", "2-(1-(1-(1-(1-(1,1),1),1),1),1)"], 2,
         r"360 fingertip assignments, more than 128; choose one with"),
]
CASES += AUTHORING_CASES


def _n(ws: Workspace) -> int:
    with np.load(ws.run / "candidates.npz", allow_pickle=False) as z:
        return int(z["ids"].shape[0])


def test_table_is_large():
    assert len(CASES) >= 60
    assert len({c.name for c in CASES}) == len(CASES)


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_hostile(case: Case, tmp_path, monkeypatch, capsys, good_task, solved_run):
    ws = Workspace(tmp_path / "ws", good_task, solved_run)
    ws.root.mkdir()
    monkeypatch.chdir(ws.root)
    argv = case.argv(ws)
    before = snapshot(ws.root)
    capsys.readouterr()
    try:
        code = main(argv)
    except SystemExit as exc:  # must not happen: main returns its status
        pytest.fail(f"main raised SystemExit({exc.code})")
    out, err = capsys.readouterr()
    assert code == case.status, f"exit {code}, expected {case.status}\nstdout: {out}\nstderr: {err}"
    assert "Traceback" not in err and "Traceback" not in out
    if case.status == 2:
        lines = [line for line in err.splitlines() if line.strip()]
        assert len(lines) == 1, f"expected one line on stderr, got: {err!r}"
        assert lines[0].startswith(("error:", "binary-hands")), lines[0]
        assert re.search(case.message, lines[0]), f"{case.message!r} not in {lines[0]!r}"
    else:
        assert re.search(case.message, out + err), f"{case.message!r} not in output:\n{out}\n{err}"
    after = snapshot(ws.root)
    allowed = {k for k in after if any(k == c or k.startswith(c + os.sep) for c in case.creates)}
    changed = {k for k in set(before) | set(after) if before.get(k) != after.get(k)} - allowed
    assert not changed, f"file system changed: {sorted(changed)}"
