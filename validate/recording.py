"""Recordings of replayed candidates: ``recording.mcap`` for Foxglove and ``recording.rrd`` for rerun.

:func:`write_recordings` is the entry point that ``python -m validate replay/run`` calls with
the :class:`~validate.trace.Trace` of each recorded candidate. Both files show, per candidate
under its own namespace ``/cand_<id>/``: the hand moving through its task (every body and
fingertip frame over the replayed motion), the joint axes as arrows and the links as lines,
the fingertip target poses, and the residuals over time. Geometry shared by both writers is
prepared once here (:func:`prepare`); the format-specific code lives in
:mod:`validate.recording_mcap` and :mod:`validate.recording_rerun`.

Each file is written under a temporary name in the run directory and renamed into place when
complete (:func:`synth.fileio.atomic_path`): an interrupted recording (an exception or Ctrl-C
mid-write) leaves neither a partial file nor a stray temporary one.

``python -m validate.recording`` runs :func:`bench_recording`: the time to record the top 4
candidates of an ``s = 2`` binary hand (8 joints, 4 fingertips, 101 frames), against the
2 s that recordings may add to a run.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from synth import dq, lines
from synth.errors import InputError
from synth.fileio import atomic_path
from synth.kinematics import fingertip_poses, joint_displacements
from synth.task import Task, task_from_dict

from .trace import Trace

__all__ = [
    "write_recordings",
    "candidate_name",
    "prepare",
    "PreparedCandidate",
    "package_versions",
    "synthetic_trace",
    "bench_recording",
    "MCAP_NAME",
    "RRD_NAME",
    "DEFAULT_ID_WIDTH",
    "RECORDED_PACKAGES",
]

MCAP_NAME = "recording.mcap"
RRD_NAME = "recording.rrd"
#: Packages whose versions every recording carries (metadata ``package_versions``).
RECORDED_PACKAGES = ("numpy", "mujoco", "foxglove-sdk", "rerun-sdk", "mcap")
#: Drawing sizes as fractions of the hand's size (the largest distance of a fingertip, target
#: or joint anchor from the world origin): big enough to see, small enough not to hide the hand.
ARROW_FRACTION = 0.15
FRAME_AXES_FRACTION = 0.06


#: Digits of a candidate id in names when the caller does not say (``cand_0003``).
DEFAULT_ID_WIDTH = 4


def candidate_name(candidate_id: int, width: int | None = None) -> str:
    """``cand_0003``: the namespace of a candidate, zero-padded to ``width`` digits.

    Pass the width simgen uses for ``models/cand_<id>.xml`` (``simgen.files.id_width``) so
    that the recording's namespaces and the model files carry the same names.
    """
    return f"cand_{int(candidate_id):0{int(width or DEFAULT_ID_WIDTH)}d}"


@dataclass
class PreparedCandidate:
    """One candidate's trace, checked and reduced to what the recordings draw.

    Shapes: ``F`` frames, ``NB`` bodies (MuJoCo's ``world`` body left out: it is the root
    frame), ``b`` fingertips, ``M`` task positions. Positions ``(..., 3)``; quaternions
    ``(..., 4)`` scalar first ``(w, x, y, z)`` (each writer reorders to its format).
    """

    trace: Trace
    name: str
    #: ``(F,)`` seconds and ``(F,)`` int64 nanoseconds (MCAP log times) of the replay.
    times: np.ndarray
    times_ns: np.ndarray
    body_names: list[str]
    #: ``(F, NB, 3)``, ``(F, NB, 4)``: world pose of each body.
    body_position: np.ndarray
    body_quaternion: np.ndarray
    fingertip_names: list[str]
    #: parent body of each fingertip (``None``: the world, a fingertip no joint moves).
    fingertip_bodies: list[str | None]
    #: ``(F, b, 3)``, ``(F, b, 4)``: fingertip world poses.
    fingertip_position: np.ndarray
    fingertip_quaternion: np.ndarray
    #: ``(F, b, 3)``, ``(F, b, 4)``: fingertip poses in their parent body's frame.
    fingertip_local_position: np.ndarray
    fingertip_local_quaternion: np.ndarray
    #: ``(b, M, 3)``, ``(b, M, 4)``: target poses in the world.
    target_position: np.ndarray
    target_quaternion: np.ndarray
    #: per body: ``[(joint_name, origin (3,), direction (3,) unit)]`` of the joints it carries,
    #: in the body's frame; each arrow is centred on the joint's anchor.
    joint_arrows: dict[str, list[tuple[str, np.ndarray, np.ndarray]]]
    #: per body: ``(n, 2, 3)`` link segments in the body's frame.
    link_segments: dict[str, np.ndarray]
    #: ``(M,)`` frame at which each task position is reached.
    task_position_frames: np.ndarray
    #: drawing lengths in task units.
    arrow_length: float
    axes_length: float


def _fail(name: str, field: str, message: str):
    raise InputError(f"recording {name}: trace field '{field}': {message}")


def _check_shape(name: str, field: str, value, shape) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != tuple(shape):
        _fail(name, field, f"shape {arr.shape}, expected {tuple(shape)}")
    return arr


def _finite(name: str, field: str, arr: np.ndarray) -> np.ndarray:
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        _fail(name, field, f"non-finite value at index {tuple(int(i) for i in bad)}")
    return arr


def prepare(trace: Trace, task: Task, id_width: int | None = None) -> PreparedCandidate:
    """Check ``trace`` against ``task`` and compute the frames and shapes both writers draw.

    Raises :class:`InputError` naming the candidate and the field of any inconsistency
    (wrong shape, non-finite pose, unknown body, times not increasing). Residuals may hold
    NaN (a replay that could not reach a position); they are recorded as gaps.
    """
    name = candidate_name(trace.candidate_id, id_width)
    topo = task.topology
    times = np.asarray(trace.times, dtype=np.float64)
    if times.ndim != 1 or times.size == 0:
        _fail(name, "times", f"expected a non-empty (F,) array, got shape {times.shape}")
    F, J, b, M = times.size, topo.joint_count, task.fingertip_count, task.position_count
    _finite(name, "times", times)
    if np.any(np.diff(times) < 0):
        _fail(name, "times", f"decreases at frame {int(np.flatnonzero(np.diff(times) < 0)[0]) + 1}")
    NB = len(trace.body_names)
    body_poses = _finite(name, "body_poses", _check_shape(name, "body_poses", trace.body_poses, (F, NB, 8)))
    tip_poses = _finite(name, "fingertip_poses",
                        _check_shape(name, "fingertip_poses", trace.fingertip_poses, (F, b, 8)))
    axes = _finite(name, "joint_axes", _check_shape(name, "joint_axes", trace.joint_axes, (F, J, 6)))
    anchors = _finite(name, "joint_anchors", _check_shape(name, "joint_anchors", trace.joint_anchors, (F, J, 3)))
    targets = _finite(name, "targets", _check_shape(name, "targets", trace.targets, (b, M, 8)))
    _check_shape(name, "qpos", trace.qpos, (F, J))
    _check_shape(name, "distance_to_target", trace.distance_to_target, (F, b))
    _check_shape(name, "position_error", trace.position_error, (M, b))
    _check_shape(name, "orientation_error", trace.orientation_error, (M, b))
    for field in ("phase", "task_frame"):
        _check_shape(name, field, getattr(trace, field), (F,))
    if len(trace.joint_names) != J or len(trace.joint_bodies) != J:
        _fail(name, "joint_names", f"{len(trace.joint_names)} joint names and {len(trace.joint_bodies)} "
              f"joint bodies for the {J} joints of {topo.notation}")
    if len(set(trace.body_names)) != NB:
        _fail(name, "body_names", "duplicate body names")
    index = {n: i for i, n in enumerate(trace.body_names)}
    for k, body in enumerate(trace.joint_bodies):
        if body not in index:
            _fail(name, "joint_bodies", f"joint {trace.joint_names[k]} moves unknown body {body!r}")

    keep = [i for i, n in enumerate(trace.body_names) if n != "world"]
    bpos, bquat = dq.to_position_quaternion(body_poses[:, keep])
    tpos, tquat = dq.to_position_quaternion(tip_poses)
    gpos, gquat = dq.to_position_quaternion(targets)

    tip_bodies: list[str | None] = []
    local = np.empty_like(tip_poses)
    for i, branch in enumerate(topo.branches):
        body = trace.joint_bodies[branch[-1]] if branch else None
        body = None if body == "world" else body
        tip_bodies.append(body)
        local[:, i] = tip_poses[:, i] if body is None else dq.mul(dq.conj(body_poses[:, index[body]]), tip_poses[:, i])
    lpos, lquat = dq.to_position_quaternion(local)

    # The arrows live in the frame of the body each joint moves: the axis is fixed there, so one
    # static drawing follows the motion through the frame transforms.
    arrows: dict[str, list] = {trace.body_names[i]: [] for i in keep}
    for k, body in enumerate(trace.joint_bodies):
        inv = dq.conj(body_poses[0, index[body]])
        line = dq.transform_line(inv, axes[0, k])
        origin = dq.transform_point(inv, anchors[0, k])
        norm = float(np.linalg.norm(line[:3]))
        if norm < 1e-9:
            _fail(name, "joint_axes", f"joint {trace.joint_names[k]}: zero axis direction")
        direction = line[:3] / norm
        arrows.setdefault(body, []).append((trace.joint_names[k], origin, direction))
    segments: dict[str, list] = {}
    for item in trace.links:
        body, pts = item
        pts = np.asarray(pts, dtype=np.float64)
        if body not in index:
            _fail(name, "links", f"link on unknown body {body!r}")
        if pts.shape != (2, 3) or not np.all(np.isfinite(pts)):
            _fail(name, "links", f"link on body {body!r}: expected finite (2, 3) end points, got shape {pts.shape}")
        segments.setdefault(body, []).append(pts)

    size = max(float(np.max(np.linalg.norm(tpos, axis=-1))), float(np.max(np.linalg.norm(gpos, axis=-1))),
               float(np.max(np.linalg.norm(anchors, axis=-1))) if J else 0.0, 1e-9)
    task_frame = np.asarray(trace.task_frame)
    phase = np.asarray(trace.phase, dtype=np.float64)
    frames = np.empty(M, dtype=np.int64)
    for m in range(M):
        hit = np.flatnonzero(task_frame == m)
        if hit.size:
            frames[m] = hit[0]
        else:  # a position the replay never marked reached: the frame of the nearest phase
            gap = np.abs(phase - (m + 1))
            frames[m] = int(np.nanargmin(gap)) if np.any(np.isfinite(gap)) else 0
    return PreparedCandidate(
        trace=trace, name=name, times=times, times_ns=np.round(times * 1e9).astype(np.int64),
        body_names=[trace.body_names[i] for i in keep], body_position=bpos, body_quaternion=bquat,
        fingertip_names=list(task.names), fingertip_bodies=tip_bodies,
        fingertip_position=tpos, fingertip_quaternion=tquat,
        fingertip_local_position=lpos, fingertip_local_quaternion=lquat,
        target_position=gpos, target_quaternion=gquat,
        joint_arrows=arrows, link_segments={k: np.stack(v) for k, v in segments.items()},
        task_position_frames=frames, arrow_length=ARROW_FRACTION * size, axes_length=FRAME_AXES_FRACTION * size,
    )


def package_versions() -> dict[str, str]:
    """Installed versions of :data:`RECORDED_PACKAGES` (``"not installed"`` where absent)."""
    out = {}
    for pkg in RECORDED_PACKAGES:
        try:
            out[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def _complete_metadata(metadata: dict, traces: list[Trace], task: Task) -> dict:
    meta = dict(metadata or {})
    meta.setdefault("task_hash", task.content_hash)
    meta.setdefault("topology", task.topology.notation)
    meta.setdefault("candidate_ids", [int(t.candidate_id) for t in traces])
    versions = dict(meta.get("package_versions") or {})
    for pkg, v in package_versions().items():
        versions.setdefault(pkg, v)
    meta["package_versions"] = versions
    return meta


def flat_metadata(meta: dict) -> dict[str, str]:
    """String key/values (MCAP metadata records): nested dicts flattened to ``a.b``, others JSON."""
    out: dict[str, str] = {}
    for key, value in meta.items():
        if isinstance(value, dict):
            for k, v in flat_metadata(value).items():
                out[f"{key}.{k}"] = v
        else:
            out[str(key)] = value if isinstance(value, str) else json.dumps(value, allow_nan=False, default=str)
    return out


def _complete_attachments(attachments: dict, traces: list[Trace], task: Task, id_width) -> dict[str, bytes]:
    att = {str(k): bytes(v) for k, v in (attachments or {}).items()}
    if "task.json" not in att:
        att["task.json"] = (json.dumps(task.raw, indent=2) + "\n").encode()
    for t in traces:
        key = f"{candidate_name(t.candidate_id, id_width)}.xml"
        if t.mjcf_xml and key not in att:
            att[key] = t.mjcf_xml.encode()
    return att


def write_recordings(run_dir, traces: list[Trace], task: Task, *, metadata: dict | None = None,
                     attachments: dict[str, bytes] | None = None, mcap: bool = True,
                     rrd: bool = True, id_width: int | None = None) -> list[Path]:
    """Write ``run_dir/recording.mcap`` and/or ``run_dir/recording.rrd``; return the paths written.

    ``traces``: the recorded candidates (distinct ids), in display order. ``metadata``: recorded
    as is (MCAP metadata record ``binary_hands``, rerun property ``binary_hands``), completed with
    ``task_hash``, ``topology``, ``candidate_ids`` and ``package_versions`` (of
    :data:`RECORDED_PACKAGES`) where missing. ``attachments``: file name -> content, stored in
    the MCAP file; ``task.json`` (the task as given) and each candidate's MJCF
    (``cand_<id>.xml``, from :attr:`Trace.mjcf_xml`) are added where missing.

    ``id_width``: digits of the ids in the namespaces ``/cand_<id>/`` (default
    :data:`DEFAULT_ID_WIDTH`); pass simgen's (``simgen.files.id_width(candidate_count)``) to match
    the names of ``models/cand_<id>.xml``.

    Each file is complete or absent: written to a temporary sibling and renamed into place.
    """
    if not traces:
        raise InputError("recording: no candidate to record")
    ids = [int(t.candidate_id) for t in traces]
    if len(set(ids)) != len(ids):
        raise InputError(f"recording: duplicate candidate ids {ids}")
    from . import recording_mcap, recording_rerun  # the writers import this module

    prepared = [prepare(t, task, id_width) for t in traces]
    meta = _complete_metadata(metadata or {}, traces, task)
    run_dir = Path(run_dir)
    written = []
    if mcap:
        path = run_dir / MCAP_NAME
        with atomic_path(path, suffix=".mcap") as tmp:
            files = _complete_attachments(attachments, traces, task, id_width)
            recording_mcap.write_mcap(tmp, prepared, task, meta, files)
        written.append(path)
    if rrd:
        path = run_dir / RRD_NAME
        with atomic_path(path, suffix=".rrd") as tmp:
            recording_rerun.write_rrd(tmp, prepared, task, meta, recording_name=run_dir.name)
        written.append(path)
    return written


# -- synthetic traces (benchmarks and tests) ----------------------------------------------------


def synthetic_trace(task: Task, axes, angles, candidate_id: int = 0, frames: int = 101,
                    duration: float = 2.0, offset: float = 0.0) -> Trace:
    """A consistent :class:`Trace` computed by forward kinematics (Eq. 1), without MuJoCo.

    ``axes`` ``(J, 6)`` and ``angles`` ``(M, J)`` are a design that performs ``task`` (e.g. from
    :func:`synth.groundtruth.ground_truth_task`); the motion interpolates the joint angles
    linearly from one task position to the next over ``frames`` frames and ``duration``
    seconds. One body per joint, named ``link<k>``, with a world body first as MuJoCo has.
    ``offset`` (task units) displaces every fingertip along x, to give non-zero residuals.
    """
    topo = task.topology
    axes, angles = np.asarray(axes, float), np.asarray(angles, float)
    M, J = angles.shape
    if frames < max(M, 2):
        raise InputError(f"--frames {frames}: a motion through {M} task positions needs at least {max(M, 2)} frames")
    # Task position m is reached exactly at frame at[m]; the phase is linear in between.
    at = np.round(np.linspace(0, frames - 1, M)).astype(int) if M > 1 else np.zeros(1, int)
    phase = np.interp(np.arange(frames), at, np.arange(1.0, M + 1.0)) if M > 1 else np.ones(frames)
    seg = np.clip(np.floor(phase).astype(int) - 1, 0, M - 2) if M > 1 else np.zeros(frames, int)
    frac = (phase - 1.0 - seg)[:, None]
    qpos = angles[seg] + frac * (angles[np.minimum(seg + 1, M - 1)] - angles[seg])
    task_frame = np.full(frames, -1)
    task_frame[at] = np.arange(M)
    chain = joint_displacements(topo, axes, qpos)  # (F, J, 8): body frames = world at reference
    shift = dq.from_position_quaternion([offset, 0.0, 0.0], [1.0, 0, 0, 0])
    tips = dq.mul(shift, fingertip_poses(topo, axes, qpos, task.reference_poses[None]))
    world = np.broadcast_to(dq.IDENTITY, (frames, 1, 8))
    body_names = ["world"] + [f"link{k}" for k in range(J)]
    anchors0 = lines.point_on_line(axes)
    tpos, _ = dq.to_position_quaternion(tips)
    gpos, _ = dq.to_position_quaternion(task.poses)
    dist = np.min(np.linalg.norm(tpos[:, :, None, :] - gpos[None], axis=-1), axis=-1)
    perr, oerr = dq.pose_error(tips[at], np.swapaxes(task.poses, 0, 1))
    links = []
    parent = topo.joint_parent
    for k in range(J):
        if parent[k] >= 0:
            ca, cb, _, _ = lines.common_normal(axes[parent[k]], axes[k])
            links.append((f"link{parent[k]}", np.stack([ca, cb])))
    ref_t, _ = dq.to_position_quaternion(task.reference_poses)
    for i, br in enumerate(topo.branches):
        if br:
            foot = lines.point_on_line(axes[br[-1]])
            foot = foot + np.dot(ref_t[i] - foot, axes[br[-1], :3]) * axes[br[-1], :3]
            links.append((f"link{br[-1]}", np.stack([foot, ref_t[i]])))
    return Trace(
        candidate_id=candidate_id, times=np.linspace(0.0, duration, frames), phase=phase,
        task_frame=task_frame, qpos=qpos, body_names=body_names,
        body_poses=np.concatenate([world, chain], axis=1),
        joint_names=[f"j{k}" for k in range(J)], joint_bodies=[f"link{k}" for k in range(J)],
        joint_axes=dq.transform_line(chain, axes), joint_anchors=dq.transform_point(chain, anchors0),
        fingertip_poses=tips, targets=task.poses.copy(), position_error=perr, orientation_error=oerr,
        distance_to_target=dist, links=links,
        mjcf_xml=f"<mujoco model=\"{candidate_name(candidate_id)}\"/>\n",
    )


BENCH_TOPOLOGY = "2-(1-(1,1),1-(1,1))"  # the s = 2 binary hand: 8 joints, 4 fingertips
BUDGET_S = 2.0


def bench_recording(args=None) -> dict:
    """Time recording the top ``--candidates`` (4) candidates of an ``s = 2`` hand.

    Prints the seconds per file and in total, and as the last line one JSON object with the
    ratio to the 2 s budget that recordings may add to a run. ``--out DIR`` keeps the files.
    """
    from synth.groundtruth import ground_truth_task

    parser = argparse.ArgumentParser(prog="python -m validate.recording",
                                     description="Time the recordings of an s = 2 hand's top candidates.")
    parser.add_argument("--candidates", type=int, default=4)
    parser.add_argument("--frames", type=int, default=101)
    parser.add_argument("--repeat", type=int, default=3, help="best of N (default 3)")
    parser.add_argument("--out", type=Path, default=None, help="keep the recordings in this directory")
    parser.add_argument("--screenshot", type=Path, default=None, metavar="PNG",
                        help="also save rerun's view of the recording (needs a GPU or software Vulkan)")
    opts = parser.parse_args(args if args is not None else [])
    if opts.candidates < 1:
        raise InputError(f"--candidates {opts.candidates}: must be at least 1")
    task_json, axes, angles = ground_truth_task(BENCH_TOPOLOGY, seed=7)
    task = task_from_dict(task_json, "bench")
    t0 = time.perf_counter()
    traces = [synthetic_trace(task, axes, angles, candidate_id=i, frames=opts.frames, offset=0.01 * i)
              for i in range(opts.candidates)]
    trace_s = time.perf_counter() - t0
    attachments = {"task.json": json.dumps(task_json).encode()}
    cold = "validate.recording_mcap" not in sys.modules or "validate.recording_rerun" not in sys.modules
    t0 = time.perf_counter()
    from . import recording_mcap, recording_rerun  # noqa: F401  (foxglove-sdk and rerun-sdk)

    import_s = time.perf_counter() - t0
    best = {"mcap": float("inf"), "rrd": float("inf")}
    first = None
    sizes = {}
    with tempfile.TemporaryDirectory(prefix="bench-recording-") as tmp:
        out = opts.out or Path(tmp) / "run"
        for rep in range(max(1, opts.repeat)):
            for kind in ("mcap", "rrd"):
                t0 = time.perf_counter()
                paths = write_recordings(out, traces, task, metadata={}, attachments=attachments,
                                         mcap=kind == "mcap", rrd=kind == "rrd")
                best[kind] = min(best[kind], time.perf_counter() - t0)
                sizes[kind] = paths[0].stat().st_size
            if rep == 0:
                first = best["mcap"] + best["rrd"]
        if opts.screenshot:
            from .recording_rerun import screenshot

            print(f"screenshot: {screenshot(out / RRD_NAME, opts.screenshot)}")
    total = best["mcap"] + best["rrd"]
    print(f"recording {opts.candidates} candidates of {BENCH_TOPOLOGY}, {opts.frames} frames each "
          f"(best of {max(1, opts.repeat)})")
    print(f"  recording.mcap: {best['mcap']:.3f} s ({sizes['mcap']} bytes)")
    print(f"  recording.rrd:  {best['rrd']:.3f} s ({sizes['rrd']} bytes)")
    worst = import_s + max(first, total)
    print(f"  total {total:.3f} s; first call {first:.3f} s; importing foxglove-sdk and rerun-sdk "
          f"{import_s:.3f} s{'' if cold else ' (already imported)'}")
    print(f"  added to a run: at most {worst:.3f} s (import + first call), budget {BUDGET_S:.1f} s "
          f"({worst / BUDGET_S:.1%} of it)")
    print(f"  baseline: making the {opts.candidates} synthetic traces took {trace_s:.3f} s")
    result = {"bench": "recording", "topology": BENCH_TOPOLOGY, "candidates": opts.candidates,
              "frames": opts.frames, "mcap_s": round(best["mcap"], 4), "rrd_s": round(best["rrd"], 4),
              "total_s": round(total, 4), "first_call_s": round(first, 4), "import_s": round(import_s, 4),
              "import_cold": cold, "added_s": round(worst, 4),
              "budget_s": BUDGET_S, "ratio_to_budget": round(worst / BUDGET_S, 4),
              "within_budget": worst <= BUDGET_S, "mcap_bytes": sizes["mcap"], "rrd_bytes": sizes["rrd"]}
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    try:
        bench_recording(sys.argv[1:])
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
