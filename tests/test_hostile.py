"""Hostile inputs: every case is one command of the one CLI, run in-process.

Each case asserts the exit status, that the message is one line naming the problem, and that
the file system is unchanged (apart from the files a case declares as its own outputs). The
table holds the data-loss and wrong-pass cases of the reliability review as well as parse,
option and output-location errors.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from binary_hands.cli import main
from hands_kernel import fileio
from hands_kernel.candidates import load_candidates, save_flat
from hands_kernel.errors import InputError
from synth.families import binary_hand
from synth.groundtruth import ground_truth_task

HAND4 = binary_hand(2).notation
ROOT = Path(__file__).resolve().parents[1]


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
    """Every file, folder and link under ``root`` with a digest of its content (folders: 'dir',
    links: their target; a FIFO or device by its kind, never read)."""
    import stat as stat_mod

    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for d in dirnames:
            p = os.path.join(dirpath, d)
            out[os.path.relpath(p, root)] = f"link {os.readlink(p)}" if os.path.islink(p) else "dir"
        for f in filenames:
            p = os.path.join(dirpath, f)
            if os.path.islink(p):
                out[os.path.relpath(p, root)] = f"link {os.readlink(p)}"
            elif not stat_mod.S_ISREG(os.lstat(p).st_mode):
                out[os.path.relpath(p, root)] = "special"
            else:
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
    #: a failed check (status 1) that stops the command before it works: one line on stderr too.
    one_line: bool = False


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


VALIDATE_OUT = ("run/validation.json", "run/validation.npz", "run/.binary-hands-run.json")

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
    Case("embody of a missing run", lambda ws: ["embody", str(ws.root / "none")], 2, r"none"),
    Case("embody --ids unknown", lambda ws: ["embody", str(ws.copy_run()), "--ids", "99999"], 2, r"99999"),
    Case("embody --link-radius 0", lambda ws: ["embody", str(ws.copy_run()), "--link-radius", "0"], 2,
         r"--link-radius 0"),
    Case("embody --reach nan", lambda ws: ["embody", str(ws.copy_run()), "--reach", "nan"], 2, r"--reach nan"),
    Case("embody --search everything", lambda ws: ["embody", str(ws.copy_run()), "--search", "everything"], 2,
         r"--search"),
    Case("embody --work 1e30", lambda ws: ["embody", str(ws.copy_run()), "--work", "1e30"], 2, r"--work"),
    Case("models --ids unknown", lambda ws: ["models", str(ws.copy_run()), "--ids", "99999"], 2, r"99999"),
    # --- cad (issue 28) --------------------------------------------------------------------
    Case("cad of a missing run", lambda ws: ["cad", str(ws.root / "none"), "-o", str(ws.root / "c")], 2, r"none"),
    Case("cad of a run without embodiment.json", lambda ws: (
        (ws.copy_run() / "embodiment.json").unlink(), ["cad", str(ws.root / "run"), "-o", str(ws.root / "c")])[-1], 2,
         r"embodiment\.json: not found; run binary-hands embody"),
    Case("cad --bore 1", lambda ws: ["cad", str(ws.copy_run()), "-o", str(ws.root / "c"), "--bore", "1"], 2,
         r"--bore 1: must be a positive number, .*below 1"),
    Case("cad --bore 1e9mm", lambda ws: ["cad", str(ws.copy_run()), "-o", str(ws.root / "c"), "--bore", "1e9mm"], 2,
         r"--bore 1e9: must be a positive number, at most 1000 mm"),
    Case("cad --bore as wide as a housing", lambda ws: ["cad", str(ws.copy_run()), "-o", str(ws.root / "c"), "--bore",
                                                         "0.999", "--print-tolerance", "5"], 2,
         r"--bore 0\.999: the bore .* is not below joint \d's housing radius"),
    Case("cad --joint-clearance 0", lambda ws: ["cad", str(ws.copy_run()), "-o", str(ws.root / "c"),
                                                 "--joint-clearance", "0"], 2,
         r"--joint-clearance 0: must be a positive"),
    Case("cad --print-tolerance -1", lambda ws: ["cad", str(ws.copy_run()), "-o", str(ws.root / "c"),
                                                  "--print-tolerance", "-1"], 2,
         r"--print-tolerance -1: must be a positive"),
    Case("cad --ids unknown", lambda ws: ["cad", str(ws.copy_run()), "-o", str(ws.root / "c"), "--ids", "99999"], 2,
         r"99999"),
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
    check_case(case, Workspace(tmp_path / "ws", good_task, solved_run), monkeypatch, capsys)


def check_case(case: Case, ws: Workspace, monkeypatch, capsys) -> None:
    """Run ``case`` in ``ws``: its status, one line naming the problem, no traceback, and the
    work directory unchanged but for what the case declares (hashed before and after)."""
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
    if case.status == 2 or case.one_line:
        lines = [line for line in err.splitlines() if line.strip()]
        assert len(lines) == 1, f"expected one line on stderr, got: {err!r}"
        assert lines[0].startswith(("error:", "binary-hands", "FAIL:")), lines[0]
        assert re.search(case.message, lines[0]), f"{case.message!r} not in {lines[0]!r}"
    else:
        assert re.search(case.message, out + err), f"{case.message!r} not in output:\n{out}\n{err}"
    after = snapshot(ws.root)
    allowed = {k for k in set(before) | set(after) if any(k == c or k.startswith(c + os.sep) for c in case.creates)}
    changed = {k for k in set(before) | set(after) if before.get(k) != after.get(k)} - allowed
    assert not changed, f"file system changed: {sorted(changed)}"


# ============================================================================ every command's rules
# The cases of issue 23 ("every command as safe as solve"), by what they break: data lost or
# mixed, a wrong pass, a crash instead of one line, a lenient value. Each runs through the CLI in
# the same harness as the table above (status, one line, no traceback, nothing changed but what
# the case declares).

@pytest.fixture(scope="module")
def full_run(tmp_path_factory, good_task) -> Path:
    """A run with everything: models, physics (sim and scene models), recordings and plots."""
    root = tmp_path_factory.mktemp("full")
    (root / "task.json").write_text(json.dumps(good_task))
    code = main(["run", str(root / "task.json"), "-o", str(root / "run"), "--models-top", "1", "--no-progress"])
    assert code in (0, 1)
    return root / "run"


@pytest.fixture(scope="module")
def big_tasks(tmp_path_factory) -> dict:
    """Task files of binary hands with s = 5 and s = 7 splitting stages (ground truth)."""
    root = tmp_path_factory.mktemp("big")
    out = {}
    for s in (5, 7):
        task, _axes, _angles = ground_truth_task(binary_hand(s).notation, seed=1)
        (root / f"s{s}.json").write_text(json.dumps(task))
        out[s] = root / f"s{s}.json"
    return out


def _full(ws: Workspace, name: str = "full") -> Path:
    dst = ws.root / name
    shutil.copytree(ws.extra["full"], dst, symlinks=True)
    return dst


def _link_models(ws: Workspace) -> list[str]:
    run = ws.copy_run()
    elsewhere = ws.root / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "cand_0.xml").write_text("<mine/>")
    shutil.rmtree(run / "models")
    (run / "models").symlink_to(elsewhere)
    return ["models", str(run)]


def _link_plots(ws: Workspace) -> list[str]:
    run = _full(ws)
    elsewhere = ws.root / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "residuals.png").write_bytes(b"mine")
    shutil.rmtree(run / "plots")
    (run / "plots").symlink_to(elsewhere)
    return ["plot", str(run)]


def _plot_over_mine(ws: Workspace) -> list[str]:
    run = _full(ws)
    mine = ws.root / "mine"
    mine.mkdir()
    (mine / "residuals.png").write_bytes(b"my figure")
    return ["plot", str(run), "-o", str(mine)]


def _urdf_then_force(ws: Workspace) -> list[str]:
    run = ws.copy_run()
    assert main(["models", str(run), "--urdf"]) == 0
    return ["solve", ws.write("task.json", ws.task), "-o", str(run), "--force", "--quiet"]


def _tilted(ws: Workspace, command: str, hand_made: bool) -> list[str]:
    """A run whose candidate 0 has one axis tilted by 1.6e-4 rad (flat layout, models kept)."""
    from synth import lines

    run = ws.copy_run()
    save_flat(run / "candidates.npz", load_candidates(run / "candidates.npz"))
    with np.load(run / "candidates.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    ax = arrays["axes"]
    s = ax[0, 2, :3]
    tilt = np.cross(s, [1.0, 0.0, 0.0] if abs(s[0]) < 0.9 else [0.0, 1.0, 0.0])
    d = s + 1.6e-4 * tilt / np.linalg.norm(tilt)
    ax[0, 2] = lines.from_point_direction(lines.point_on_line(ax[0, 2]), d / np.linalg.norm(d))
    np.savez(run / "candidates.npz", **arrays)
    if hand_made:  # as one's own run: no manifest to vouch for anything, no earlier results
        for name in (".binary-hands-run.json", "validation.json", "validation.npz"):
            (run / name).unlink(missing_ok=True)
        shutil.rmtree(run / "models")
    cid = str(int(arrays["ids"][0]))
    return [command, str(run), "--ids", cid, *(["--axis-angle", "1e-4", "--samples", "50"]
                                              if command == "tolerance" else [])]


def _foreign_recording(ws: Workspace) -> list[str]:
    run = ws.copy_run()  # made with --no-record
    shutil.copy(ws.extra["full"] / "recording.mcap", run / "recording.mcap")
    return ["inspect", str(run)]


def _flip_verdict(ws: Workspace, name: str) -> list[str]:
    run = _full(ws)
    rep = json.loads((run / name).read_text())
    rep["passed"] = not rep["passed"]
    (run / name).write_text(json.dumps(rep))
    return ["plot", str(run)]


def _model_in_place(ws: Workspace, what: str) -> list[str]:
    run = ws.copy_run()
    model = sorted((run / "models").glob("cand_*.xml"))[0]
    if what == "directory":
        model.unlink()
        model.mkdir()
    elif what == "link":
        kept = ws.root / "kept.xml"
        shutil.move(str(model), kept)
        model.symlink_to(kept)
    else:  # the first target site moved by 1.0 along x, the fingerprint left as it was
        text = model.read_text()
        m = re.search(r'(<site name="target1_2"[^>]*pos=")([^" ]+)', text)
        assert m is not None
        model.write_text(text[:m.start(2)] + repr(float(m.group(2)) + 1.0) + text[m.end(2):])
    return ["replay", str(run), "--no-record"]


def _replaced_scene(ws: Workspace) -> list[str]:
    run = _full(ws)
    scene = sorted((run / "models").glob("scene_*.xml"))[0]
    scene.write_text(scene.read_text().replace("<worldbody>", "<worldbody><geom type='sphere' size='1'/>", 1))
    return ["screenshot", str(run), "--model", scene.stem.split("_")[1], "-o", str(ws.root / "shot.png")]


def _damaged_recording(ws: Workspace, suffix: str) -> list[str]:
    loose = ws.root / "loose"  # a recording on its own (no run around it to check it against)
    loose.mkdir()
    data = bytearray((ws.extra["full"] / f"recording{suffix}").read_bytes())
    if suffix == ".mcap":
        data[len(data) // 3] ^= 0xFF
    else:
        data = data[: len(data) // 2]
    (loose / f"recording{suffix}").write_bytes(bytes(data))
    return ["inspect", str(loose / f"recording{suffix}")]


def _tiny_hand(ws: Workspace) -> list[str]:
    t = ws.task_with(lambda t: [p["dq"].__setitem__(slice(4, 8), [x * 1e-6 for x in p["dq"][4:]])
                                for tip in t["fingertips"] for p in tip["poses"]])
    return ["run", ws.write("tiny.json", t), "-o", str(ws.root / "tiny"), "--no-record", "--models-top", "1",
            "--no-progress", "--no-plots"]


def _fifo(ws: Workspace) -> list[str]:
    os.mkfifo(ws.root / "task.json")
    return ["solve", str(ws.root / "task.json"), "-o", str(ws.root / "out")]


def _oversize(ws: Workspace) -> list[str]:
    with open(ws.root / "task.json", "wb") as f:
        f.truncate((64 << 20) + 1)  # sparse: costs nothing to make
    return ["solve", str(ws.root / "task.json"), "-o", str(ws.root / "out")]


def _coincident_m4(ws: Workspace) -> list[str]:
    t = ws.task_with(lambda t: [tip.__setitem__("poses", [tip["poses"][0], *tip["poses"]]) for tip in t["fingertips"]])
    return solve(ws, t)


_RUN_OUT = ("run/.binary-hands-run.json", "run/models")
REPLAY_OUT = VALIDATE_OUT

def _junit_link(ws: Workspace) -> list[str]:
    (ws.root / "mine.xml").write_text("<mine/>")
    (ws.root / "report.xml").symlink_to(ws.root / "mine.xml")
    return ["embody", str(ws.copy_run()), "--junit", str(ws.root / "report.xml")]


def _junit_cases() -> list[Case]:
    """``--junit FILE`` refused before the command works, whatever the command (issue 27)."""
    run = lambda ws: ["run", ws.write("task.json", ws.task), "-o", str(ws.root / "new"), "--no-record",  # noqa: E731
                      "--no-physics", "--no-progress"]
    spec = lambda ws: _sweep_spec(ws, {"tasks": ["tasks/good.json"]})  # noqa: E731
    return [
        Case("run --junit into a folder", lambda ws: [*run(ws), "--junit", str(ws.root)], 2,
             r"--junit .*: is a folder"),
        Case("run --junit into a missing folder", lambda ws: [*run(ws), "--junit", str(ws.root / "ci" / "j.xml")], 2,
             r"folder .*ci does not exist"),
        Case("run --json --junit over a foreign file", lambda ws: (
            ws.write("j.xml", "<mine/>"), [*run(ws), "--json", "--junit", str(ws.root / "j.xml")])[-1], 2,
             r"j\.xml: exists and was not written by binary-hands"),
        Case("physics --junit over a foreign file", lambda ws: (
            ws.write("j.xml", "<mine/>"), ["physics", str(ws.copy_run()), "--junit", str(ws.root / "j.xml")])[-1], 2,
             r"j\.xml: exists and was not written by binary-hands"),
        Case("tolerance --junit into a missing folder", lambda ws: [
            "tolerance", str(ws.copy_run()), "--junit", str(ws.root / "no" / "t.xml")], 2, r"does not exist"),
        Case("embody --junit through a link", _junit_link, 2, r"report\.xml: is a symbolic link|symbolic link"),
        Case("regress --junit into a folder", lambda ws: (
            (ws.root / "ci").mkdir(), ["regress", "--examples", "hand4", "--junit", str(ws.root / "ci")])[-1], 2,
             r"ci: is a folder"),
        Case("sweep --junit under a regular file", lambda ws: [
            *spec(ws), "--junit", ws.write("plain.txt", "x") + "/j.xml"], 2, r"plain\.txt is not a folder"),
        Case("--junit empty", lambda ws: ["embody", str(ws.copy_run()), "--junit", ""], 2, r"--junit"),
        Case("inspect --json --factor of one recording", lambda ws: [
            "inspect", str(ws.root), "--json", "--factor", "2"], 2, r"--factor: only with two recordings"),
    ]


ISSUE_CASES = [
    # --- data lost or mixed ------------------------------------------------------------------
    Case("models through a models/ link", _link_models, 2, r"models: is a symbolic link"),
    Case("plot through a plots/ link", _link_plots, 2, r"plots: is a symbolic link"),
    Case("plot -o over a user's residuals.png", _plot_over_mine, 2,
         r"residuals\.png: exists and was not written by binary-hands"),
    Case("physics --density 1e308", lambda ws: ["physics", str(ws.copy_run()), "--density", "1e308"], 2,
         r"--density 1e308: must be a positive number, at most 100000 kg/m\^3"),
    Case("models --urdf files are in the manifest (solve --force replaces the run)", _urdf_then_force, 0, r"",
         creates=("run",)),
    # --- wrong pass ---------------------------------------------------------------------------
    Case("physics of a tilted candidates.npz", lambda ws: _tilted(ws, "physics", False), 2,
         r"candidates\.npz: changed since binary-hands wrote it"),
    Case("physics of a tilted candidate (a run of one's own)", lambda ws: _tilted(ws, "physics", True), 1,
         r"candidate \d+ misses the task in MuJoCo", one_line=True),
    Case("tolerance of a tilted candidates.npz", lambda ws: _tilted(ws, "tolerance", False), 2,
         r"candidates\.npz: changed since binary-hands wrote it"),
    Case("tolerance of a tilted candidate (a run of one's own)", lambda ws: _tilted(ws, "tolerance", True), 1,
         r"candidate \d+ misses the task in MuJoCo", one_line=True),
    Case("inspect a run holding another run's recording", _foreign_recording, 2,
         r"recording\.mcap: was not written by binary-hands"),
    Case("plot an edited validation.json", lambda ws: _flip_verdict(ws, "validation.json"), 2,
         r"validation\.json: changed since binary-hands wrote it"),
    Case("plot an edited physics.json", lambda ws: _flip_verdict(ws, "physics.json"), 2,
         r"physics\.json: changed since binary-hands wrote it"),
    Case("replay with a directory for a model file", lambda ws: _model_in_place(ws, "directory"), 1,
         r"cand_\d+\.xml: is a directory", creates=VALIDATE_OUT),
    Case("replay with a link for a model file", lambda ws: _model_in_place(ws, "link"), 1,
         r"cand_\d+\.xml: is a symbolic link", creates=VALIDATE_OUT),
    Case("replay with a target site moved by 1", lambda ws: _model_in_place(ws, "target"), 1,
         r"target1_2 is not the task's pose", creates=VALIDATE_OUT),
    Case("screenshot --model of a replaced scene", _replaced_scene, 2, r"scene_\d+\.xml: changed since"),
    # --- a crash, a runaway or a hang instead of one line ---------------------------------------
    Case("s = 7 --top 10", lambda ws: ["solve", str(ws.extra["big"][7]), "-o", str(ws.root / "o"), "--top", "10"],
         2, r"s = 7 \(128 fingertips\) needs [0-9.]+ TiB"),
    Case("--top 100000000000 on s = 5", lambda ws: ["solve", str(ws.extra["big"][5]), "-o", str(ws.root / "o"),
                                                  "--top", "100000000000"], 2, r"--top 100000000000 needs"),
    Case("--workers 100000 on s = 5", lambda ws: ["solve", str(ws.extra["big"][5]), "-o", str(ws.root / "o"),
                                                "--top", "10", "--workers", "100000"], 2,
         r"--workers 100000: must be an integer, at least 1 and at most 256"),
    Case("physics --settle 1e12", lambda ws: ["physics", str(ws.copy_run()), "--settle", "1e12"], 2, r"--settle 1e12"),
    Case("physics --payload 1e308", lambda ws: ["physics", str(ws.copy_run()), "--payload", "1e308"], 2,
         r"--payload 1e308"),
    Case("physics --link-radius 1e300", lambda ws: ["physics", str(ws.copy_run()), "--link-radius", "1e300"], 2,
         r"--link-radius 1e300"),
    Case("physics --duration 1e9", lambda ws: ["physics", str(ws.copy_run()), "--duration", "1e9"], 2,
         r"--duration 1e9"),
    Case("physics of a hand of micrometres", _tiny_hand, 2,
         r"candidate [0-9]+ \([0-9.e-]+ m hand\): a [0-9.]+ s motion sampled every [0-9.e-]+ s needs [0-9.e+]+ "
         r"MuJoCo steps"),
    Case("tolerance --samples 1000000000000", lambda ws: ["tolerance", str(ws.copy_run()), "--samples",
                                                          "1000000000000"], 2,
         r"--samples 1000000000000 needs [0-9.]+ PiB"),
    Case("screenshot --time nan", lambda ws: ["screenshot", str(ws.copy_run()), "-o", "s.png", "--time", "nan"], 2,
         r"--time nan: must be a finite number"),
    Case("screenshot --time 1e300", lambda ws: ["screenshot", str(ws.copy_run()), "-o", "s.png", "--time", "1e300"],
         2, r"--time 1e300: must be a number, at least 0 and at most 1e\+09"),
    Case("screenshot --settle -1", lambda ws: ["screenshot", str(ws.copy_run()), "-o", "s.png", "--settle", "-1"], 2,
         r"--settle -1: must be a positive number"),
    Case("screenshot --settle 1e12", lambda ws: ["screenshot", str(ws.copy_run()), "-o", "s.png", "--settle", "1e12"],
         2, r"--settle 1e12"),
    Case("inspect an MCAP with a flipped byte", lambda ws: _damaged_recording(ws, ".mcap"), 2,
         r"not a readable MCAP file"),
    Case("inspect a truncated .rrd", lambda ws: _damaged_recording(ws, ".rrd"), 2, r"not a readable rerun recording"),
    Case("M = 4 with positions 1 and 2 the same", _coincident_m4, 2, r"positions 1 and 2 coincide"),
    Case("task file that is a FIFO", _fifo, 2, r"task\.json: task file is a FIFO"),
    Case("task file /dev/zero", lambda ws: ["solve", "/dev/zero", "-o", str(ws.root / "out")], 2,
         r"/dev/zero: task file is a character device"),
    Case("task file over 64 MiB", _oversize, 2, r"more than the 67108864 bytes"),
    # --- lenient or unclear --------------------------------------------------------------------
    Case("duplicate key in a task", lambda ws: solve(ws, json.dumps(ws.task)[:-1] + ', "topology": "2"}'), 2,
         r"duplicate key 'topology'"),
    Case("duplicate key in a sweep spec", lambda ws: _sweep_spec(ws, '{"tasks": ["a"], "tasks": ["b"]}'), 2,
         r"duplicate key 'tasks'"),
    Case("fixed_axes key ' 2'", lambda ws: solve(ws, ws.task_with(
        _set(["fixed_axes"], {" 2": [0, 0, 1, 0, 0, 0], "3": [0, 0, 1, 1, 0, 0]}))), 2,
         r"fixed_axes key ' 2' is not a joint index"),
    Case("Arabic-Indic digits in the topology", lambda ws: solve(ws, ws.task_with(
        _set(["topology"], "\u0662-(\u0661,\u0661)"))), 2, r"expected a joint count"),
    Case("replay --motion-top -1", lambda ws: ["replay", str(ws.copy_run()), "--motion-top", "-1"], 2,
         r"--motion-top -1: must be an integer, at least 0"),
    Case("replay --tol-rot -1e-9", lambda ws: ["replay", str(ws.copy_run()), "--tol-rot", "-1e-9"], 2,
         r"--tol-rot -1e-9: must be a positive number"),
    Case("solve -o ''", lambda ws: ["solve", ws.write("task.json", ws.task), "-o", ""], 2,
         r"-o/--output: empty path"),
    Case("export --npz through a link", lambda ws: (
        (ws.root / "mine.npz").write_bytes(b"mine"), (ws.root / "x.npz").symlink_to(ws.root / "mine.npz"),
        ["export", str(ws.copy_run()), "--npz", str(ws.root / "x.npz"), "--force"])[-1], 2,
         r"x\.npz: exists and is a symbolic link"),
    Case("export --npz --force over a user's file", lambda ws: (
        (ws.root / "mine.npz").write_bytes(b"mine"),
        ["export", str(ws.copy_run()), "--npz", str(ws.root / "mine.npz"), "--force"])[-1], 2,
         r"mine\.npz: exists and was not written by binary-hands"),
    Case("paper --write-task over a user's file", lambda ws: (
        ws.write("mine.json", "{}"), ["paper", "--write-task", str(ws.root / "mine.json")])[-1], 2,
         r"mine\.json: exists and was not written by binary-hands"),
    Case("regress an unknown example", lambda ws: ["regress", "--examples", "nope"], 2, r"nope"),
    Case("bench an unknown target", lambda ws: ["bench", "nope"], 2, r"nope"),
    Case("topology in Arabic-Indic digits", lambda ws: ["topology", "\u0662-(\u0661,\u0661)"], 2,
         r"expected a joint count"),
    *_junit_cases(),
]


@pytest.mark.parametrize("case", ISSUE_CASES, ids=[c.name for c in ISSUE_CASES])
def test_issue_case(case: Case, tmp_path, monkeypatch, capsys, good_task, solved_run, full_run, big_tasks):
    ws = Workspace(tmp_path / "ws", good_task, solved_run, {"full": full_run, "big": big_tasks})
    check_case(case, ws, monkeypatch, capsys)


# ============================================================================ one output rule
@dataclass
class Writer:
    """A command that writes: its command line on a copy of the full run ``R`` in ``ws``, and one
    output it writes (``target``); the hashed directory is ``ws.root`` as everywhere."""

    argv: Callable[[Workspace, Path], list[str]]
    target: Callable[[Workspace, Path], Path]


def _model_id(run: Path) -> str:
    return sorted((run / "models").glob("scene_*.xml"))[0].stem.split("_")[1]


WRITERS = {
    "models": Writer(lambda ws, r: ["models", str(r), "--urdf"],
                     lambda ws, r: sorted((r / "models").glob("cand_*.xml"))[0]),
    "physics": Writer(lambda ws, r: ["physics", str(r)], lambda ws, r: r / "physics.json"),
    "tolerance": Writer(lambda ws, r: ["tolerance", str(r), "--samples", "20", "--axis-angle", "1e-4"],
                        lambda ws, r: r / "tolerance.json"),
    "replay": Writer(lambda ws, r: ["replay", str(r), "--no-progress"], lambda ws, r: r / "validation.json"),
    "plot": Writer(lambda ws, r: ["plot", str(r)], lambda ws, r: r / "plots" / "residuals.png"),
    "export": Writer(lambda ws, r: ["export", str(r), "--npz", str(ws.root / "out" / "flat.npz"), "--force"],
                     lambda ws, r: ws.root / "out" / "flat.npz"),
    "screenshot": Writer(lambda ws, r: ["screenshot", str(r), "--model", _model_id(r), "-o",
                                        str(ws.root / "out" / "shot.png")],
                         lambda ws, r: ws.root / "out" / "shot.png"),
    "cad": Writer(lambda ws, r: ["cad", str(r), "-o", str(ws.root / "out")], lambda ws, r: ws.root / "out" / "bom.csv"),
    "paper": Writer(lambda ws, r: ["paper", "--write-task", str(ws.root / "out" / "paper.json")],
                    lambda ws, r: ws.root / "out" / "paper.json"),
    "solve": Writer(lambda ws, r: ["solve", str(r / "task.json"), "-o", str(ws.root / "again"), "--force",
                                   "--quiet"], lambda ws, r: ws.root / "again" / "candidates.json"),
    # --junit FILE (every command's, one writer): here embody's, into a folder of the user's.
    "junit": Writer(lambda ws, r: ["embody", str(r), "--junit", str(ws.root / "out" / "junit.xml")],
                    lambda ws, r: ws.root / "out" / "junit.xml"),
    "run": Writer(lambda ws, r: ["run", str(r / "task.json"), "-o", str(ws.root / "again"), "--force", "--no-record",
                                 "--no-physics", "--no-plots", "--models-top", "1", "--no-progress"],
                  lambda ws, r: ws.root / "again" / "candidates.json"),
}


def _writer_ws(tmp_path, good_task, solved_run, full_run, monkeypatch) -> tuple[Workspace, Path]:
    ws = Workspace(tmp_path / "ws", good_task, solved_run, {"full": full_run})
    ws.root.mkdir()
    (ws.root / "out").mkdir()
    monkeypatch.chdir(ws.root)
    run = _full(ws, "R")
    shutil.copytree(ws.run, ws.root / "again")  # a run of the tool's, replaced by solve/run --force
    # The picture is not what is tested here, and MuJoCo's OpenGL in a process that imported it
    # without EGL cannot render offscreen: a stand-in draws it.
    from validate import render

    monkeypatch.setattr(render, "render_model_png", lambda xml, assets=None, **kw: b"\x89PNG\r\n\x1a\n stand-in")
    return ws, run


def _one_line_error(capsys) -> str:
    out, err = capsys.readouterr()
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in err + out, err
    return lines[0]


@pytest.mark.parametrize("name", sorted(WRITERS))
@pytest.mark.parametrize("hostile", ["link in place", "a file of the user's", "nothing half-written"])
def test_every_writer_keeps_the_output_rule(name, hostile, tmp_path, monkeypatch, capsys, good_task, solved_run,
                                            full_run):
    """Each command that writes, refused where its output is a link or a file it did not write,
    and all or nothing when its commit fails at the last step (the manifest): the work directory
    is then exactly as before."""
    from hands_kernel import fileio, outputs

    ws, run = _writer_ws(tmp_path, good_task, solved_run, full_run, monkeypatch)
    w = WRITERS[name]
    target = w.target(ws, run)
    if hostile == "link in place":
        (ws.root / "mine").write_text("mine")
        target.unlink(missing_ok=True)
        target.symlink_to(ws.root / "mine")
    elif hostile == "a file of the user's":
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(b"a file of the user's, or one edited since the tool wrote it")
    else:
        def fail(*a, **k):
            raise OSError(28, "No space left on device", "manifest")
        monkeypatch.setattr(outputs, "_write_manifest", fail)
        monkeypatch.setattr(fileio, "_write_manifest", fail)
    argv = w.argv(ws, run)
    before = snapshot(ws.root)
    capsys.readouterr()
    assert main(argv) == 2
    line = _one_line_error(capsys)
    expected = {"link in place": ("symbolic link",),
                "a file of the user's": ("not written by binary-hands", "changed since binary-hands wrote it",
                                         "which this tool did not write"),
                "nothing half-written": ("No space left on device",)}[hostile]
    assert any(x in line for x in expected), line
    assert snapshot(ws.root) == before


@pytest.mark.parametrize("name", sorted(WRITERS))
def test_every_writer_records_every_file_it_writes(name, tmp_path, monkeypatch, capsys, good_task, solved_run,
                                                   full_run):
    """After the command, the manifest of the directory it wrote into vouches for every file
    there, by its digest (so a later --force may replace them, and a reader can check them)."""
    from hands_kernel import fileio
    from hands_kernel.outputs import governing_root

    ws, run = _writer_ws(tmp_path, good_task, solved_run, full_run, monkeypatch)
    w = WRITERS[name]
    target = w.target(ws, run)
    target.unlink(missing_ok=True)
    assert main(w.argv(ws, run)) in (0, 1)
    root = governing_root(target.parent)
    assert target.is_file() and fileio.foreign_entry(root) is None, fileio.foreign_entry(root)
    m = json.loads((root / fileio.MANIFEST).read_text())
    rel = target.relative_to(root).as_posix()
    assert m["digests"][rel] == hashlib.sha256(target.read_bytes()).hexdigest()


def test_every_command_has_hostile_cases(tmp_path, monkeypatch, good_task, solved_run, full_run, big_tasks):
    """A command added to the CLI without a hostile case (or a writer entry) fails here."""
    from binary_hands.cli import COMMANDS, build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    assert set(sub.choices) == set(COMMANDS)  # the parser's commands are the list's
    covered = set(WRITERS)
    for n, case in enumerate(CASES + ISSUE_CASES):
        ws = Workspace(tmp_path / f"ws{n}", good_task, solved_run, {"full": full_run, "big": big_tasks})
        ws.root.mkdir()
        monkeypatch.chdir(ws.root)
        covered.add(case.argv(ws)[0])
    assert set(COMMANDS) - covered == set(), f"commands without a hostile case: {sorted(set(COMMANDS) - covered)}"


# ============================================================================ processes and signals
BIN = Path(sys.executable).parent / "binary-hands"


def test_ctrl_c_at_any_moment_is_one_line_and_status_130(tmp_path, good_task):
    """SIGINT while the tool starts (its modules load), while it synthesises and while it writes:
    status 130, one line, no traceback, no run directory. The interpreter's own start (its first
    ~40 ms, before any code of the tool runs) is outside what a program can catch."""
    task = tmp_path / "task.json"
    task.write_text(json.dumps(good_task))
    for n, delay in enumerate((0.12, 0.3, 0.5, 0.7, 0.9, 1.2)):
        out = tmp_path / f"run{n}"
        p = subprocess.Popen([str(BIN), "run", str(task), "-o", str(out), "--no-progress"], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
        time.sleep(delay)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=60)
        if p.returncode == 0 or p.returncode == 1:  # it had finished: nothing to interrupt
            continue
        lines = [line for line in err.splitlines() if line.strip()]
        assert p.returncode == 130 and len(lines) == 1 and lines[0].startswith("interrupted"), (delay, err)
        assert not out.exists() and [q.name for q in tmp_path.iterdir() if q.name.startswith(".")] == []


_FULL_DISK = """
import resource, signal, sys
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails (EFBIG) instead of killing
limit = int(sys.argv[1])
resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
from binary_hands.cli import main
sys.exit(main(sys.argv[2:]))
"""


@pytest.mark.parametrize("limit, where", [(4000, "candidates.npz"), (200_000, "recording.")])
def test_a_full_disk_is_one_line_naming_the_file_and_leaves_nothing(tmp_path, good_task, limit, where):
    """A file system that takes no more (the process's file-size limit stands for a full disk): the
    writer's error, the MCAP and rerun writers' included, is one line naming the final file, status
    2, and no run directory or temporary is left."""
    task = tmp_path / "task.json"
    task.write_text(json.dumps(good_task))
    script = tmp_path / "full.py"
    script.write_text(_FULL_DISK)
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, str(script), str(limit), "run", str(task), "-o", str(out), "--no-progress",
                        "--no-physics", "--no-plots"], capture_output=True, text=True, timeout=120)
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert r.returncode == 2 and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    # The OS error where the writer reports one (the rerun writer's log, the file's size at the
    # limit); foxglove's MCAP writer may stop on its own "a write method failed" first.
    assert lines[0].startswith(f"error: {out}/{where}") and "nothing was written" in lines[0], lines[0]
    assert "File too large" in lines[0] or "write method failed" in lines[0], lines[0]
    assert sorted(q.name for q in tmp_path.iterdir()) == ["full.py", "task.json"]


def test_two_concurrent_force_runs_onto_one_run_exactly_one_wins(tmp_path, monkeypatch, good_task, solved_run):
    """Both started on the same existing run, both finishing together: one replaces it, the other
    writes nothing (it would otherwise replace the winner's result in turn)."""
    import threading

    from hands_kernel import staging

    target = tmp_path / "run"
    shutil.copytree(solved_run, target)
    task = tmp_path / "task.json"
    task.write_text(json.dumps(good_task))
    both_checked = threading.Barrier(2)
    real = staging._check_target
    calls = {"n": 0}

    def check(*a, **k):  # the second check of each writer (at its rename) waits for the other's first
        calls["n"] += 1
        real(*a, **k)
        if calls["n"] <= 2:
            both_checked.wait(timeout=30)
    monkeypatch.setattr(staging, "_check_target", check)
    codes = []

    def solve_once():
        from synth.solve import solve_to_directory

        try:
            solve_to_directory(str(task), target, force=True)
            codes.append(0)
        except Exception as exc:  # the loser's refusal
            codes.append(str(exc))
    threads = [threading.Thread(target=solve_once) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    assert codes.count(0) == 1, codes
    loser = next(c for c in codes if c != 0)
    # Refused at the lock (the winner is renaming) or after it (the directory is the winner's now).
    assert "another run" in loser and "nothing was written" in loser, loser
    assert fileio.foreign_entry(target) is None


def test_a_force_run_never_replaces_a_directory_another_run_replaced_meanwhile(tmp_path, solved_run):
    from hands_kernel import staging

    target = tmp_path / "run"
    shutil.copytree(solved_run, target)
    with pytest.raises(InputError, match="another run replaced this directory meanwhile; nothing was written"):
        with staging.staged_directory(target, force=True) as stage:
            (stage / "mine.txt").write_text("this run's result")
            # Meanwhile another --force run of the tool put its own result in place.
            shutil.rmtree(target)
            shutil.copytree(solved_run, target)
    assert not (target / "mine.txt").exists() and fileio.foreign_entry(target) is None


# ============================================================================ the issue's other defects
def test_example_task_files_state_their_unit_and_are_hand_sized():
    """Without a unit a task is in metres: the paper's 19-unit hand became 19 m. The files give the
    built-in examples' unit (cm), so the hand is tens of centimetres."""
    from synth.task import load_task

    for path in sorted((ROOT / "examples" / "tasks").glob("*.json")):
        raw = json.loads(path.read_text())
        assert raw.get("unit") == "cm", path
        if "as-printed" in path.name:
            continue  # refused as a task (its Table 2 is no rigid displacement)
        task = load_task(path)
        assert 0.05 <= task.length_scale * 1e-2 <= 0.5, path  # metres, by the SI prefix


def test_a_failed_runs_recording_says_failed(full_run):
    """The recording's verdict is the run's, physics included (the physics entries travel along)."""
    from mcap.reader import make_reader

    validation = json.loads((full_run / "validation.json").read_text())["passed"]
    physics = json.loads((full_run / "physics.json").read_text())["passed"]
    with open(full_run / "recording.mcap", "rb") as f:
        meta = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}["binary_hands"]
    assert meta["passed"] == str(bool(validation and physics)).lower()
    assert meta["physics_passed"] == str(bool(physics)).lower()
    assert meta["validation_passed"] == str(bool(validation)).lower()


def test_a_run_whose_physics_fails_records_failed(tmp_path, monkeypatch):
    from validate import physics as physics_mod

    real = physics_mod._check_one

    def failing(*a, **k):  # the design fails a physics check: the run fails, and so must its recording
        c, sim, model = real(*a, **k)
        return physics_mod.CandidatePhysics(c.id, c.built, c.collision, c.actuation, ("tracking",)), sim, model
    monkeypatch.setattr(physics_mod, "_check_one", failing)
    monkeypatch.setattr("hands_kernel.forked.can_fork", lambda: False)  # the stand-in lives in this process
    monkeypatch.setattr("binary_hands.pipeline.can_fork", lambda: False, raising=False)
    out = tmp_path / "run"
    assert main(["run", "--example", "rr", "-o", str(out), "--models-top", "1", "--no-plots", "--no-progress"]) == 1
    from mcap.reader import make_reader

    with open(out / "recording.mcap", "rb") as f:
        meta = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}["binary_hands"]
    assert meta["passed"] == "false" and meta["physics_passed"] == "false"


def test_physics_tol_pos_is_in_task_units(tmp_path, capsys, full_run):
    run = tmp_path / "run"
    shutil.copytree(full_run, run)
    unit = json.loads((run / "task.json").read_text()).get("unit", "m")
    metres = {"m": 1.0, "cm": 1e-2, "mm": 1e-3}[unit]  # by the SI prefixes
    assert main(["physics", str(run), "--tol-pos", "0.25"]) in (0, 1)
    tol = json.loads((run / "physics.json").read_text())["tolerance"]
    assert tol["position"] == pytest.approx(0.25 * metres, rel=1e-15) and tol["position_unit"] == "m"
    capsys.readouterr()
    main(["physics", "--help"])
    assert "in task units" in " ".join(capsys.readouterr().out.split())


def test_help_texts_say_what_is_true(capsys):
    for cmd, wanted, wrong in (("regress", "binary_hands/baselines/", "validate/baselines"),
                               ("run", "from their centroid", "from the origin"),
                               ("replay", "from their centroid", "from the origin")):
        main([cmd, "--help"])
        text = " ".join(capsys.readouterr().out.split())
        assert wanted in text and wrong not in text, cmd


def test_the_streaming_bar_has_no_empty_field():
    from tqdm import tqdm

    from synth.progress import BOUND_FORMAT

    line = tqdm.format_meter(12, None, 1.0, prefix="top-K search", postfix="K-th value 3.2", bar_format=BOUND_FORMAT)
    assert line == "top-K search: 12 pairs evaluated, K-th value 3.2 [00:01]"


def test_the_servos_hold_the_hand_where_their_stiffness_balances_gravity():
    """Each joint's position servo is a spring of stiffness kp (simgen.sim: the actuator's stall
    torque over SERVO_STALL_ERROR). With the set-points at a keyframe and gravity on, the hand settles
    where, joint by joint, kp (q* - q) equals the torque holding that pose at rest, which MuJoCo's
    inverse dynamics gives independently of the servos (statics: 1e-6 relative to the largest torque
    once the motion has died out)."""
    import mujoco

    from drive.catalogue import load_catalogue
    from drive.dynamics import static_torques
    from simgen.sim import SERVO_STALL_ERROR, compile_sim, sim_model
    from synth.solve import solve_task
    from synth.task import load_task

    task = load_task(ROOT / "examples" / "tasks" / "paper-section9.json")
    axes, angles = solve_task(task).candidates.axes_of([0])
    J = task.topology.joint_count
    servo = max(load_catalogue(), key=lambda a: a.stall_torque)
    sim = sim_model(task.topology, axes[0], task.reference_poses, task.poses, angles[0], unit=task.unit,
                    scale=task.length_scale, actuators=[servo] * J)
    model = compile_sim(sim.xml)
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    d = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, d, 0)
    target = d.ctrl.copy()
    for _ in range(int(round(3.0 / model.opt.timestep))):
        mujoco.mj_step(model, d)
    assert np.abs(d.qvel).max() < 1e-9
    kp = servo.stall_torque / SERVO_STALL_ERROR  # the datasheet's figure, not the model's own field
    joint_of = model.actuator_trnid[:, 0]
    q = np.empty(J)
    for a in range(model.nu):  # joint-index order
        q[int(model.joint(int(joint_of[a])).name[1:])] = d.qpos[model.jnt_qposadr[joint_of[a]]]
    spring = np.empty(J)
    for a in range(model.nu):
        k = int(model.joint(int(joint_of[a])).name[1:])
        spring[k] = kp * (target[a] - q[k])
    tau = static_torques(model, q[None])[0]
    assert np.abs(tau).max() > 1e-3  # gravity loads the joints
    np.testing.assert_allclose(spring, tau, rtol=0, atol=1e-6 * np.abs(tau).max())


def test_mujoco_writes_no_log_file_and_its_warnings_are_collected(tmp_path, monkeypatch, capfd):
    """An unstable simulation: MuJoCo's warnings are collected (simgen.engine), nothing printed,
    no MUJOCO_LOG.TXT in the current directory."""
    import mujoco

    from simgen.engine import watched

    monkeypatch.chdir(tmp_path)
    m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><body><joint type="hinge"/><geom size=".1"/></body>'
                                       '</worldbody></mujoco>')
    d = mujoco.MjData(m)
    d.qvel[:] = 1e300
    with watched() as got:
        for _ in range(3):
            mujoco.mj_step(m, d)
    out, err = capfd.readouterr()
    assert got and "unstable" in got[0] and out == err == ""
    assert list(tmp_path.iterdir()) == []


def test_an_unstable_physics_model_is_one_line(tmp_path, capsys, monkeypatch, full_run):
    import mujoco

    from validate import physics as physics_mod

    run = tmp_path / "run"
    shutil.copytree(full_run, run)
    real = physics_mod.actuated_replay

    def unstable(*a, **k):  # MuJoCo warns while the candidate is simulated (a model that blows up)
        m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><body><joint type="hinge"/><geom size=".1"/>'
                                           '</body></worldbody></mujoco>')
        d = mujoco.MjData(m)
        d.qvel[:] = 1e300
        mujoco.mj_step(m, d)
        return real(*a, **k)
    monkeypatch.setattr(physics_mod, "actuated_replay", unstable)
    monkeypatch.chdir(tmp_path)
    before = snapshot(tmp_path)
    assert main(["physics", str(run)]) == 2
    line = _one_line_error(capsys)
    assert "MuJoCo could not simulate it" in line and "unstable" in line, line
    assert snapshot(tmp_path) == before  # no MUJOCO_LOG.TXT, the run as it was
