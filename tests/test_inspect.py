"""Recorded-playback inspection (issue 16): ``validate.inspect`` and ``python -m validate inspect``.

The recordings are the worked example's own (``python -m validate run --example hand4``), so
the oracles are the run's other files: ``validation.json`` (the verdicts and maxima),
``validation.npz`` (the batch replay's residual table, an independent MuJoCo pass),
``task.json`` (the task hash) and the installed package versions.
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import json
import shutil

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from hands_kernel.errors import InputError
from synth.task import load_task
from validate.__main__ import main
from validate.inspect import (
    NEGLIGIBLE,
    compare,
    format_inspection,
    inspect_recording,
)


def _recorded(run):
    report = json.loads((run / "validation.json").read_text())
    with open(run / "recording.mcap", "rb") as f:
        ids = json.loads({m.name: m.metadata for m in make_reader(f).iter_metadata()}["binary_hands"]["candidate_ids"])
    return report, {c["id"]: c for c in report["candidates"]}, ids


@pytest.mark.parametrize("suffix", ["mcap", "rrd"])
def test_inspect_reproduces_validation_json_from_the_recording_alone(example, suffix, tmp_path):
    report, entries, ids = _recorded(example)
    # Only the recording: copied away from the run's other files.
    alone = tmp_path / f"recording.{suffix}"
    shutil.copy(example / f"recording.{suffix}", alone)
    ins = inspect_recording(alone)
    assert ins.format == suffix
    assert [c.id for c in ins.candidates] == ids == [c["id"] for c in report["candidates"]][:4]
    assert ins.task_hash == load_task(example / "task.json").content_hash
    assert ins.topology == "2-(1-(1,1),1-(1,1))"
    for pkg in ("numpy", "mujoco", "rerun-sdk", "mcap", "foxglove-sdk"):
        assert ins.package_versions[pkg] == importlib.metadata.version(pkg)
    with np.load(example / "validation.npz") as z:
        row = {int(i): k for k, i in enumerate(z["ids"])}
        pos, ori = z["position_error"], z["orientation_error"]
    L = ins.length_scale
    assert L == load_task(example / "task.json").length_scale
    for c in ins.candidates:
        e = entries[c.id]
        assert c.passed is e["passed"] is True
        assert c.max_position_error == e["max_position_error"]  # the file's numbers, exactly
        assert c.max_orientation_error == e["max_orientation_error"]
        # The table (M, b) is the recorded motion's; the batch replay (b, M) agrees to rounding.
        assert c.position_error.shape == (3, 4)
        np.testing.assert_allclose(c.position_error, pos[row[c.id]].T, rtol=0, atol=1e-13 * L)
        np.testing.assert_allclose(c.orientation_error, ori[row[c.id]].T, rtol=0, atol=1e-13)
        assert c.physics is None


def test_mcap_and_rrd_inspections_agree(example):
    a, b = inspect_recording(example / "recording.mcap"), inspect_recording(example / "recording.rrd")
    assert [c.id for c in a.candidates] == [c.id for c in b.candidates]
    for ca, cb in zip(a.candidates, b.candidates):
        np.testing.assert_array_equal(ca.position_error, cb.position_error)
        np.testing.assert_array_equal(ca.orientation_error, cb.orientation_error)
    assert compare(a, b).ok and compare(a, a).ok


def _rewrite(src, dst, edit_message=None, edit_metadata=None):
    """Copy an MCAP file record by record, letting the caller tamper with messages or metadata."""
    with open(src, "rb") as f, open(dst, "wb") as g:
        reader = make_reader(f)
        summary = reader.get_summary()
        w = Writer(g)
        w.start()
        sids = {sid: w.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()}
        cids = {cid: w.register_channel(ch.topic, ch.message_encoding, sids[ch.schema_id], dict(ch.metadata))
                for cid, ch in summary.channels.items()}
        for _, ch, msg in reader.iter_messages(log_time_order=False):
            data = edit_message(ch.topic, msg.data) if edit_message else msg.data
            w.add_message(cids[msg.channel_id], log_time=msg.log_time, data=data, publish_time=msg.publish_time)
        for m in reader.iter_metadata():
            w.add_metadata(m.name, edit_metadata(m.name, dict(m.metadata)) if edit_metadata else dict(m.metadata))
        for a in reader.iter_attachments():
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        w.finish()


def _tamper_residual(value, topic_cand, position=2, tip="f3"):
    def edit(topic, data):
        if topic == f"/{topic_cand}/task_residuals":
            row = json.loads(data)
            if row["task_position"] == position:
                row["position_error"][tip] = value
                return json.dumps(row).encode()
        return data
    return edit


def test_compare_flags_a_tampered_residual(example, tmp_path, capsys):
    base = example / "recording.mcap"
    first = inspect_recording(base).candidates[0].name
    # The messages hold metres (issue 27); inspect reports task units, as validation.json.
    si = float(inspect_recording(base).metadata["unit_factor"])
    bad = tmp_path / "recording.mcap"
    _rewrite(base, bad, edit_message=_tamper_residual(1e-6 * si, first))
    result = compare(inspect_recording(base), inspect_recording(bad))
    assert [(d.candidate, d.field) for d in result.differences] == [(int(first[5:]), "position_error[2][f3]")]
    assert result.differences[0].new == pytest.approx(1e-6, rel=1e-12)
    assert main(["inspect", str(base), str(bad)]) == 1
    out = capsys.readouterr().out
    assert "position_error[2][f3]" in out and "grew beyond 10x" in out
    # --factor: a growth within the factor passes (1e-6 / (1e-12 L) ~ 7e4 < 1e6).
    assert main(["inspect", str(base), str(bad), "--factor", "1e6"]) == 0
    # A copy untouched passes; noise below NEGLIGIBLE never trips the factor.
    same = tmp_path / "same.mcap"
    _rewrite(base, same)
    assert main(["inspect", str(base), str(same)]) == 0
    noise = tmp_path / "noise.mcap"
    _rewrite(base, noise, edit_message=_tamper_residual(0.5 * NEGLIGIBLE * inspect_recording(base).length_scale * si,
                                                                      first))
    assert compare(inspect_recording(base), inspect_recording(noise)).ok


def test_compare_flags_a_changed_verdict_and_physics_verdict(example, tmp_path):
    base = example / "recording.mcap"
    first = inspect_recording(base).candidates[0].name

    def flip(name, meta):
        if name == first:
            v = json.loads(meta["validation"])
            v["passed"] = False
            meta["validation"] = json.dumps(v)
            meta["physics"] = json.dumps({"passed": False, "min_clearance": -0.01, "self_collision": True})
        return meta

    bad = tmp_path / "recording.mcap"
    _rewrite(base, bad, edit_metadata=flip)
    diffs = compare(inspect_recording(base), inspect_recording(bad)).differences
    assert [(d.field, d.baseline, d.new) for d in diffs] == [("passed", True, False), ("physics.passed", None, False)]
    text = format_inspection(inspect_recording(bad))
    assert "passed=False self_collision=True min_clearance=-0.01" in text


def test_inspect_cli_prints_the_tables(example, capsys):
    assert main(["inspect", str(example / "recording.mcap")]) == 0
    out = capsys.readouterr().out
    _, entries, ids = _recorded(example)
    assert f"task hash: {load_task(example / 'task.json').content_hash}" in out
    assert out.count(" f1 ") == 3 * len(ids)  # one row per candidate, task position and fingertip
    for cid in ids:
        assert f"{entries[cid]['max_position_error']:.3e}" in out


def test_inspect_errors_are_one_line(example, tmp_path, capsys):
    cases = [
        ([str(tmp_path / "nope.mcap")], "no such recording"),
        ([str(example / "task.json")], "suffix '.json': expected a .mcap or .rrd recording"),
        ([str(example / "recording.mcap"), "--factor", "3"], "--factor: only with two recordings"),
        ([str(example / "recording.mcap"), str(example / "recording.rrd"), "--factor", "0.5"],
         "--factor 0.5: must be a number, at least 1"),
    ]
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    cases.append(([str(junk)], "not a readable MCAP file"))
    for args, msg in cases:
        assert main(["inspect", *args]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("error: ") and msg in err and "\n" not in err, err
    with pytest.raises(InputError):
        compare(inspect_recording(example), inspect_recording(example), factor=float("nan"))

    # The default factor by its effect: residual growth just under 10x passes, just over fails
    # (the documented default of `inspect` comparisons).
    base = inspect_recording(example / "recording.mcap")
    c = base.candidates[0]
    floor = np.maximum(c.position_error, NEGLIGIBLE * base.length_scale)

    def grown(k):
        cand = dataclasses.replace(c, position_error=k * floor)
        return dataclasses.replace(base, candidates=[cand, *base.candidates[1:]])

    assert compare(base, grown(9.99)).ok
    worse = compare(base, grown(10.01))
    assert not worse.ok and worse.factor == 10.0
    assert {d.message for d in worse.differences} == {"grew beyond 10x"}
