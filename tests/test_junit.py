"""``--junit FILE`` and ``--json``: the JUnit files are valid against a Jenkins/Ant JUnit schema
(tests/data/junit.xsd), hold one case per candidate and check, name what failed, and leave the
exit status as it was; ``--json`` prints exactly one JSON object on stdout."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from binary_hands.cli import main
from synth.groundtruth import ground_truth_task

etree = pytest.importorskip("lxml.etree")

SCHEMA = Path(__file__).parent / "data" / "junit.xsd"


def _schema():
    return etree.XMLSchema(etree.parse(str(SCHEMA)))


def _valid(path: Path):
    doc = etree.parse(str(path))
    schema = _schema()
    assert schema.validate(doc), schema.error_log
    return doc


def _cases(doc) -> list:
    return doc.getroot().findall("testsuite/testcase")


@pytest.fixture(scope="module")
def judged(tmp_path_factory):
    """A failing run (its servos saturate) written with --junit and --json: (run, junit, status, stdout)."""
    root = tmp_path_factory.mktemp("junit")
    task, _axes, _angles = ground_truth_task("2-(1,1)", seed=3)
    (root / "task.json").write_text(json.dumps(task))
    capture = root / "stdout.txt"
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        status = main(["run", str(root / "task.json"), "-o", str(root / "run"), "--models-top", "1", "--no-progress",
                       "--no-plots", "--no-record", "--junit", str(root / "junit.xml"), "--json"])
    capture.write_text(buf.getvalue())
    return root / "run", root / "junit.xml", status, buf.getvalue()


def test_run_junit_is_valid_and_has_candidates_times_checks(judged):
    run, junit, status, _out = judged
    doc = _valid(junit)
    validation = json.loads((run / "validation.json").read_text())
    physics = json.loads((run / "physics.json").read_text())
    ids = [c["id"] for c in validation["candidates"]]
    checks = ["kinematic", "collision", "actuation", "buildable"]
    cases = _cases(doc)
    assert len(cases) == len(ids) * len(checks)
    assert {c.get("classname").split(".")[-1] for c in cases} == set(checks)
    # The verdicts: the exit status is the run's, failures are the failed checks of physics.json.
    assert status == (0 if validation["passed"] and physics["passed"] else 1)
    failed = {(c.get("name"), c.get("classname").split(".")[-1]) for c in cases if c.find("failure") is not None}
    for p in physics["candidates"]:
        if p["saturated"] or not p["drive"]["drivable"] or "tracking" in p["failures"]:
            assert (f"candidate {p['id']}", "actuation") in failed
        if p["self_collision"] or p["embodiment"]["certified_clearance"] <= 0:
            assert (f"candidate {p['id']}", "collision") in failed
    root = doc.getroot()
    assert int(root.get("tests")) == len(cases)
    assert int(root.get("failures")) == len(failed)
    # Candidates without a model have no physics: skipped, saying why.
    skipped = [c for c in cases if c.find("skipped") is not None]
    assert len(skipped) == (len(ids) - len(physics["candidates"])) * 3
    assert all("has no result for candidate" in c.find("skipped").get("message") for c in skipped)


def test_failure_messages_name_the_joint_frame_and_parts(judged):
    run, junit, _status, _out = judged
    doc = _valid(junit)
    physics = json.loads((run / "physics.json").read_text())
    p = physics["candidates"][0]
    case = {(c.get("name"), c.get("classname").split(".")[-1]): c for c in _cases(doc)}
    act = case[(f"candidate {p['id']}", "actuation")].find("failure")
    assert p["saturated"], "the fixture's servos saturate"
    for j in p["saturated"]:
        assert f"joint j{j}" in act.get("message")
    col = case[(f"candidate {p['id']}", "collision")]
    if p["self_collision"]:
        fc = p["first_contact"]
        msg = col.find("failure").get("message")
        assert f"frame {fc['frame']}" in msg and fc["geoms"][0] in msg and fc["geoms"][1] in msg
    else:
        assert col.find("failure") is None
        assert p["embodiment"]["closest_parts"][0] in col.find("system-out").text


def test_run_json_is_one_object_on_stdout(judged):
    run, _junit, status, out = judged
    obj = json.loads(out)  # the whole of stdout: one JSON object and nothing else
    assert isinstance(obj, dict) and out.strip().count("\n") == 0
    assert obj["passed"] is (status == 0)
    assert Path(obj["run_dir"]) == run


@pytest.fixture()
def copy(judged, tmp_path):
    dst = tmp_path / "run"
    shutil.copytree(judged[0], dst)
    return dst


@pytest.mark.parametrize("command, extra, checks", [
    ("physics", [], ["collision", "actuation"]),
    ("embody", [], ["buildable"]),
    ("tolerance", ["--samples", "20", "--axis-angle", "1e-3", "--budget-pos", "1e-12"], ["tolerance"]),
])
def test_each_command_writes_its_checks(command, extra, checks, copy, tmp_path, capsys):
    status = main([command, str(copy), *extra, "--junit", str(tmp_path / "j.xml")])
    assert status in (0, 1)
    doc = _valid(tmp_path / "j.xml")
    file = {"physics": "physics.json", "embody": "embodiment.json", "tolerance": "tolerance.json"}[command]
    report = json.loads((copy / file).read_text())
    cases = _cases(doc)
    assert len(cases) == len(report["candidates"]) * len(checks)
    failed = [c for c in cases if c.find("failure") is not None]
    assert bool(failed) == (status == 1)
    if command == "tolerance":  # a budget of 1e-12: every candidate beyond it, its fingertip named
        assert failed and all("fingertip" in c.find("failure").get("message") for c in failed)


def test_a_rerun_replaces_its_own_junit_file(copy, tmp_path, capsys):
    out = tmp_path / "j.xml"
    assert main(["embody", str(copy), "--junit", str(out)]) in (0, 1)
    first = out.read_bytes()
    assert main(["embody", str(copy), "--junit", str(out)]) in (0, 1)
    assert out.read_bytes() == first  # the tool's own file; no time in it: the same bytes


def test_regress_junit_has_a_baseline_case_per_example(tmp_path):
    """In a process of its own: stdout is the file descriptor, what any library writes there included."""
    import os
    import subprocess
    import sys

    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    proc = subprocess.run([sys.executable, "-m", "binary_hands", "regress", "--examples", "hand4", "--junit",
                           str(tmp_path / "r.xml"), "--json"], capture_output=True, text=True, env=env, timeout=300)
    status = proc.returncode
    obj = json.loads(proc.stdout)
    assert proc.stdout.count("\n") == 1  # one line: the object, and nothing else
    assert status in (0, 1) and ("match their baselines" in proc.stderr) == (status == 0)
    assert obj["passed"] is (status == 0)
    doc = _valid(tmp_path / "r.xml")
    cases = _cases(doc)
    summary = obj["examples"][0]["summary"]
    assert len(cases) == summary["candidates"]["stored"] + 1
    base = [c for c in cases if c.get("classname") == "hand4.baseline"]
    assert len(base) == 1 and (base[0].find("failure") is None) == (status == 0)


def test_inspect_json(tmp_path, capsys, judged):
    run = tmp_path / "rec"
    task = judged[0] / "task.json"
    assert main(["run", str(task), "-o", str(run), "--models-top", "1", "--no-physics", "--no-plots",
                 "--no-progress", "--record-top", "1"]) in (0, 1)
    capsys.readouterr()
    assert main(["inspect", str(run / "recording.mcap"), "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["format"] == "mcap" and obj["candidates"]
    assert main(["inspect", str(run / "recording.mcap"), str(run / "recording.rrd"), "--json"]) in (0, 1)
    obj = json.loads(capsys.readouterr().out)
    assert set(obj) >= {"ok", "differences", "baseline", "new"}


def test_the_schema_refuses_what_ci_servers_refuse():
    """The schema is a real check: a case without a classname, or a count that is not a number, fails."""
    schema = _schema()
    bad = ['<testsuites><testsuite name="a" tests="1"><testcase name="x"/></testsuite></testsuites>',
           '<testsuites><testsuite name="a" tests="one"><testcase name="x" classname="a.b"/></testsuite></testsuites>',
           '<testsuites><testsuite name="a" tests="1"><testcase name="x" classname="a.b"><failure/><skipped/>'
           '</testcase></testsuite></testsuites>']
    for text in bad:
        assert not schema.validate(etree.fromstring(text)), text
    ok = '<testsuites><testsuite name="a" tests="1"><testcase name="x" classname="a.b"/></testsuite></testsuites>'
    assert schema.validate(etree.fromstring(ok))


def test_junit_text_escapes_what_it_quotes():
    from validate.junit import Case, Suite, junit_xml

    text = junit_xml([Suite('a<&"b', [Case("kinematic", "candidate 0", failure='x < y & "z"\n2nd line')])])
    doc = etree.fromstring(text.encode())
    assert _schema().validate(doc)
    assert doc.find("testsuite/testcase/failure").get("message") == 'x < y & "z"\n2nd line'


def test_sweep_junit_has_one_suite_per_task(tmp_path, capsys):
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps({"families": [{"topology": "2-(1,1)", "count": 2, "seed": 7}],
                                "options": {"top": 2}}))
    status = main(["sweep", str(spec), "-o", str(tmp_path / "sw"), "--workers", "1", "--no-progress", "--no-plots",
                   "--junit", str(tmp_path / "s.xml")])
    assert status in (0, 1)
    doc = _valid(tmp_path / "s.xml")
    rows = [json.loads(line) for line in (tmp_path / "sw" / "sweep.jsonl").read_text().splitlines() if line]
    suites = doc.getroot().findall("testsuite")
    assert len(suites) == len(rows) == 2
    for suite, row in zip(suites, sorted(rows, key=lambda r: r["name"])):
        v = json.loads((tmp_path / "sw" / row["run_dir"] / "validation.json").read_text())
        assert len(suite.findall("testcase")) == len(v["candidates"])  # kinematic only: no physics in a sweep
    assert (int(doc.getroot().get("failures")) == 0) == (status == 0)


def test_a_design_refused_before_the_checks_is_an_error_case(copy, tmp_path, monkeypatch, capsys):
    """Status 1 without a check run (a design that fails what replay checks): the report has one error."""
    from hands_kernel.errors import DesignFailure
    from validate import physics

    def refused(*a, **k):
        raise DesignFailure("candidate 1: its axes are not the stored design's")
    monkeypatch.setattr(physics, "physics_run", refused)
    monkeypatch.setattr("binary_hands.commands.physics.physics_run", refused)
    assert main(["physics", str(copy), "--junit", str(tmp_path / "j.xml")]) == 1
    doc = _valid(tmp_path / "j.xml")
    (case,) = _cases(doc)
    assert case.find("error").get("message") == "candidate 1: its axes are not the stored design's"
    assert doc.getroot().get("errors") == "1"
