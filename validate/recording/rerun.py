"""``recording.rrd`` for rerun (``rerun-sdk``), with a default blueprint.

Entity tree, one per candidate (``/`` is the world, right-handed with z up):

- ``/cand_<id>/hand/<b0>/<b1>/...``: the MJCF body tree; each body entity has its pose relative
  to its parent body (``Transform3D`` over the motion), so rerun composes the chain as MuJoCo
  does. Below each body, static in its frame: ``geometry`` (``Capsules3D``, spheres as capsules of length 0,
  and ``Cylinders3D``), the MJCF geoms (simgen's layout) coloured by finger, and per fingertip
  ``tip_<name>``: its frame (``TransformAxes3D``) and a labelled point;
- ``/cand_<id>/base``: a box and label where the wrist is fixed to the world;
- ``/cand_<id>/targets``: every target frame (static): thin RGB arrows along the target
  frame's axes and a translucent point in the finger's colour labelled ``<name> @<k>`` (task
  position ``k`` from 1);
- ``/cand_<id>/residuals/log10_position_error`` and ``.../log10_orientation_error``: the task
  residuals as ``log10`` (rerun's plots have no log axis), one series per fingertip, at each
  task position (timelines ``frame``, ``time`` and ``task_position``);
- ``/cand_<id>/physics/...`` where physics figures are given: ``summary`` (``TextDocument``),
  ``holding_torque/j<k>`` and ``tracking_error/{position,orientation}`` series, and ``contacts``
  (``TextLog``, at the replay frame of each contact frame of physics.json and of the closest
  approach);
- ``/cand_<id>/log``: one ``TextLog`` (level ``ERROR``) per failure, at the frame where it happens.

Every length is in metres (transforms, geometry, residuals), as in the MCAP file.

The default blueprint has one tab per candidate, best (first) candidate active: a 3D view of
its hand beside its residual plots (and physics views when present); the others are one click
away.
"""

from __future__ import annotations

import errno
import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from hands_kernel.errors import InputError
from validate.recording.prepare import (
    PreparedCandidate,
    finger_color,
    flat_metadata,
    residual_floor,
)

if TYPE_CHECKING:  # for annotations only
    from synth.task import Task

__all__ = ["write_rrd", "APPLICATION_ID", "blueprint", "screenshot", "body_paths"]

APPLICATION_ID = "binary_hands"


def _xyzw(q: np.ndarray) -> np.ndarray:
    """rerun quaternions are (x, y, z, w); ours are scalar first."""
    return np.ascontiguousarray(np.asarray(q)[..., [1, 2, 3, 0]])


def _part(name: str) -> str:
    return rr.escape_entity_path_part(name)


def _rgb(c, a: float = 1.0):
    return [round(255 * c[0]), round(255 * c[1]), round(255 * c[2]), round(255 * a)]


def body_paths(c: PreparedCandidate) -> dict[str, str]:
    """Entity path of every body: its ancestors' names below ``/cand_<id>/hand``."""
    parent = dict(zip(c.body_names, c.body_parents))
    out: dict[str, str] = {}

    def path(n: str) -> str:
        if n not in out:
            p = parent.get(n, "world")
            out[n] = (f"/{c.name}/hand" if p == "world" else path(p)) + f"/{_part(n)}"
        return out[n]

    for n in c.body_names:
        path(n)
    return out


def _has_physics(c: PreparedCandidate) -> bool:
    return c.physics is not None


def blueprint(prepared: list[PreparedCandidate]) -> rrb.Blueprint:
    """One tab per candidate (the first, the best, active): its hand beside its residuals."""
    tabs = []
    for c in prepared:
        root = f"/{c.name}"
        plots: list[rrb.View]
        plots = [rrb.TimeSeriesView(name=f"{c.name} log10 position error (m)",
                                    origin=f"{root}/residuals/log10_position_error",
                                    plot_legend=rrb.PlotLegend(visible=False)),
                 rrb.TimeSeriesView(name=f"{c.name} log10 orientation error (rad)",
                                    origin=f"{root}/residuals/log10_orientation_error",
                                    plot_legend=rrb.PlotLegend(visible=False))]
        if _has_physics(c):
            plots += [rrb.TextDocumentView(name=f"{c.name} physics", origin=f"{root}/physics/summary"),
                      rrb.TimeSeriesView(name=f"{c.name} holding torque (N m)", origin=f"{root}/physics/holding_torque",
                                         plot_legend=rrb.PlotLegend(visible=False)),
                      rrb.TimeSeriesView(name=f"{c.name} tracking error", origin=f"{root}/physics/tracking_error",
                                         plot_legend=rrb.PlotLegend(visible=False))]
        hand = rrb.Spatial3DView(name=f"{c.name} hand", origin=root,
                                 contents=["+ $origin/**", "- $origin/residuals/**", "- $origin/physics/**"])
        tabs.append(rrb.Horizontal(hand, rrb.Vertical(*plots), column_shares=[3, 2], name=c.name))
    # Side panels collapsed: the tabs already switch candidates, and the hand gets the room;
    # the time panel's collapsed bar keeps the play controls.
    return rrb.Blueprint(rrb.Tabs(*tabs, active_tab=0), rrb.BlueprintPanel(state="collapsed"),
                         rrb.SelectionPanel(state="collapsed"), rrb.TimePanel(timeline="time", state="collapsed"))


def _log_shapes(rec: rr.RecordingStream, c: PreparedCandidate, paths: dict[str, str]) -> None:
    """One ``geometry`` entity per body: capsules (a sphere is a capsule of length 0) and cylinders."""
    by_body: dict[str, list] = {}
    for s in c.shapes:
        by_body.setdefault(s.body, []).append(s)
    for body, shapes in by_body.items():
        base = paths.get(body, f"/{c.name}/hand")
        caps = [s for s in shapes if s.type in ("capsule", "sphere")]
        cyls = [s for s in shapes if s.type == "cylinder"]
        parts: list[rr.Capsules3D | rr.Cylinders3D] = []
        if caps:
            # rerun's capsule runs from its translation along +z for ``length``; simgen's is centred.
            parts.append(rr.Capsules3D(
                lengths=[2 * s.half_length for s in caps], radii=[s.radius for s in caps],
                translations=[s.position - _z(s) * s.half_length for s in caps],
                quaternions=[rr.Quaternion(xyzw=_xyzw(s.quaternion)) for s in caps],
                colors=[_rgb(s.color) for s in caps], labels=[s.name for s in caps], show_labels=False,
                fill_mode=rr.components.FillMode.Solid))
        if cyls:
            parts.append(rr.Cylinders3D(
                lengths=[2 * s.half_length for s in cyls], radii=[s.radius for s in cyls],
                centers=[s.position for s in cyls],
                quaternions=[rr.Quaternion(xyzw=_xyzw(s.quaternion)) for s in cyls],
                colors=[_rgb(s.color) for s in cyls], labels=[s.name for s in cyls], show_labels=False,
                fill_mode=rr.components.FillMode.Solid))
        rec.log(f"{base}/geometry", *parts, static=True)


def _matrices(q) -> np.ndarray:
    w, x, y, z = np.moveaxis(np.asarray(q, np.float64), -1, 0)
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                     np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                     np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def _z(s) -> np.ndarray:
    w, x, y, z = s.quaternion
    return np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])


def _series(rec, path, index, values, names, colors) -> None:
    rec.log(path, rr.SeriesLines(names=names, colors=colors), rr.SeriesPoints(names=names, colors=colors,
                                                                             marker_sizes=[3.0] * len(names)),
            static=True)
    rec.send_columns(path, indexes=index, columns=rr.Scalars.columns(scalars=np.asarray(values, np.float64)))


def _log_physics(rec, c: PreparedCandidate, at, M: int) -> None:
    ph = c.physics
    if ph is None:  # callers log physics only where _has_physics(c)
        return
    root = f"/{c.name}/physics"
    lines = [f"# {c.name} physics", ""]
    for key in ("passed", "self_collision", "first_contact", "min_clearance", "peak_actuator_force"):
        if key in ph:
            lines.append(f"- **{key}**: {json.dumps(ph[key])}")
    rec.log(f"{root}/summary", rr.TextDocument("\n".join(lines), media_type=rr.MediaType.MARKDOWN), static=True)
    torque = np.asarray(ph.get("holding_torque", []), dtype=np.float64)
    if torque.ndim == 2 and torque.shape[0] == M and torque.shape[1]:
        names = list(c.trace.joint_names) if torque.shape[1] == len(c.trace.joint_names) else \
            [f"j{k}" for k in range(torque.shape[1])]
        _series(rec, f"{root}/holding_torque", at, torque, names, None)
    tracking = ph.get("tracking_error") or {}
    if isinstance(tracking, list):
        # physics.json's form: per task position, each fingertip's error ({"position": [b], ...}).
        for key in ("position", "orientation"):
            try:
                v = np.asarray([t[key] for t in tracking], dtype=np.float64)
            except (KeyError, TypeError, ValueError):
                continue
            if v.ndim == 2 and v.shape[0] == M and v.shape[1]:
                _series(rec, f"{root}/tracking_error/{key}", at, v, [f"tip{i + 1}" for i in range(v.shape[1])], None)
        return
    for key in ("position", "orientation"):
        v = np.asarray(tracking.get(key, []), dtype=np.float64)
        if v.ndim == 1 and v.size:
            idx = at if v.size == M else [rr.TimeColumn("physics_sample", sequence=np.arange(v.size))]
            _series(rec, f"{root}/tracking_error/{key}", idx, v[:, None], [key], None)


def _log_candidate(rec: rr.RecordingStream, c: PreparedCandidate, meta: dict) -> None:
    tr = c.trace
    F = c.times.size
    root = f"/{c.name}"
    index = [rr.TimeColumn("frame", sequence=np.arange(F)), rr.TimeColumn("time", duration=c.times)]
    rec.log(root, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    paths = body_paths(c)
    for i, body in enumerate(c.body_names):
        rec.send_columns(paths[body], indexes=index, columns=rr.Transform3D.columns(
            translation=c.body_local_position[:, i], quaternion=_xyzw(c.body_local_quaternion[:, i])))
    _log_shapes(rec, c, paths)
    L = c.length_scale
    rec.log(f"{root}/base", rr.Boxes3D(centers=[c.base_position],
                                       half_sizes=[[0.5 * c.base_size] * 2 + [0.1 * c.base_size]],
                                       colors=[[40, 40, 40, 255]], fill_mode=rr.components.FillMode.Solid,
                                       labels=["base"], show_labels=True), static=True)
    b, M = c.target_position.shape[:2]
    for i, tip in enumerate(c.fingertip_names):
        tip_body = c.fingertip_bodies[i]
        path = (paths[tip_body] if tip_body is not None else f"{root}/hand") + f"/tip_{_part(tip)}"
        rec.send_columns(path, indexes=index, columns=rr.Transform3D.columns(
            translation=c.fingertip_local_position[:, i], quaternion=_xyzw(c.fingertip_local_quaternion[:, i])))
        rec.log(path, rr.TransformAxes3D(c.axes_length),
                rr.Points3D([[0.0, 0.0, 0.0]], radii=[0.03 * L], colors=[_rgb(finger_color(i))], labels=[tip],
                            show_labels=True), static=True)
    # All targets in one entity: thin RGB arrows for each target frame and a translucent point
    # in the finger's colour, so that targets never look like the moving fingertip frames.
    tpos = c.target_position.reshape(-1, 3)
    R = _matrices(c.target_quaternion.reshape(-1, 4))  # (n, 3, 3), columns = frame axes
    la = 0.6 * c.axes_length
    rec.log(f"{root}/targets", rr.Arrows3D(
        origins=np.repeat(tpos, 3, axis=0), vectors=la * np.swapaxes(R, 1, 2).reshape(-1, 3),
        colors=[[230, 60, 60, 255], [60, 200, 60, 255], [60, 90, 230, 255]] * len(tpos), radii=[0.004 * L]),
        rr.Points3D(tpos, radii=[0.02 * L], colors=[_rgb(finger_color(i), 0.4) for i in range(b) for _ in range(M)],
                    labels=[f"{tip} @{m + 1}" for tip in c.fingertip_names for m in range(M)], show_labels=False),
        static=True)

    frames = c.task_position_frames
    at = [rr.TimeColumn("frame", sequence=frames), rr.TimeColumn("time", duration=c.times[frames]),
          rr.TimeColumn("task_position", sequence=np.arange(1, M + 1))]
    colors = [_rgb(finger_color(i)) for i in range(b)]
    floor = {"position_error": residual_floor(L), "orientation_error": residual_floor(1.0)}
    for field in ("position_error", "orientation_error"):
        v = np.asarray(c.position_error if field == "position_error" else tr.orientation_error, np.float64)
        # NaN (not measured) stays a gap; values below the floor are drawn at the floor.
        logv = np.where(np.isnan(v), np.nan, np.log10(np.maximum(np.nan_to_num(v, nan=1.0), floor[field])))
        _series(rec, f"{root}/residuals/log10_{field}", at, logv, list(c.fingertip_names), colors)
    if _has_physics(c):
        _log_physics(rec, c, at, M)
    _log_events(rec, c, meta)


def _log_events(rec: rr.RecordingStream, c: PreparedCandidate, meta: dict) -> None:
    """The contacts of physics.json and the failures, each a ``TextLog`` at its replay frame."""
    from validate.recording.events import contact_events, failure_events

    items = [(f, f"{c.name}/physics/contacts", json.dumps(msg), "INFO") for f, msg in contact_events(c, meta)]
    items += [(e.frame, f"{c.name}/log", e.message, "ERROR") for e in failure_events(c, meta)]
    for f, path, text, level in items:
        rec.set_time("frame", sequence=int(f))
        rec.set_time("time", duration=float(c.times[f]))
        rec.log(f"/{path}", rr.TextLog(text, level=level))
    rec.reset_time()


def write_rrd(path: str | Path, prepared: list[PreparedCandidate], task: Task, metadata: dict, *,
              recording_name: str = "") -> None:
    """Write the ``.rrd`` file at ``path`` (a fresh temporary file; the caller renames it)."""
    # A fresh recording id per file: rerun merges recordings that share one, and two runs of the
    # same task must stay apart when opened together.
    rec = rr.RecordingStream(APPLICATION_ID)
    try:
        rec.save(Path(path), default_blueprint=blueprint(prepared))
        if recording_name:
            rec.send_recording_name(recording_name)
        # drop_untyped_nones=True is AnyValues' default; naming it lets the type checker match the
        # unpacked metadata to **kwargs rather than to that flag.
        rec.send_property("binary_hands",
                          rr.AnyValues(drop_untyped_nones=True, **flat_metadata(metadata)))
        for c in prepared:
            tr = c.trace
            # The exact task residuals in metres (the plots hold log10 values, float32 transforms aside):
            # what validate.inspect reads back.
            phys = None if c.physics is None or "passed" not in c.physics else bool(c.physics["passed"])
            props = {"candidate_id": str(int(tr.candidate_id)),
                     "passed": json.dumps(bool(tr.passed) and phys is not False),
                     "validation_passed": json.dumps(bool(tr.passed)), "physics_passed": json.dumps(phys),
                     "fingertips": json.dumps(c.fingertip_names),
                     "position_error": json.dumps(np.asarray(c.position_error, float).tolist()),
                     "orientation_error": json.dumps(np.asarray(tr.orientation_error, float).tolist())}
            if c.physics is not None:
                props["physics"] = json.dumps(c.physics, allow_nan=True)
            if c.validation is not None:
                props["validation"] = json.dumps(c.validation, allow_nan=True)
            rec.send_property(c.name, rr.AnyValues(drop_untyped_nones=True, **props))
        rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for c in prepared:
            _log_candidate(rec, c, metadata)
    finally:
        # The file sink must be closed before the caller renames (or, on error, deletes) the file.
        # Bounded: after a failed write (a full disk) the SDK's file writer may be gone, and an
        # unbounded flush then waits for it for ever.
        rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
        rec.disconnect()
    if not Path(path).is_file() or Path(path).stat().st_size == 0:
        raise OSError(errno.EIO, "the rerun writer wrote nothing", str(path))


#: Seconds a recording's flush may take: writing an s = 4 run's recordings takes under 2 s.
FLUSH_TIMEOUT_S = 30.0


def screenshot(rrd_path: str | Path, *, time_s: float | None = None, settle_s: float = 3.0,
               max_size: int | None = 1600) -> bytes:
    """PNG bytes of ``rrd_path`` as rerun's viewer shows it with the default blueprint.

    Runs the viewer headless (``rerun.experimental.ViewerClient``, an experimental rerun API)
    and so needs a wgpu adapter: a GPU, or Mesa's software Vulkan driver (Debian package
    ``mesa-vulkan-drivers``, with ``WGPU_BACKEND=vulkan``). ``time_s``: the replay time shown
    (default: mid-way). ``settle_s``: seconds given to the viewer to load and draw. ``max_size``:
    the largest side of the image in pixels. Where no renderer exists the viewer dies (a Rust
    panic, its backtrace kept off the terminal): :class:`~hands_kernel.errors.InputError`, one
    line with the panic's message.
    """
    import socket
    import sys
    import time

    from rerun.experimental import ViewerClient

    from hands_kernel.stdio import captured_stderr

    rrd_path = Path(rrd_path).resolve()
    with socket.socket() as s:  # a free port: the viewer serves gRPC on it
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    exe = Path(sys.executable).parent / "rerun"
    # The viewer is a child process writing to descriptor 2: its log and, without a graphics
    # driver, its panic and backtrace go to the captured file, read for the one line.
    with captured_stderr() as log:
        try:
            viewer = ViewerClient.spawn(headless=True, port=port, hide_welcome_screen=True,
                                        executable_path=str(exe) if exe.exists() else None)
            try:
                viewer.open(str(rrd_path))
                time.sleep(settle_s)
                if time_s is None:
                    import pyarrow as pa
                    from rerun.chunk import RrdReader

                    ns = [t for c in RrdReader(str(rrd_path)).store().stream().collect().stream()
                          if "time" in c.timeline_names
                          for t in c.to_record_batch().column("time").cast(pa.int64()).to_pylist()]
                    time_s = 0.5e-9 * max(ns) if ns else 0.0
                viewer.set_time("time", duration=float(time_s), play_state="paused")
                time.sleep(0.5 * settle_s)
                png = viewer.take_screenshot(max_size=max_size)
            finally:
                viewer.quit()
            failure = None
        except Exception as exc:  # the viewer is gone (no adapter) or never answered
            failure = exc
    if failure is not None:
        panic = next((line.split("panicked at", 1)[1].strip(" :'") for line in log.lines() if "panicked at" in line),
                     None)
        raise InputError(f"{rrd_path}: the rerun viewer could not render ("
                         f"{panic or ' '.join(str(failure).split())[:160]}); install a Vulkan driver (Debian: "
                         f"mesa-vulkan-drivers) and set WGPU_BACKEND=vulkan") from None
    return bytes(png)
