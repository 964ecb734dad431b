"""Recordings (issue 7): both files read back with the libraries' own readers.

The traces are synthetic but consistent (forward kinematics of a ground-truth design of the
``s = 2`` binary hand, see :func:`validate.recording.synthetic_trace`), so every value in
the files can be checked against them.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import rerun as rr
from mcap.reader import make_reader
from rerun.chunk import RrdReader

from synth import dq
from synth.errors import InputError
from synth.groundtruth import ground_truth_task
from synth.task import task_from_dict
from validate import recording, recording_mcap
from validate.recording import candidate_name, synthetic_trace, write_recordings

TOPOLOGY = "2-(1-(1,1),1-(1,1))"
FRAMES = 41
IDS = (3, 11)


def assert_close(a, b, rtol=1e-12, atol=1e-12):
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert not np.any(np.isnan(a)) and not np.any(np.isnan(b))
    np.testing.assert_allclose(a, b, rtol=rtol, atol=atol)


@pytest.fixture(scope="module")
def case():
    task_json, axes, angles = ground_truth_task(TOPOLOGY, seed=5)
    task = task_from_dict(task_json, "test")
    traces = [synthetic_trace(task, axes, angles, candidate_id=i, frames=FRAMES, offset=0.02 * n)
              for n, i in enumerate(IDS)]
    traces[1].distance_to_target[7, 2] = np.nan  # a residual the replay could not measure
    return task_json, axes, angles, task, traces


@pytest.fixture(scope="module")
def run(case, tmp_path_factory):
    task_json, _, _, task, traces = case
    run_dir = tmp_path_factory.mktemp("runs") / "demo"
    task_bytes = json.dumps(task_json).encode()
    paths = write_recordings(run_dir, traces, task, metadata={"run": "demo"},
                             attachments={"task.json": task_bytes})
    return run_dir, paths, task_bytes


def test_synthetic_trace_is_consistent(case):
    _, axes, _, task, _ = case
    tr = synthetic_trace(task, axes, case[2], candidate_id=0, frames=FRAMES)
    at = [int(np.flatnonzero(tr.task_frame == m)[0]) for m in range(task.position_count)]
    pos, ang = dq.pose_error(tr.fingertip_poses[at], np.swapaxes(task.poses, 0, 1))
    assert pos.max() < 1e-9 * task.length_scale and ang.max() < 1e-9
    # Each joint's world axis is its reference axis carried by its own body's pose.
    body = tr.body_poses[:, 1:]
    assert_close(tr.joint_axes, dq.transform_line(body, axes[None]), atol=1e-9)
    assert tr.times[0] == 0.0 and np.all(np.diff(tr.times) > 0)


def test_writes_both_files_and_nothing_else(run):
    run_dir, paths, _ = run
    assert paths == [run_dir / "recording.mcap", run_dir / "recording.rrd"]
    assert sorted(p.name for p in run_dir.iterdir()) == ["recording.mcap", "recording.rrd"]


# -- MCAP ----------------------------------------------------------------------------------------


def _read_mcap(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        messages = [(ch.topic, msg.log_time, msg.data) for _, ch, msg in reader.iter_messages()]
        attachments = {a.name: a for a in reader.iter_attachments()}
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    return summary, messages, attachments, metadata


def test_mcap_channels_schemas_and_counts(run, case):
    run_dir, _, _ = run
    task = case[3]
    summary, messages, _, _ = _read_mcap(run_dir / "recording.mcap")
    expected = {
        "tf": ("foxglove.FrameTransforms", "protobuf", FRAMES),
        "tf_static": ("foxglove.FrameTransforms", "protobuf", 1),
        "targets": ("foxglove.PosesInFrame", "protobuf", 1),
        "scene": ("foxglove.SceneUpdate", "protobuf", 1),
        "joint_states": ("foxglove.JointStates", "protobuf", FRAMES),
        "residuals": ("binary_hands.Residual", "json", FRAMES),
        "task_residuals": ("binary_hands.TaskResidual", "json", task.position_count),
    }
    seen = {}
    for cid, ch in summary.channels.items():
        schema = summary.schemas[ch.schema_id]
        seen[ch.topic] = (schema.name, ch.message_encoding, summary.statistics.channel_message_counts[cid])
        if ch.message_encoding == "json":
            assert schema.encoding == "jsonschema"
            js = json.loads(schema.data)
            assert js["title"] == schema.name and js["type"] == "object" and "properties" in js
            for key, prop in js["properties"].items():
                if prop.get("type") == "object":  # per-fingertip values, named for Foxglove's plot paths
                    assert list(prop["properties"]) == list(task.names), key
    want = {f"/{candidate_name(i)}/{t}": v for i in IDS for t, v in expected.items()}
    assert seen == want
    assert summary.statistics.message_count == len(messages) == sum(v[2] for v in want.values())


def test_mcap_attachments_and_metadata(run, case):
    run_dir, _, task_bytes = run
    task, traces = case[3], case[4]
    _, _, attachments, metadata = _read_mcap(run_dir / "recording.mcap")
    assert set(attachments) == {"task.json"} | {f"{candidate_name(i)}.xml" for i in IDS}
    assert attachments["task.json"].data == task_bytes
    assert attachments["task.json"].media_type == "application/json"
    assert attachments["cand_0011.xml"].data == traces[1].mjcf_xml.encode()
    meta = metadata["binary_hands"]
    assert meta["task_hash"] == task.content_hash
    assert json.loads(meta["candidate_ids"]) == list(IDS)
    assert meta["run"] == "demo"
    for pkg in recording.RECORDED_PACKAGES:
        assert meta[f"package_versions.{pkg}"] not in ("", "not installed")
    assert metadata["cand_0003"]["passed"] == "true"
    assert float(metadata["cand_0011"]["max_position_error"]) == pytest.approx(traces[1].position_error.max())


def test_mcap_residuals_are_the_trace_values(run, case):
    run_dir, _, _ = run
    task, traces = case[3], case[4]
    _, messages, _, _ = _read_mcap(run_dir / "recording.mcap")
    for tr in traces:
        rows = [(t, json.loads(d)) for topic, t, d in messages if topic == f"/{candidate_name(tr.candidate_id)}/residuals"]
        schema = recording_mcap.residual_schema(task.names)
        for _, r in rows:  # every message has the schema's required fields and no others
            assert set(schema["required"]) <= set(r) <= set(schema["properties"])
        assert [t for t, _ in rows] == list(np.round(tr.times * 1e9).astype(np.int64))
        got = np.array([[np.nan if r["distance_to_target"][n] is None else r["distance_to_target"][n]
                         for n in task.names] for _, r in rows])
        np.testing.assert_array_equal(got, tr.distance_to_target)  # NaN recorded as null
        assert [r["task_position"] for _, r in rows] == [k + 1 if k >= 0 else 0 for k in tr.task_frame]
        task_rows = [json.loads(d) for topic, _, d in messages
                     if topic == f"/{candidate_name(tr.candidate_id)}/task_residuals"]
        assert_close([[r["position_error"][n] for n in task.names] for r in task_rows], tr.position_error)
        assert_close([[r["orientation_error"][n] for n in task.names] for r in task_rows], tr.orientation_error)


# A protobuf wire-format reader, just enough to check the Foxglove messages' values; field
# numbers are looked up by name in the schema's own FileDescriptorSet, not hard-coded.
def _varint(buf, i):
    out = shift = 0
    while True:
        b = buf[i]
        i += 1
        out |= (b & 0x7F) << shift
        shift += 7
        if b < 0x80:
            return out, i


def _fields(buf) -> dict[int, list]:
    out: dict[int, list] = {}
    i = 0
    while i < len(buf):
        key, i = _varint(buf, i)
        num, wire = key >> 3, key & 7
        if wire == 0:
            val, i = _varint(buf, i)
        elif wire == 1:
            val = np.frombuffer(buf[i:i + 8], "<f8")[0]
            i += 8
        elif wire == 2:
            n, i = _varint(buf, i)
            val = bytes(buf[i:i + n])
            i += n
        elif wire == 5:
            val = np.frombuffer(buf[i:i + 4], "<f4")[0]
            i += 4
        else:
            raise AssertionError(f"unexpected wire type {wire}")
        out.setdefault(num, []).append(val)
    return out


def _field_numbers(schema_data: bytes) -> dict[str, dict[str, int]]:
    """message name -> field name -> number, from a FileDescriptorSet (descriptor.proto numbers)."""
    out = {}
    for file in _fields(schema_data).get(1, []):
        for msg in _fields(file).get(4, []):
            m = _fields(msg)
            out[m[1][0].decode()] = {_fields(f)[1][0].decode(): _fields(f)[3][0] for f in m.get(2, [])}
    return out


def _vec(buf, names, keys):
    f = _fields(buf)
    return [float(f.get(names[k], [0.0])[0]) for k in keys]


def test_mcap_frame_transforms_follow_the_trace(run, case):
    run_dir, _, _ = run
    task, traces = case[3], case[4]
    summary, messages, _, _ = _read_mcap(run_dir / "recording.mcap")
    schema = next(s for s in summary.schemas.values() if s.name == "foxglove.FrameTransforms")
    num = _field_numbers(schema.data)
    ft, q3, qq = num["FrameTransform"], num["Vector3"], num["Quaternion"]
    tr = traces[1]
    name = candidate_name(tr.candidate_id)
    msgs = [d for topic, _, d in messages if topic == f"/{name}/tf"]
    for f in (0, FRAMES // 2, FRAMES - 1):
        world = {}
        parents = {}
        for t in _fields(msgs[f])[num["FrameTransforms"]["transforms"]]:
            g = _fields(t)
            child = g[ft["child_frame_id"]][0].decode()
            parents[child] = g[ft["parent_frame_id"]][0].decode()
            pos = _vec(g[ft["translation"]][0], q3, "xyz")
            w, x, y, z = _vec(g[ft["rotation"]][0], qq, "wxyz")
            world[child] = dq.from_position_quaternion(pos, [w, x, y, z])
        bodies = [f"{name}/body/link{k}" for k in range(len(tr.joint_names))]
        tips = [f"{name}/fingertip/{n}" for n in task.names]
        assert set(world) == set(bodies) | set(tips)
        for k, b in enumerate(bodies):
            assert parents[b] == "world"
            p, a = dq.pose_error(world[b], tr.body_poses[f, k + 1])
            assert p < 1e-9 and a < 1e-9
        for i, t in enumerate(tips):
            # A fingertip frame hangs below its body; composed, it is the trace's world pose.
            composed = dq.mul(world[parents[t]], world[t])
            p, a = dq.pose_error(composed, tr.fingertip_poses[f, i])
            assert p < 1e-9 and a < 1e-9


def test_mcap_scene_has_an_arrow_per_joint_and_the_links(run, case):
    run_dir, _, _ = run
    traces = case[4]
    summary, messages, _, _ = _read_mcap(run_dir / "recording.mcap")
    schema = next(s for s in summary.schemas.values() if s.name == "foxglove.SceneUpdate")
    num = _field_numbers(schema.data)
    se = num["SceneEntity"]
    for tr in traces:
        name = candidate_name(tr.candidate_id)
        (data,) = [d for topic, _, d in messages if topic == f"/{name}/scene"]
        entities = [_fields(e) for e in _fields(data)[num["SceneUpdate"]["entities"]]]
        arrows = sum(len(e.get(se["arrows"], [])) for e in entities)
        lines = [_fields(line) for e in entities for line in e.get(se["lines"], [])]
        points = sum(len(line.get(num["LinePrimitive"]["points"], [])) for line in lines)
        assert arrows == len(tr.joint_names)
        assert points == 2 * len(tr.links)
        assert all(e[se["frame_locked"]] == [1] for e in entities)
        assert {e[se["frame_id"]][0].decode() for e in entities} <= {f"{name}/body/{b}" for b in tr.body_names}


# -- rerun ---------------------------------------------------------------------------------------


def _rerun_cli():
    exe = Path(sys.executable).parent / "rerun"
    return str(exe) if exe.exists() else shutil.which("rerun")


def test_rrd_passes_rerun_verify(run, tmp_path):
    run_dir, _, _ = run
    cli = _rerun_cli()
    assert cli, "the rerun CLI (installed with rerun-sdk) is missing"
    ok = subprocess.run([cli, "rrd", "verify", str(run_dir / "recording.rrd")], capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    # The check can fail: a truncated copy does not verify.
    cut = tmp_path / "cut.rrd"
    data = (run_dir / "recording.rrd").read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    bad = subprocess.run([cli, "rrd", "verify", str(cut)], capture_output=True, text=True)
    assert bad.returncode != 0


def _chunks(path):
    reader = RrdReader(str(path))
    store = reader.store().stream().collect()
    out: dict[str, list] = {}
    for chunk in store.stream():
        out.setdefault(chunk.entity_path, []).append(chunk)
    return reader, out


def _column(chunks, component, static=False):
    for c in chunks:
        rb = c.to_record_batch()
        if c.is_static == static and component in rb.schema.names:
            return rb
    raise AssertionError(f"no {'static ' if static else ''}{component} column")


def test_rrd_entities_and_residual_values(run, case):
    run_dir, _, _ = run
    task, traces = case[3], case[4]
    reader, chunks = _chunks(run_dir / "recording.rrd")
    (entry,) = reader.recordings()
    assert entry.application_id == "binary_hands"
    assert _column(chunks["/"], "ViewCoordinates:xyz", static=True).num_rows == 1
    for tr in traces:
        root = f"/{candidate_name(tr.candidate_id)}"
        expected = {f"{root}/bodies/link{k}" for k in range(len(tr.joint_names))}
        expected |= {f"{root}/bodies/link{k}/joint_axes" for k in range(len(tr.joint_names))}
        expected |= {f"{root}/bodies/{b}/links" for b, _ in tr.links}
        expected |= {f"{root}/fingertips/{n}" for n in task.names}
        expected |= {f"{root}/targets/{n}/{m + 1}" for n in task.names for m in range(task.position_count)}
        expected |= {f"{root}/residuals/{r}" for r in ("distance_to_target", "position_error", "orientation_error")}
        assert expected <= set(chunks), sorted(expected - set(chunks))

        rb = _column(chunks[f"{root}/residuals/distance_to_target"], "Scalars:scalars")
        assert rb.column("frame").to_pylist() == list(range(FRAMES))
        got = np.array(rb.column("Scalars:scalars").to_pylist(), dtype=float)
        np.testing.assert_array_equal(got, tr.distance_to_target)  # float64 kept exactly, NaN a gap
        times = 1e-9 * np.array(rb.column("time").cast(pa.int64()).to_pylist())
        assert_close(times, tr.times, atol=1e-9)
        rb = _column(chunks[f"{root}/residuals/position_error"], "Scalars:scalars")
        np.testing.assert_array_equal(np.array(rb.column("Scalars:scalars").to_pylist()), tr.position_error)

        # Transforms are float32 in rerun: compare at single precision.
        rb = _column(chunks[f"{root}/bodies/link3"], "Transform3D:translation")
        got = np.array([r[0] for r in rb.column("Transform3D:translation").to_pylist()])
        want, wq = dq.to_position_quaternion(tr.body_poses[:, 4])
        assert_close(got, want, rtol=1e-6, atol=1e-5 * task.length_scale)
        xyzw = np.array([r[0] for r in rb.column("Transform3D:quaternion").to_pylist()])
        sign = np.sign(np.sum(xyzw[:, [3, 0, 1, 2]] * wq, axis=-1, keepdims=True))  # q ~ -q
        assert_close(sign * xyzw[:, [3, 0, 1, 2]], wq, atol=1e-6)
        arrows = _column(chunks[f"{root}/bodies/link3/joint_axes"], "Arrows3D:vectors", static=True)
        assert len(arrows.column("Arrows3D:vectors").to_pylist()[0]) == 1


def test_rrd_default_blueprint_has_3d_view_and_residual_plot(run):
    run_dir, _, _ = run
    reader, _ = _chunks(run_dir / "recording.rrd")
    (bp,) = reader.blueprints()
    store = reader.store(store=bp).stream().collect()
    classes = []
    for chunk in store.stream():
        rb = chunk.to_record_batch()
        if "ViewBlueprint:class_identifier" in rb.schema.names:
            classes += rb.column("ViewBlueprint:class_identifier").to_pylist()
    flat = [c[0] if isinstance(c, list) else c for c in classes]
    assert sorted(flat) == ["3D", "TimeSeries"]


# -- atomic writing and bad input ----------------------------------------------------------------


def _interrupt_after(n, exc):
    calls = {"n": 0}

    def hook(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] > n:
            raise exc
        return hook.original(*args, **kwargs)
    return hook


@pytest.mark.parametrize("exc", [KeyboardInterrupt(), RuntimeError("disk on fire")])
def test_interrupted_mcap_leaves_no_partial_file(case, tmp_path, monkeypatch, exc):
    task, traces = case[3], case[4]
    run_dir = tmp_path / "run"
    write_recordings(run_dir, traces[:1], task, metadata={}, attachments={}, rrd=False)
    before = (run_dir / "recording.mcap").read_bytes()
    hook = _interrupt_after(1, exc)
    hook.original = recording_mcap._log_candidate
    monkeypatch.setattr(recording_mcap, "_log_candidate", hook)
    with pytest.raises(type(exc)):
        write_recordings(run_dir, traces, task, metadata={}, attachments={}, rrd=False)
    assert os.listdir(run_dir) == ["recording.mcap"]  # no temporary file left
    assert (run_dir / "recording.mcap").read_bytes() == before  # the earlier recording intact


@pytest.mark.parametrize("exc", [KeyboardInterrupt(), RuntimeError("disk on fire")])
def test_interrupted_rrd_leaves_no_partial_file(case, tmp_path, monkeypatch, exc):
    task, traces = case[3], case[4]
    run_dir = tmp_path / "run"
    hook = _interrupt_after(5, exc)
    hook.original = rr.RecordingStream.send_columns
    monkeypatch.setattr(rr.RecordingStream, "send_columns", hook)
    with pytest.raises(type(exc)):
        write_recordings(run_dir, traces, task, metadata={}, attachments={}, mcap=False)
    assert os.listdir(run_dir) == []


def test_bad_traces_are_one_line_input_errors(case, tmp_path):
    task, traces = case[3], case[4]
    with pytest.raises(InputError, match="no candidate"):
        write_recordings(tmp_path, [], task, metadata={}, attachments={})
    with pytest.raises(InputError, match="duplicate candidate ids"):
        write_recordings(tmp_path, [traces[0], traces[0]], task, metadata={}, attachments={})
    bad = synthetic_trace(task, case[1], case[2], candidate_id=4, frames=5)
    bad.body_poses = bad.body_poses[:, :-1]
    with pytest.raises(InputError, match=r"cand_0004: trace field 'body_poses': shape"):
        write_recordings(tmp_path, [bad], task, metadata={}, attachments={})
    bad = synthetic_trace(task, case[1], case[2], candidate_id=4, frames=5)
    bad.fingertip_poses[2, 1, 3] = np.inf
    with pytest.raises(InputError, match="'fingertip_poses': non-finite value at index \\(2, 1, 3\\)"):
        write_recordings(tmp_path, [bad], task, metadata={}, attachments={})
    bad = synthetic_trace(task, case[1], case[2], candidate_id=4, frames=5)
    bad.joint_bodies[2] = "nowhere"
    with pytest.raises(InputError, match="unknown body 'nowhere'"):
        write_recordings(tmp_path, [bad], task, metadata={}, attachments={})
    bad = synthetic_trace(task, case[1], case[2], candidate_id=4, frames=5)
    bad.times = bad.times[::-1].copy()
    with pytest.raises(InputError, match="'times': decreases at frame 1"):
        write_recordings(tmp_path, [bad], task, metadata={}, attachments={})
    assert not any(tmp_path.iterdir())


def test_bench_prints_json_last(capsys):
    result = recording.bench_recording(["--candidates", "2", "--frames", "11", "--repeat", "1"])
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert json.loads(last) == result
    assert result["candidates"] == 2 and result["mcap_bytes"] > 0 and result["rrd_bytes"] > 0
    assert result["added_s"] >= max(result["total_s"], result["first_call_s"])
    assert result["within_budget"] == (result["added_s"] <= result["budget_s"])


def test_id_width_matches_the_model_file_names(case, tmp_path):
    task, traces = case[3], case[4]
    write_recordings(tmp_path, traces, task, metadata={}, attachments={}, rrd=False, id_width=2)
    summary, _, attachments, metadata = _read_mcap(tmp_path / "recording.mcap")
    assert {ch.topic.split("/")[1] for ch in summary.channels.values()} == {"cand_03", "cand_11"}
    assert {"cand_03.xml", "cand_11.xml"} <= set(attachments) and "cand_03" in metadata
