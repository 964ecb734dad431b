"""Recordings (issues 7 and 16): both files read back with the libraries' own readers.

The traces are synthetic but consistent (forward kinematics of a ground-truth design of the
``s = 2`` binary hand, see :func:`validate.recording.synthetic_trace`), so every value in
the files can be checked against them; the geometry and the body tree are checked against
the MuJoCo model simgen builds for the same design (MuJoCo itself as the oracle).
"""

from __future__ import annotations

import argparse
import ast
import io
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import mujoco
import numpy as np
import pytest
import rerun as rr
from conftest import assert_close
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, ChunkIndex, Message, Schema, Statistics
from mcap.stream_reader import StreamReader, breakup_chunk
from rerun.chunk import RrdReader

from binary_hands.bench.recording import bench_recording
from hands_kernel.errors import InputError
from simgen.model import build_model
from synth import dq
from synth.families import binary_hand
from synth.groundtruth import ground_truth_task
from synth.task import task_from_dict
from validate import recording
from validate.recording import candidate_name, synthetic_trace, write_recordings
from validate.recording import mcap as recording_mcap

TOPOLOGY = binary_hand(2).notation
FRAMES = 41
IDS = (3, 11)
START_NS = 1_765_000_000_123_456_789  # a run in December 2025: not 1970
PHYSICS = {11: {"id": 11, "self_collision": False, "first_contact": None, "min_clearance": 0.0125,
                "holding_torque": [[0.1 * k + m for k in range(8)] for m in range(3)],
                "peak_actuator_force": 2.5, "tracking_error": {"position": [1e-4, 2e-4, 3e-4],
                                                               "orientation": [1e-3, 2e-3, 3e-3]},
                "passed": True}}


@pytest.fixture(scope="module")
def case():
    task_json, axes, angles = ground_truth_task(TOPOLOGY, seed=5)
    task = task_from_dict(task_json, "test")
    traces = [synthetic_trace(task, axes, angles, candidate_id=i, frames=FRAMES, offset=0.02 * n)
              for n, i in enumerate(IDS)]
    traces[1].distance_to_target[7, 2] = np.nan  # a residual the replay could not measure
    # Give the two candidates different clocks, so that merging them in log time is tested.
    traces[1].times = traces[1].times * 1.37 + 0.011
    return task_json, axes, angles, task, traces


@pytest.fixture(scope="module")
def run(case, tmp_path_factory):
    task_json, _, _, task, traces = case
    run_dir = tmp_path_factory.mktemp("runs") / "demo"
    task_bytes = json.dumps(task_json).encode()
    paths = write_recordings(run_dir, traces, task, metadata={"run": "demo"},
                             attachments={"task.json": task_bytes}, physics=PHYSICS, start_ns=START_NS)
    return run_dir, paths, task_bytes


@pytest.fixture(scope="module")
def model(case):
    """The MuJoCo model simgen builds for the design (as ``validate`` replays it)."""
    _, axes, _, task, _ = case
    return build_model(task.topology, axes, task.reference_poses, task.poses, scale=task.length_scale)


def test_synthetic_trace_is_consistent(case, model):
    _, axes, angles, task, _ = case
    tr = synthetic_trace(task, axes, angles, candidate_id=0, frames=FRAMES)
    at = [int(np.flatnonzero(tr.task_frame == m)[0]) for m in range(task.position_count)]
    pos, ang = dq.pose_error(tr.fingertip_poses[at], np.swapaxes(task.poses, 0, 1))
    assert pos.max() < 1e-9 * task.length_scale and ang.max() < 1e-9
    # Each joint's world axis is its reference axis carried by its own body's pose.
    body = tr.body_poses[:, 1:]
    assert_close(tr.joint_axes, dq.transform_line(body, axes[None]), atol=1e-9)
    assert tr.times[0] == 0.0 and np.all(np.diff(tr.times) > 0)
    # Its bodies are the MJCF's: the same names, and MuJoCo's kinematics gives the same poses.
    assert sorted(tr.body_names) == sorted(model.body(i).name for i in range(model.nbody))
    d = mujoco.MjData(model)
    f = FRAMES // 3
    d.qpos[[model.jnt_qposadr[model.joint(n).id] for n in tr.joint_names]] = tr.qpos[f]
    mujoco.mj_kinematics(model, d)
    ids = [model.body(n).id for n in tr.body_names[1:]]
    want = dq.from_position_quaternion(d.xpos[ids], d.xquat[ids])
    p, a = dq.pose_error(tr.body_poses[f, 1:], want)
    assert p.max() < 1e-9 * task.length_scale and a.max() < 1e-9


def test_writes_both_files_and_nothing_else(run):
    run_dir, paths, _ = run
    assert paths == [run_dir / "recording.mcap", run_dir / "recording.rrd"]
    # The two recordings and the manifest that lists them (with their digests), nothing else.
    assert sorted(p.name for p in run_dir.iterdir()) == [".binary-hands-run.json", "recording.mcap", "recording.rrd"]


def test_package_has_no_import_circle():
    """prepare imports no writer; events imports only prepare; each writer only prepare and events."""
    pkg = Path(recording.__file__).parent
    local = {}
    for f in pkg.glob("*.py"):
        tree = ast.parse(f.read_text())
        local[f.stem] = {n.module.split(".")[2] if n.module.count(".") >= 2 else "__init__"
                         for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module
                         and (n.module == "validate.recording" or n.module.startswith("validate.recording."))}
    assert local["prepare"] == set()
    assert local["events"] == {"prepare"}
    assert local["mcap"] == {"prepare", "events"} and local["rerun"] == {"prepare", "events"}
    # Importing the package loads neither SDK (they are imported when a file is written).
    code = "import sys, validate.recording; print('foxglove' in sys.modules, 'rerun' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={**os.environ, "PYTHONPATH": str(pkg.parent.parent)})
    assert out.stdout.split() == ["False", "False"], out.stderr


# -- MCAP ----------------------------------------------------------------------------------------


def _read_mcap(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        messages = [(ch.topic, msg.log_time, msg.data) for _, ch, msg in reader.iter_messages(log_time_order=False)]
        attachments = {a.name: a for a in reader.iter_attachments()}
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    return summary, messages, attachments, metadata


def mcap_doctor(path) -> list[str]:
    """The ordering and consistency checks of ``mcap doctor`` (Go CLI), ported: problems found.

    Checks: CRCs; every message's channel and every channel's schema defined before use, ids
    never redefined differently; message log times non-decreasing through the file and inside
    each chunk's ``[message_start_time, message_end_time]``; the chunk indexes point at chunks
    and agree with them; the statistics record counts what the file holds.
    """
    problems: list[str] = []
    data = Path(path).read_bytes()
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    chunks: list[Chunk] = []
    indexes: list[ChunkIndex] = []
    stats: list[Statistics] = []
    counts: dict[int, int] = {}
    times: list[int] = []
    latest = None

    def record(r, chunk=None):
        nonlocal latest
        if isinstance(r, Schema):
            if r.id in schemas and schemas[r.id] != r:
                problems.append(f"schema {r.id} redefined differently")
            schemas[r.id] = r
        elif isinstance(r, Channel):
            if r.schema_id and r.schema_id not in schemas:
                problems.append(f"channel {r.id} ({r.topic}) uses undefined schema {r.schema_id}")
            if r.id in channels and channels[r.id] != r:
                problems.append(f"channel {r.id} redefined differently")
            channels[r.id] = r
        elif isinstance(r, Message):
            if r.channel_id not in channels:
                problems.append(f"message on undefined channel {r.channel_id}")
            if latest is not None and r.log_time < latest:
                problems.append(f"message log_time {r.log_time} on channel {r.channel_id} is less than "
                                f"the latest log time {latest}")
            latest = r.log_time if latest is None else max(latest, r.log_time)
            if chunk is not None and not chunk.message_start_time <= r.log_time <= chunk.message_end_time:
                problems.append(f"message log_time {r.log_time} outside its chunk's range")
            counts[r.channel_id] = counts.get(r.channel_id, 0) + 1
            times.append(r.log_time)

    for r in StreamReader(io.BytesIO(data), emit_chunks=True, validate_crcs=True).records:
        if isinstance(r, Chunk):
            chunks.append(r)
            for inner in breakup_chunk(r, validate_crc=True):
                record(inner, r)
        elif isinstance(r, ChunkIndex):
            indexes.append(r)
        elif isinstance(r, Statistics):
            stats.append(r)
        else:
            record(r)
    if len(indexes) != len(chunks):
        problems.append(f"{len(indexes)} chunk indexes for {len(chunks)} chunks")
    for ix, ch in zip(indexes, chunks):
        if data[ix.chunk_start_offset] != 0x06:  # the Chunk opcode
            problems.append(f"chunk index points at offset {ix.chunk_start_offset}, not at a chunk")
        if (ix.message_start_time, ix.message_end_time) != (ch.message_start_time, ch.message_end_time):
            problems.append("chunk index times disagree with the chunk")
    if len(stats) != 1:
        problems.append(f"{len(stats)} statistics records")
    else:
        st = stats[0]
        if st.message_count != len(times) or dict(st.channel_message_counts) != counts:
            problems.append("statistics message counts disagree with the messages")
        if times and (st.message_start_time, st.message_end_time) != (min(times), max(times)):
            problems.append("statistics message times disagree with the messages")
        if st.channel_count != len(channels) or st.schema_count != len(schemas):
            problems.append("statistics channel or schema count disagrees")
    return problems


def test_mcap_passes_the_doctor_checks_and_log_times_never_run_back(run):
    run_dir, _, _ = run
    assert mcap_doctor(run_dir / "recording.mcap") == []
    with open(run_dir / "recording.mcap", "rb") as f:
        log_times = [m.log_time for _, _, m in make_reader(f).iter_messages(log_time_order=False)]
    assert len(log_times) > 2 * FRAMES and np.all(np.diff(log_times) >= 0)


def test_the_doctor_check_can_fail(tmp_path):
    """A file written one channel after another, as before issue 16, fails the ported doctor."""
    from mcap.writer import Writer

    path = tmp_path / "bad.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("s", "jsonschema", b"{}")
        for topic in ("/a", "/b"):
            cid = w.register_channel(topic, "json", sid)
            for t in (10, 20, 30):
                w.add_message(cid, log_time=t, data=b"{}", publish_time=t)
        w.finish()
    problems = mcap_doctor(path)
    assert problems and "less than the latest log time 30" in problems[0]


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


def test_mcap_attachments_are_the_task_and_the_models_only(run, case, tmp_path):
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
    assert meta["run"] == "demo" and json.loads(meta["start_ns"]) == START_NS
    for pkg in recording.RECORDED_PACKAGES:
        assert meta[f"package_versions.{pkg}"] not in ("", "not installed")
    assert metadata["cand_0003"]["passed"] == "true"
    assert float(metadata["cand_0011"]["max_position_error"]) == traces[1].position_error.max()
    assert json.loads(metadata["cand_0011"]["physics"]) == json.loads(json.dumps(PHYSICS[11]))
    assert "physics" not in metadata["cand_0003"]
    with pytest.raises(InputError, match=r"attachments \['validation.json'\]: only task.json"):
        write_recordings(tmp_path, traces, task, attachments={"validation.json": b"{}"})
    assert not any(tmp_path.iterdir())


def test_mcap_timestamps_are_the_replays_time(run, case, tmp_path):
    run_dir, _, _ = run
    traces = case[4]
    _, messages, _, _ = _read_mcap(run_dir / "recording.mcap")
    for tr in traces:
        got = [t for topic, t, _ in messages if topic == f"/{candidate_name(tr.candidate_id)}/residuals"]
        assert got == list(START_NS + np.round(tr.times * 1e9).astype(np.int64))
    # Default: the replay's own time from 0, never the wall clock, so the same run is the same
    # file (attachments included), written now or later.
    files = []
    for k in range(2):
        write_recordings(tmp_path / str(k), traces[:1], case[3], rrd=False)
        _, messages, _, _ = _read_mcap(tmp_path / str(k) / "recording.mcap")
        assert min(t for _, t, _ in messages) == 0
        assert [t for topic, t, _ in messages if topic.endswith("/residuals")] == \
            list(np.round(traces[0].times * 1e9).astype(np.int64))
        files.append((tmp_path / str(k) / "recording.mcap").read_bytes())
        time.sleep(0.01)
    assert files[0] == files[1]


def test_mcap_residuals_are_the_trace_values(run, case):
    run_dir, _, _ = run
    task, traces = case[3], case[4]
    _, messages, _, _ = _read_mcap(run_dir / "recording.mcap")
    for tr in traces:
        rows = [json.loads(d) for topic, t, d in messages if topic == f"/{candidate_name(tr.candidate_id)}/residuals"]
        schema = recording_mcap.residual_schema(task.names)
        for r in rows:  # every message has the schema's required fields and no others
            assert set(schema["required"]) <= set(r) <= set(schema["properties"])
        got = np.array([[np.nan if r["distance_to_target"][n] is None else r["distance_to_target"][n]
                         for n in task.names] for r in rows])
        np.testing.assert_array_equal(got, tr.distance_to_target)  # NaN recorded as null
        assert [r["task_position"] for r in rows] == [k + 1 if k >= 0 else 0 for k in tr.task_frame]
        task_rows = [json.loads(d) for topic, _, d in messages
                     if topic == f"/{candidate_name(tr.candidate_id)}/task_residuals"]
        # JSON keeps float64 exactly (shortest repr round-trips).
        np.testing.assert_array_equal([[r["position_error"][n] for n in task.names] for r in task_rows],
                                      tr.position_error)
        np.testing.assert_array_equal([[r["orientation_error"][n] for n in task.names] for r in task_rows],
                                      tr.orientation_error)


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



# Strict decoding against the schema: every field number, wire type and nested message of a
# message must be the one its FileDescriptorSet declares (descriptor.proto's numbers), and the
# bytes must be consumed exactly. A message that does not fit its schema fails.
_WIRE = {1: 1, 2: 5, 3: 0, 4: 0, 5: 0, 6: 1, 7: 5, 8: 0, 9: 2, 11: 2, 12: 2, 13: 0, 14: 0, 15: 5, 16: 1,
         17: 0, 18: 0}  # FieldDescriptorProto.Type -> wire type
_PACKABLE = {0, 1, 5}


def _descriptors(schema_data: bytes) -> dict[str, dict[int, tuple[str, int, int, str]]]:
    """full message name -> field number -> (name, type, label, type_name)."""
    out = {}

    def walk(prefix, msg):
        m = _fields(msg)
        full = f"{prefix}.{m[1][0].decode()}" if prefix else m[1][0].decode()
        fields = {}
        for f in m.get(2, []):
            g = _fields(f)
            fields[g[3][0]] = (g[1][0].decode(), g[5][0], g.get(4, [1])[0], g.get(6, [b""])[0].decode().lstrip("."))
        out[full] = fields
        for nested in m.get(3, []):
            walk(full, nested)

    for file in _fields(schema_data).get(1, []):
        fd = _fields(file)
        pkg = fd.get(2, [b""])[0].decode()
        for msg in fd.get(4, []):
            walk(pkg, msg)
    return out


def _decode_strict(buf: bytes, name: str, desc) -> int:
    """Decode ``buf`` as message ``name``; return the number of fields read (raises on a mismatch)."""
    fields = desc[name]
    i, n = 0, 0
    while i < len(buf):
        key, i = _varint(buf, i)
        num, wire = key >> 3, key & 7
        assert num in fields, f"{name}: field {num} not in the schema"
        fname, ftype, label, tname = fields[num]
        want = _WIRE[ftype]
        packed = wire == 2 and label == 3 and want in _PACKABLE
        assert wire == want or packed, f"{name}.{fname}: wire type {wire}, schema says {want}"
        if wire == 0:
            _, i = _varint(buf, i)
        elif wire == 1:
            i += 8
        elif wire == 5:
            i += 4
        else:
            size, i = _varint(buf, i)
            body = buf[i:i + size]
            assert len(body) == size, f"{name}.{fname}: truncated"
            i += size
            if ftype == 11:
                _decode_strict(body, tname, desc)
            elif ftype == 9:
                body.decode("utf-8")
        n += 1
    assert i == len(buf), f"{name}: trailing bytes"
    return n


def test_every_message_decodes_with_the_foxglove_schemas(run):
    run_dir, _, _ = run
    with open(run_dir / "recording.mcap", "rb") as f:
        reader = make_reader(f)
        count = 0
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if channel.message_encoding == "protobuf":
                assert schema.encoding == "protobuf" and schema.name.startswith("foxglove.")
                assert _decode_strict(message.data, schema.name, _descriptors(schema.data)) > 0
                count += 1
            else:
                json.loads(message.data)
    assert count > 2 * FRAMES
    # The check can fail: a Pose read as a FrameTransforms does not fit.
    summary = _read_mcap(run_dir / "recording.mcap")[0]
    schema = next(s for s in summary.schemas.values() if s.name == "foxglove.FrameTransforms")
    with pytest.raises(AssertionError):
        _decode_strict(b"\x08\x07", "foxglove.FrameTransforms", _descriptors(schema.data))


def _tf_message(messages, num, name, f):
    ft, q3, qq = num["FrameTransform"], num["Vector3"], num["Quaternion"]
    msgs = [d for topic, _, d in messages if topic == f"/{name}/tf"]
    local, parents = {}, {}
    for t in _fields(msgs[f])[num["FrameTransforms"]["transforms"]]:
        g = _fields(t)
        child = g[ft["child_frame_id"]][0].decode()
        parents[child] = g[ft["parent_frame_id"]][0].decode()
        pos = _vec(g[ft["translation"]][0], q3, "xyz")
        w, x, y, z = _vec(g[ft["rotation"]][0], qq, "wxyz")
        local[child] = dq.from_position_quaternion(pos, [w, x, y, z])
    return local, parents


def test_mcap_tf_tree_mirrors_the_model_body_tree(run, case, model):
    run_dir, _, _ = run
    task, traces = case[3], case[4]
    summary, messages, _, _ = _read_mcap(run_dir / "recording.mcap")
    schema = next(s for s in summary.schemas.values() if s.name == "foxglove.FrameTransforms")
    num = _field_numbers(schema.data)
    # MuJoCo's body tree: frame cand_<id>/<body> hangs from cand_<id>/<parent body> (world shared).
    mj_parent = {model.body(i).name: model.body(int(model.body_parentid[i])).name for i in range(1, model.nbody)}
    for tr in traces:
        name = candidate_name(tr.candidate_id)
        def frame(b, name=name):
            return "world" if b == "world" else f"{name}/{b}"

        for f in (0, FRAMES // 2, FRAMES - 1):
            local, parents = _tf_message(messages, num, name, f)
            bodies = {frame(b): frame(p) for b, p in mj_parent.items()}
            tips = {f"{name}/fingertip/{n}" for n in task.names}
            assert set(local) == set(bodies) | tips
            assert {c: parents[c] for c in bodies} == bodies
            # Composing the chain from world reproduces every world pose of the trace.
            world = {"world": dq.IDENTITY}

            def pose(c, world=world, parents=parents, local=local):
                if c not in world:
                    world[c] = dq.mul(pose(parents[c]), local[c])
                return world[c]

            for k, b in enumerate(tr.body_names[1:]):
                p, a = dq.pose_error(pose(frame(b)), tr.body_poses[f, k + 1])
                assert p < 1e-9 and a < 1e-9
            for i, n in enumerate(task.names):
                p, a = dq.pose_error(pose(f"{name}/fingertip/{n}"), tr.fingertip_poses[f, i])
                assert p < 1e-9 and a < 1e-9


def test_mcap_scene_is_the_mjcf_geometry(run, case, model):
    """Every MJCF geom (fingertip frame capsules aside) is in the scene, where MuJoCo has it."""
    run_dir, _, _ = run
    traces = case[4]
    summary, messages, _, _ = _read_mcap(run_dir / "recording.mcap")
    schema = next(s for s in summary.schemas.values() if s.name == "foxglove.SceneUpdate")
    num = _field_numbers(schema.data)
    se, cyl, sph, pose, v3 = (num[k] for k in ("SceneEntity", "CylinderPrimitive", "SpherePrimitive", "Pose",
                                               "Vector3"))
    geoms = [g for g in range(model.ngeom) if not model.geom(g).name.startswith("tip")]
    for tr in traces:
        name = candidate_name(tr.candidate_id)
        (data,) = [d for topic, _, d in messages if topic == f"/{name}/scene"]
        entities = {e[se["id"]][0].decode(): e for e in map(_fields, _fields(data)[num["SceneUpdate"]["entities"]])}
        for g in geoms:
            body = model.body(int(model.geom_bodyid[g])).name
            e = entities[f"{name}/{body}"]
            assert e[se["frame_id"]][0].decode() == f"{name}/{body}" and e[se["frame_locked"]] == [1]
            centres = [_vec(_fields(_fields(c)[cyl["pose"]][0])[pose["position"]][0], v3, "xyz")
                       for c in e.get(se["cylinders"], [])]
            sizes = [_vec(_fields(c)[cyl["size"]][0], v3, "xyz") for c in e.get(se["cylinders"], [])]
            spheres = [_vec(_fields(_fields(c)[sph["pose"]][0])[pose["position"]][0], v3, "xyz")
                       for c in e.get(se["spheres"], [])]
            r, half = model.geom_size[g, 0], model.geom_size[g, 1]
            gtype = int(model.geom_type[g])
            if gtype == mujoco.mjtGeom.mjGEOM_SPHERE:
                assert np.min(np.linalg.norm(np.array(spheres) - model.geom_pos[g], axis=1)) < 1e-12
                continue
            want = np.concatenate([model.geom_pos[g], [2 * r, 2 * r, 2 * half]])
            got = np.concatenate([np.array(centres), np.array(sizes)], axis=1)
            assert np.min(np.max(np.abs(got - want), axis=1)) < 1e-12, model.geom(g).name
            if gtype == mujoco.mjtGeom.mjGEOM_CAPSULE:  # the two end caps
                quat = model.geom_quat[g]
                z = dq.matrix_from_quat(quat)[:, 2]
                for end in (model.geom_pos[g] + half * z, model.geom_pos[g] - half * z):
                    assert np.min(np.linalg.norm(np.array(spheres) - end, axis=1)) < 1e-12
        labels = [t for e in entities.values() for t in e.get(se["texts"], [])]
        texts = {_fields(t)[num["TextPrimitive"]["text"]][0].decode() for t in labels}
        assert texts == set(case[3].names) | {f"{name} base"}
        assert f"{name}/base" in entities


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


def test_rrd_entity_tree_geometry_and_residual_values(run, case, model):
    run_dir, _, _ = run
    task, traces = case[3], case[4]
    reader, chunks = _chunks(run_dir / "recording.rrd")
    (entry,) = reader.recordings()
    assert entry.application_id == "binary_hands"
    # rerun's entity tree is MuJoCo's body tree: each body's path is its ancestors' names.
    path = {}
    for i in range(1, model.nbody):
        parent = int(model.body_parentid[i])
        path[model.body(i).name] = (path[model.body(parent).name] if parent else "hand") + "/" + model.body(i).name
    for tr in traces:
        root = f"/{candidate_name(tr.candidate_id)}"
        assert _column(chunks[root], "ViewCoordinates:xyz", static=True).num_rows == 1
        expected = {f"{root}/{p}" for p in path.values()}
        expected |= {f"{root}/{p}/geometry" for p in path.values()}
        expected |= {f"{root}/{path[f'b{br[-1]}']}/tip_{n}" for n, br in zip(task.names, task.topology.branches)}
        expected |= {f"{root}/base", f"{root}/targets"}
        expected |= {f"{root}/residuals/log10_{r}" for r in ("position_error", "orientation_error")}
        assert expected <= set(chunks), sorted(expected - set(chunks))

        # Body poses relative to the parent (float32 in rerun): composed they are the trace's.
        b3 = path["b3"]
        rb = _column(chunks[f"{root}/{b3}"], "Transform3D:translation")
        got = np.array([r[0] for r in rb.column("Transform3D:translation").to_pylist()])
        xyzw = np.array([r[0] for r in rb.column("Transform3D:quaternion").to_pylist()])
        parent = tr.body_poses[:, 2]  # b1 is b3's parent in this topology
        assert b3.endswith("b1/b3")
        local = dq.mul(dq.conj(parent), tr.body_poses[:, 4])
        want, wq = dq.to_position_quaternion(local)
        assert_close(got, want, rtol=1e-6, atol=1e-6 * task.length_scale)
        sign = np.sign(np.sum(xyzw[:, [3, 0, 1, 2]] * wq, axis=-1, keepdims=True))  # q ~ -q
        assert_close(sign * xyzw[:, [3, 0, 1, 2]], wq, atol=1e-6)

        # The geometry of body b3 is MuJoCo's: capsule (and sphere) radii, cylinder lengths.
        geo = chunks[f"{root}/{b3}/geometry"]
        caps = _column(geo, "Capsules3D:radii", static=True)
        cyls = _column(geo, "Cylinders3D:lengths", static=True)
        bid = model.body("b3").id
        mine = [g for g in range(model.ngeom)
                if model.geom_bodyid[g] == bid and not model.geom(g).name.startswith("tip")]
        want_caps = sorted(model.geom_size[g, 0] for g in mine if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_CYLINDER)
        want_cyl = sorted(2 * model.geom_size[g, 1] for g in mine
                          if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER)
        assert_close(sorted(caps.column("Capsules3D:radii").to_pylist()[0]), want_caps, rtol=1e-6)
        assert_close(sorted(cyls.column("Cylinders3D:lengths").to_pylist()[0]), want_cyl, rtol=1e-6)

        # The task residuals, log10, one series per fingertip, at each task position.
        rb = _column(chunks[f"{root}/residuals/log10_position_error"], "Scalars:scalars")
        assert rb.column("task_position").to_pylist() == list(range(1, task.position_count + 1))
        got = np.array(rb.column("Scalars:scalars").to_pylist(), dtype=float)
        floor = np.finfo(float).eps * task.length_scale
        np.testing.assert_array_equal(got, np.log10(np.maximum(tr.position_error, floor)))
        names = _column(chunks[f"{root}/residuals/log10_position_error"], "SeriesLines:names", static=True)
        assert names.column("SeriesLines:names").to_pylist()[0] == list(task.names)
    assert traces[1].position_error.min() > 0.01  # the offset candidate: real values, not the floor
    assert np.min(traces[0].position_error) < 1e-12  # the exact one: drawn at the floor, not -inf


def test_rrd_physics_when_present(run):
    run_dir, _, _ = run
    _, chunks = _chunks(run_dir / "recording.rrd")
    root = "/cand_0011/physics"
    torque = _column(chunks[f"{root}/holding_torque"], "Scalars:scalars")
    assert_close(torque.column("Scalars:scalars").to_pylist(), PHYSICS[11]["holding_torque"])
    text = _column(chunks[f"{root}/summary"], "TextDocument:text", static=True).column("TextDocument:text")
    assert "**min_clearance**: 0.0125" in text.to_pylist()[0][0]
    tracking = _column(chunks[f"{root}/tracking_error/position"], "Scalars:scalars")
    assert_close(np.ravel(tracking.column("Scalars:scalars").to_pylist()), PHYSICS[11]["tracking_error"]["position"])
    assert not any(p.startswith("/cand_0003/physics") for p in chunks)


def _blueprint_rows(path):
    reader, _ = _chunks(path)
    (bp,) = reader.blueprints()
    rows = []
    for chunk in reader.store(store=bp).stream().collect().stream():
        rows.append((chunk.entity_path, chunk.to_record_batch()))
    return rows


def _bp_values(rows, column):
    out = []
    for path, rb in rows:
        if column in rb.schema.names:
            for v in rb.column(column).to_pylist():
                out.append((path, v[0] if isinstance(v, list) and len(v) == 1 else v))
    return out


def test_rrd_blueprint_one_tab_per_candidate_best_first(run):
    run_dir, _, _ = run
    rows = _blueprint_rows(run_dir / "recording.rrd")
    views = _bp_values(rows, "ViewBlueprint:class_identifier")
    origins = dict(_bp_values(rows, "ViewBlueprint:space_origin"))
    kinds = sorted(v for _, v in views)
    # cand_0003: hand + 2 residual plots; cand_0011 (physics): hand + 2 plots + text + 2 plots.
    assert kinds == sorted(["3D", "TimeSeries", "TimeSeries"] * 2 + ["TextDocument", "TimeSeries", "TimeSeries"])
    assert {origins[p] for p, v in views if v == "3D"} == {"/cand_0003", "/cand_0011"}
    kinds_of = dict(_bp_values(rows, "ContainerBlueprint:container_kind"))
    (tabs,) = [p for p, k in kinds_of.items() if k == 1 or str(k).lower() == "tabs"] or [None]
    assert tabs is not None, kinds_of
    active = dict(_bp_values(rows, "ContainerBlueprint:active_tab"))[tabs]
    names = dict(_bp_values(rows, "ContainerBlueprint:display_name"))
    assert names["/" + active.lstrip("/")] == "cand_0003"  # the best (first) candidate is shown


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
    hook.original = recording_mcap._candidate_metadata
    monkeypatch.setattr(recording_mcap, "_candidate_metadata", hook)
    with pytest.raises(type(exc)):
        write_recordings(run_dir, traces, task, metadata={}, attachments={}, rrd=False)
    assert sorted(os.listdir(run_dir)) == [".binary-hands-run.json", "recording.mcap"]  # no temporary file left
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
    assert not run_dir.exists()  # made for the recording, removed with it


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
    result = bench_recording(argparse.Namespace(candidates=2, stages=2, frames=11, repeat=1, out=None))
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert json.loads(last) == result
    assert result["candidates"] == 2 and result["mcap_bytes"] > 0 and result["rrd_bytes"] > 0
    assert result["added_s"] >= max(result["total_s"], result["first_call_s"])
    assert result["within_budget"] == (result["added_s"] <= result["budget_s"] == 1.0)
    assert result["mcap_within_limit"] == (result["mcap_bytes"] < 2_000_000)


def test_id_width_matches_the_model_file_names(case, tmp_path):
    task, traces = case[3], case[4]
    write_recordings(tmp_path, traces, task, metadata={}, attachments={}, rrd=False, id_width=2)
    summary, _, attachments, metadata = _read_mcap(tmp_path / "recording.mcap")
    assert {ch.topic.split("/")[1] for ch in summary.channels.values()} == {"cand_03", "cand_11"}
    assert {"cand_03.xml", "cand_11.xml"} <= set(attachments) and "cand_03" in metadata


# -- deferred writing (the pipeline's recordings beside its physics and plots) -------------------


def test_deferred_recordings_are_the_recordings_written_in_place(case, run, tmp_path):
    from validate import recording

    task_json, _, _, task, traces = case
    run_dir = tmp_path / "demo"
    with recording.deferred():
        paths = write_recordings(run_dir, traces, task, metadata={"run": "demo"},
                                 attachments={"task.json": run[2]}, physics=PHYSICS, start_ns=START_NS)
        assert [p.name for p in paths] == ["recording.mcap", "recording.rrd"]
    assert sorted(os.listdir(run_dir)) == [".binary-hands-run.json", "recording.mcap", "recording.rrd"]  # complete
    direct = _read_mcap(run[0] / "recording.mcap")
    deferred = _read_mcap(run_dir / "recording.mcap")
    assert deferred[1] == direct[1]  # every message, topic and log time
    assert deferred[3] == direct[3]
    assert {k: a.data for k, a in deferred[2].items()} == {k: a.data for k, a in direct[2].items()}
    entities = sorted(_chunks(run_dir / "recording.rrd")[1])
    assert entities == sorted(_chunks(run[0] / "recording.rrd")[1])
    from validate.inspect import compare, inspect_recording

    rrd_direct, rrd_deferred = (inspect_recording(d / "recording.rrd") for d in (run[0], run_dir))
    for a, b in zip(rrd_direct.candidates, rrd_deferred.candidates, strict=True):
        assert (a.id, a.name, a.recorded_passed, a.physics) == (b.id, b.name, b.recorded_passed, b.physics)
        assert np.array_equal(a.position_error, b.position_error) and \
            np.array_equal(a.orientation_error, b.orientation_error)
    assert compare(rrd_direct, rrd_deferred).ok


def test_deferred_bad_traces_are_still_immediate_errors(case, tmp_path):
    from validate import recording

    task, traces = case[3], case[4]
    with recording.deferred():
        with pytest.raises(InputError, match="duplicate candidate ids"):
            write_recordings(tmp_path, [traces[0], traces[0]], task, metadata={}, attachments={})


def test_a_deferred_writer_error_surfaces_first_at_the_end_of_the_block(case, tmp_path, monkeypatch):
    from validate import recording

    task, traces = case[3], case[4]
    hook = _interrupt_after(0, RuntimeError("disk on fire"))
    hook.original = recording_mcap._candidate_metadata
    monkeypatch.setattr(recording_mcap, "_candidate_metadata", hook)  # the forked worker inherits it
    with pytest.raises(RuntimeError, match="disk on fire"):
        with recording.deferred():
            write_recordings(tmp_path / "a", traces, task, metadata={}, attachments={}, rrd=False)
    assert not (tmp_path / "a").exists()
    # In sequence the recording error came before anything after it in the block.
    with pytest.raises(RuntimeError, match="disk on fire"):
        with recording.deferred():
            write_recordings(tmp_path / "b", traces, task, metadata={}, attachments={}, rrd=False)
            raise InputError("plots: later stage failed")


def test_a_deferred_block_error_waits_for_the_writer(case, tmp_path):
    from validate import recording

    task, traces = case[3], case[4]
    with pytest.raises(InputError, match="later stage"):
        with recording.deferred():
            write_recordings(tmp_path, traces, task, metadata={}, attachments={})
            raise InputError("later stage failed")
    assert sorted(os.listdir(tmp_path)) == [".binary-hands-run.json", "recording.mcap", "recording.rrd"]  # finished


# -- SI units, verdicts, failures and contacts (issue 27) ---------------------------------------

CM = 1e-2  # metres per task unit of a task in centimetres


@pytest.fixture(scope="module")
def run_cm(case, tmp_path_factory):
    """The same designs as ``run``, the task in centimetres: every recorded length is metres."""
    task_json = dict(case[0], unit="cm")
    task = task_from_dict(task_json, "test-cm")
    _, axes, angles = case[:3]
    traces = [synthetic_trace(task, axes, angles, candidate_id=i, frames=FRAMES) for i in IDS]
    run_dir = tmp_path_factory.mktemp("runs") / "demo-cm"
    write_recordings(run_dir, traces, task, metadata={"run": "demo-cm"}, start_ns=START_NS)
    return run_dir, task, traces


def _world(local, parents, frame):
    world = {"world": dq.IDENTITY}

    def pose(c):
        if c not in world:
            world[c] = dq.mul(pose(parents[c]), local[c])
        return world[c]
    return pose(frame)


def test_mcap_transforms_and_scene_are_in_metres(run_cm, model):
    """Ground truth: at each task position every recorded fingertip frame is the task's pose
    with its translation times the SI factor, every body the trace's in metres, and the scene's
    sizes MuJoCo's model of the task-unit design times the factor."""
    run_dir, task, traces = run_cm
    summary, messages, _, metadata = _read_mcap(run_dir / "recording.mcap")
    num = _field_numbers(next(s for s in summary.schemas.values() if s.name == "foxglove.FrameTransforms").data)
    assert metadata["binary_hands"]["length_unit"] == "m" and metadata["binary_hands"]["task_unit"] == "cm"
    tpos, _ = dq.to_position_quaternion(task.poses)  # (b, M, 3), task units
    for tr in traces:
        name = candidate_name(tr.candidate_id)
        for m, f in enumerate(np.flatnonzero(tr.task_frame >= 0)):
            local, parents = _tf_message(messages, num, name, int(f))
            for i, n in enumerate(task.names):
                got, _ = dq.to_position_quaternion(_world(local, parents, f"{name}/fingertip/{n}"))
                assert_close(got, tpos[i, m] * CM, atol=1e-12 * task.length_scale * CM)
            for k, b in enumerate(tr.body_names[1:]):
                got, gq = dq.to_position_quaternion(_world(local, parents, f"{name}/{b}"))
                want, wq = dq.to_position_quaternion(tr.body_poses[f, k + 1])
                assert_close(got, want * CM, atol=1e-12 * task.length_scale * CM)
        # The targets (tf_static): the task poses in metres.
        ft, v3 = num["FrameTransform"], num["Vector3"]
        (static,) = [d for topic, _, d in messages if topic == f"/{name}/tf_static"]
        for t in _fields(static)[num["FrameTransforms"]["transforms"]]:
            g = _fields(t)
            _, tip, k = g[ft["child_frame_id"]][0].decode().rsplit("/", 2)
            i = list(task.names).index(tip)
            assert_close(_vec(g[ft["translation"]][0], v3, "xyz"), tpos[i, int(k) - 1] * CM,
                         atol=1e-12 * task.length_scale * CM)
    # Scene sizes: the model of the same design, built in task units, times the factor.
    sch = next(s for s in summary.schemas.values() if s.name == "foxglove.SceneUpdate")
    sn = _field_numbers(sch.data)
    se, cyl, v3 = sn["SceneEntity"], sn["CylinderPrimitive"], sn["Vector3"]
    name = candidate_name(traces[0].candidate_id)
    (data,) = [d for topic, _, d in messages if topic == f"/{name}/scene"]
    entities = map(_fields, _fields(data)[sn["SceneUpdate"]["entities"]])
    sizes = [_vec(_fields(c)[cyl["size"]][0], v3, "xyz") for e in entities for c in e.get(se["cylinders"], [])]
    want = [[2 * model.geom_size[g, 0], 2 * model.geom_size[g, 0], 2 * model.geom_size[g, 1]]
            for g in range(model.ngeom) if int(model.geom_type[g]) != mujoco.mjtGeom.mjGEOM_SPHERE
            and not model.geom(g).name.startswith("tip")]
    for w in want:
        assert np.min(np.max(np.abs(np.array(sizes) - np.array(w) * CM), axis=1)) < 1e-12, w


def test_rrd_transforms_and_geometry_are_in_metres(run_cm, model):
    run_dir, task, traces = run_cm
    _, chunks = _chunks(run_dir / "recording.rrd")
    tr = traces[0]
    root = f"/{candidate_name(tr.candidate_id)}"
    b3 = next(p for p in chunks if p.startswith(f"{root}/hand/") and p.endswith("/b3"))
    rb = _column(chunks[b3], "Transform3D:translation")
    got = np.array([r[0] for r in rb.column("Transform3D:translation").to_pylist()])
    want, _ = dq.to_position_quaternion(dq.mul(dq.conj(tr.body_poses[:, 2]), tr.body_poses[:, 4]))
    assert_close(got, want * CM, rtol=1e-6, atol=1e-6 * task.length_scale * CM)
    caps = _column(chunks[f"{b3}/geometry"], "Capsules3D:radii", static=True)
    bid = model.body("b3").id
    radii = sorted(model.geom_size[g, 0] * CM for g in range(model.ngeom) if model.geom_bodyid[g] == bid
                   and not model.geom(g).name.startswith("tip")
                   and model.geom_type[g] != mujoco.mjtGeom.mjGEOM_CYLINDER)
    assert_close(sorted(caps.column("Capsules3D:radii").to_pylist()[0]), radii, rtol=1e-6)


def test_inspect_gives_task_units_back(run_cm):
    from validate.inspect import inspect_recording

    run_dir, task, traces = run_cm
    for rec in ("recording.mcap", "recording.rrd"):
        ins = inspect_recording(run_dir / rec)
        for c, tr in zip(ins.candidates, traces):
            assert_close(c.position_error, tr.position_error, atol=1e-15 * task.length_scale, rtol=1e-12)


@pytest.fixture(scope="module")
def failing_run(tmp_path_factory):
    """The 4-fingertip example (a task in cm) whose best design collides: the run fails."""
    from binary_hands.cli import main

    out = tmp_path_factory.mktemp("failing") / "run"
    assert main(["run", "--example", "hand4", "-o", str(out), "--models-top", "1", "--record-top", "1",
                 "--no-plots", "--no-progress"]) == 1
    return out


def test_a_failing_runs_mcap_says_so_logs_each_failure_at_its_frame_and_holds_the_contacts(failing_run):
    run = failing_run
    validation = json.loads((run / "validation.json").read_text())
    physics = json.loads((run / "physics.json").read_text())
    summary, messages, _, metadata = _read_mcap(run / "recording.mcap")
    meta = metadata["binary_hands"]
    assert meta["passed"] == str(validation["passed"] and physics["passed"]).lower() == "false"
    (p,) = physics["candidates"]
    name = next(n for n in metadata if n.startswith("cand_"))
    assert metadata[name]["passed"] == "false" and metadata[name]["physics_passed"] == "false"
    # The replay's frames: phase and log time of each (residuals topic).
    frames = {}
    for topic, t, data in messages:
        if topic == f"/{name}/residuals":
            r = json.loads(data)
            frames[r["frame"]] = (r["phase"], t)
    phase = np.array([frames[f][0] for f in sorted(frames)])

    def at(physics_frame, per_segment):  # the log time of the replay frame nearest physics' frame
        return frames[int(np.argmin(np.abs(phase - (1 + physics_frame / per_segment))))][1]

    # A Log (foxglove.Log, level ERROR) for each failure, at the frame where it happens.
    logs = [(t, d) for topic, t, d in messages if topic == f"/{name}/log"]
    log_schema = next(s for s in summary.schemas.values() if s.name == "foxglove.Log")
    ln = _field_numbers(log_schema.data)["Log"]
    texts = {_fields(d)[ln["message"]][0].decode(): t for t, d in logs}
    assert {_fields(d)[ln["level"]][0] for _, d in logs} == {4}  # foxglove.LogLevel ERROR
    assert len(texts) == len(logs) >= 1
    emb, fc = p["embodiment"], p["first_contact"]
    n_emb = physics["settings"]["embodiment"]["frames"]
    n_phys = physics["settings"]["frames"]
    if emb["certified_clearance"] <= 0:
        (t,) = [t for m, t in texts.items() if f"intersect at frame {emb['frame']}" in m]
        assert t == at(emb["frame"], n_emb)
        assert all(part in next(m for m in texts if "intersect" in m) for part in emb["closest_parts"])
    if p["self_collision"]:
        (t,) = [t for m, t in texts.items() if f"MuJoCo contact at frame {fc['frame']}" in m]
        assert t == at(fc["frame"], n_phys)
    # The contacts are physics.json's.
    contacts = [json.loads(d) for topic, _, d in messages if topic == f"/{name}/contacts"]
    assert sorted(c["physics_frame"] for c in contacts if c["kind"] != "closest_approach") == p["contact_frames"]
    (first,) = [c for c in contacts if c["kind"] == "first_contact"]
    assert first["parts"] == fc["geoms"] and first["depth"] == fc["depth"] and first["physics_frame"] == fc["frame"]
    (close,) = [c for c in contacts if c["kind"] == "closest_approach"]
    assert close["parts"] == emb["closest_parts"] and close["clearance"] == emb["certified_clearance"]
    # The URDF beside the model, on /robot_description.
    (desc,) = [json.loads(d) for topic, _, d in messages if topic == "/robot_description"]
    assert desc["data"] == (run / desc["file"]).read_text() and desc["file"].startswith("models/sim_")


def test_a_failing_runs_recordings_are_in_metres(failing_run):
    """Ground truth of a task in cm: each recorded fingertip at its task frame is the task's pose x 0.01."""
    from synth.task import load_task

    task = load_task(failing_run / "task.json")
    assert task.unit == "cm"
    summary, messages, _, metadata = _read_mcap(failing_run / "recording.mcap")
    num = _field_numbers(next(s for s in summary.schemas.values() if s.name == "foxglove.FrameTransforms").data)
    name = next(n for n in metadata if n.startswith("cand_"))
    tpos, _ = dq.to_position_quaternion(task.poses)
    reached = {}
    for topic, _, data in messages:
        if topic == f"/{name}/task_residuals":
            r = json.loads(data)
            reached[r["task_position"]] = r["frame"]
    assert sorted(reached) == list(range(1, task.position_count + 1))
    tol = 1e-9 * task.length_scale * CM  # the acceptance tolerance, in metres
    for m, f in reached.items():
        local, parents = _tf_message(messages, num, name, f)
        for i, n in enumerate(task.names):
            got, _ = dq.to_position_quaternion(_world(local, parents, f"{name}/fingertip/{n}"))
            assert_close(got, tpos[i, m - 1] * CM, atol=tol)
    # rerun: the same metres, and the Log of each failure as a TextLog.
    _, chunks = _chunks(failing_run / "recording.rrd")
    assert f"/{name}/log" in chunks and f"/{name}/physics/contacts" in chunks


def test_a_residual_beyond_the_tolerance_is_logged_at_its_task_position(case, tmp_path):
    """The offset candidate misses every target by 0.02: one Log per fingertip and task position,
    each at the frame that task position is reached; the exact candidate logs nothing."""
    task, traces = case[3], case[4]
    write_recordings(tmp_path, traces, task, metadata={"tolerance_position": 1e-9, "tolerance_orientation": 1e-9},
                     start_ns=START_NS, rrd=False)
    summary, messages, _, _ = _read_mcap(tmp_path / "recording.mcap")
    ln = _field_numbers(next(s for s in summary.schemas.values() if s.name == "foxglove.Log").data)["Log"]
    exact, offset = (candidate_name(t.candidate_id) for t in traces)
    assert not [m for m in messages if m[0] == f"/{exact}/log"]
    logs = [(t, _fields(d)[ln["message"]][0].decode()) for topic, t, d in messages if topic == f"/{offset}/log"]
    tr = traces[1]
    reached = np.flatnonzero(tr.task_frame >= 0)
    want = {(int(START_NS + round(tr.times[f] * 1e9)), m + 1, i + 1) for m, f in enumerate(reached)
            for i in range(task.fingertip_count)}
    got = set()
    for t, text in logs:
        i, m = (int(text.split(f"{w} ")[1].split(" ")[0].rstrip(":")) for w in ("fingertip", "task position"))
        got.add((t, m, i))
        assert f"position error {tr.position_error[m - 1, i - 1]:.3e} m" in text
    assert got == want
