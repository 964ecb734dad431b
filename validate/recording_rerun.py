"""``recording.rrd`` for rerun (``rerun-sdk``), with a default blueprint.

Entity tree (``/`` is the world, right-handed with z up: ``ViewCoordinates.RIGHT_HAND_Z_UP``):

- ``/cand_<id>/bodies/<body>``: ``Transform3D`` over the motion (the body's world pose),
  with ``joint_axes`` (``Arrows3D``, one arrow per joint the body carries, centred on its
  anchor) and ``links`` (``LineStrips3D``, the common normals) below it, static, in its frame;
- ``/cand_<id>/fingertips/<name>``: ``Transform3D`` over the motion and ``TransformAxes3D``;
- ``/cand_<id>/targets/<name>/<k>``: static ``Transform3D`` + ``TransformAxes3D`` of the target
  of task position ``k`` (from 1);
- ``/cand_<id>/residuals/distance_to_target``: ``Scalars``, one series per fingertip;
  ``/cand_<id>/residuals/position_error`` and ``.../orientation_error``: ``Scalars`` at the
  frames where each task position is reached.

Timelines: ``frame`` (sequence) and ``time`` (duration, seconds of the replay). Every series is
sent in columns (``send_columns``), one call per entity, not row by row. The default blueprint
shows a 3D view of the hands beside a time-series plot of the residuals.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from synth.fileio import atomic_path

from .recording import PreparedCandidate, flat_metadata

__all__ = ["write_rrd", "APPLICATION_ID", "blueprint", "screenshot"]

APPLICATION_ID = "binary_hands"

_COLORS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40),
           (148, 103, 189), (140, 86, 75), (227, 119, 194), (127, 127, 127)]
_AXIS_COLOR = (230, 190, 25)


def _xyzw(q: np.ndarray) -> np.ndarray:
    """rerun quaternions are (x, y, z, w); ours are scalar first."""
    return np.ascontiguousarray(q[..., [1, 2, 3, 0]])


def _part(name: str) -> str:
    return rr.escape_entity_path_part(name)


def blueprint(prepared: list[PreparedCandidate]) -> rrb.Blueprint:
    """A 3D view of every hand beside a plot of every candidate's residuals."""
    residuals = [f"/{c.name}/residuals/**" for c in prepared]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name="hands", origin="/", contents=["+ /**"] + [f"- {r}" for r in residuals]),
            rrb.TimeSeriesView(name="residuals", origin="/", contents=residuals),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline="time"),
        collapse_panels=False,
    )


def _log_candidate(rec: rr.RecordingStream, c: PreparedCandidate, color) -> None:
    tr = c.trace
    F = c.times.size
    index = [rr.TimeColumn("frame", sequence=np.arange(F)), rr.TimeColumn("time", duration=c.times)]
    root = f"/{c.name}"
    for i, body in enumerate(c.body_names):
        path = f"{root}/bodies/{_part(body)}"
        rec.send_columns(path, indexes=index, columns=rr.Transform3D.columns(
            translation=c.body_position[:, i], quaternion=_xyzw(c.body_quaternion[:, i])))
        arrows = c.joint_arrows.get(body, [])
        if arrows:
            L = c.arrow_length
            origins = np.array([o - 0.5 * L * d for _, o, d in arrows])
            vectors = np.array([L * d for _, _, d in arrows])
            rec.log(f"{path}/joint_axes", rr.Arrows3D(
                origins=origins, vectors=vectors, labels=[n for n, _, _ in arrows],
                colors=[_AXIS_COLOR], radii=[0.03 * L]), static=True)
        segs = c.link_segments.get(body)
        if segs is not None:
            rec.log(f"{path}/links", rr.LineStrips3D(segs, colors=[color], radii=[0.02 * c.arrow_length]),
                    static=True)
    for i, tip in enumerate(c.fingertip_names):
        path = f"{root}/fingertips/{_part(tip)}"
        rec.send_columns(path, indexes=index, columns=rr.Transform3D.columns(
            translation=c.fingertip_position[:, i], quaternion=_xyzw(c.fingertip_quaternion[:, i])))
        rec.log(path, rr.TransformAxes3D(c.axes_length), static=True)
        b, M = c.target_position.shape[:2]
        for m in range(M):
            rec.log(f"{root}/targets/{_part(tip)}/{m + 1}", rr.Transform3D(
                translation=c.target_position[i, m], quaternion=rr.Quaternion(xyzw=_xyzw(c.target_quaternion[i, m]))),
                rr.TransformAxes3D(0.6 * c.axes_length), static=True)

    names = [f"{c.name} {n}" for n in c.fingertip_names]
    res = f"{root}/residuals"
    rec.log(f"{res}/distance_to_target", rr.SeriesLines(names=names), static=True)
    rec.send_columns(f"{res}/distance_to_target", indexes=index,
                     columns=rr.Scalars.columns(scalars=np.asarray(tr.distance_to_target, np.float64)))
    frames = c.task_position_frames
    at = [rr.TimeColumn("frame", sequence=frames), rr.TimeColumn("time", duration=c.times[frames])]
    for field in ("position_error", "orientation_error"):
        rec.log(f"{res}/{field}", rr.SeriesPoints(names=[f"{n} {field}" for n in names]), static=True)
        rec.send_columns(f"{res}/{field}", indexes=at,
                         columns=rr.Scalars.columns(scalars=np.asarray(getattr(tr, field), np.float64)))


def write_rrd(path, prepared: list[PreparedCandidate], task, metadata: dict, *, recording_name: str = "") -> None:
    """Write the ``.rrd`` file at ``path`` (a fresh temporary file; the caller renames it)."""
    # A fresh recording id per file: rerun merges recordings that share one, and two runs of the
    # same task must stay apart when opened together.
    rec = rr.RecordingStream(APPLICATION_ID)
    try:
        rec.save(Path(path), default_blueprint=blueprint(prepared))
        if recording_name:
            rec.send_recording_name(recording_name)
        rec.send_property("binary_hands", rr.AnyValues(**flat_metadata(metadata)))
        rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for i, c in enumerate(prepared):
            _log_candidate(rec, c, _COLORS[i % len(_COLORS)])
    finally:
        # The file sink must be closed before the caller renames (or, on error, deletes) the file.
        rec.flush()
        rec.disconnect()


def screenshot(rrd_path, png_path, *, time_s: float | None = None, settle_s: float = 3.0,
               max_size: int | None = 1600) -> Path:
    """Save a PNG of ``rrd_path`` as rerun's viewer shows it with the default blueprint.

    Runs the viewer headless (``rerun.experimental.ViewerClient``, an experimental rerun API)
    and so needs a wgpu adapter: a GPU, or Mesa's software Vulkan driver (Debian package
    ``mesa-vulkan-drivers``, with ``WGPU_BACKEND=vulkan``). ``time_s``: the replay time shown
    (default: mid-way). ``settle_s``: seconds given to the viewer to load and draw. ``max_size``:
    the largest side of the image in pixels.
    Used to make the README's screenshot; raises ``RuntimeError`` where no renderer exists.
    """
    import socket
    import sys
    import time

    from rerun.experimental import ViewerClient

    rrd_path, png_path = Path(rrd_path).resolve(), Path(png_path).resolve()
    with socket.socket() as s:  # a free port: the viewer serves gRPC on it
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    exe = Path(sys.executable).parent / "rerun"
    viewer = ViewerClient.spawn(headless=True, port=port, hide_welcome_screen=True,
                                executable_path=str(exe) if exe.exists() else None)
    try:
        viewer.open(str(rrd_path))
        time.sleep(settle_s)
        if time_s is None:
            from rerun.chunk import RrdReader

            import pyarrow as pa

            ns = [t for c in RrdReader(str(rrd_path)).store().stream().collect().stream()
                  if "time" in c.timeline_names
                  for t in c.to_record_batch().column("time").cast(pa.int64()).to_pylist()]
            time_s = 0.5e-9 * max(ns) if ns else 0.0
        viewer.set_time("time", duration=float(time_s), play_state="paused")
        time.sleep(0.5 * settle_s)
        png = viewer.take_screenshot(max_size=max_size)
    finally:
        viewer.quit()
    with atomic_path(png_path, suffix=".png") as tmp:
        tmp.write_bytes(png)
    return png_path
