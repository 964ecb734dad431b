"""The smooth motion through a candidate's task positions, and the checks of its options.

Besides the task positions, candidates are replayed along a C2 cubic spline through their
angles (one spline per joint, task position ``k`` at phase ``k + 1``, clamped: zero joint
velocity at the first and last position). A joint angle is only defined modulo ``2 pi``; the
stored angles of consecutive positions may differ by up to ``2 pi``, and splining those raw
numbers would spin a joint almost a full turn between two positions. Each angle is therefore
replaced by the equivalent angle nearest the previous position's (difference wrapped to
``[-pi, pi)``); the joint reaches the same configuration, so the fingertip poses at the task
frames are unchanged (checked: ``task_frame_error``). Continuity check: the largest joint step
between consecutive frames must not exceed :data:`MOTION_STEP_FACTOR` ``* pi / frames``. For
three positions the clamped spline through wrapped differences (each at most ``pi``) moves a
joint at most ``1.5 pi`` per segment (worst case: both differences ``pi``, slope ``3/2 pi`` at the
middle knot), so a correct motion stays below ``1.5 pi / frames`` per frame plus sampling
error, while an unwrapped difference near ``2 pi`` gives slopes up to ``3 pi`` and fails.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from hands_kernel.errors import InputError
from hands_kernel.limits import LIMITS, MEMORY_BUDGET, check
from synth.kinematics import unwrap_angles
from synth.spline import clamped_spline
from synth.task import Task

__all__ = [
    "DEFAULT_FRAMES",
    "MAX_FRAMES",
    "MAX_TRACE_BYTES",
    "MOTION_STEP_FACTOR",
    "check_frames",
    "clamped_spline",
    "check_trace_budget",
    "motion_angles",
    "motion_step_bound",
    "unwrap_angles",
]

#: Frames per segment between consecutive task positions in the smooth motion.
DEFAULT_FRAMES = 30
#: Most frames per segment. The smooth motion is a display and continuity check: 10,000 frames
#: per segment is already a joint step of at most 1.5 pi / 10,000 rad (under 0.03 degrees) and
#: about three minutes of a 60 fps viewer per segment, so more buys nothing; without a bound
#: ``--frames 100000000`` asks for tens of GiB of trace arrays.
MAX_FRAMES = int(LIMITS["--frames"].hi or 0)
#: Most bytes the kept traces (recorded candidates) may take: a trace holds per frame every
#: body pose (8 floats), joint line and anchor (9) and fingertip arrays (about 30 per tip).
MAX_TRACE_BYTES = MEMORY_BUDGET
#: Largest joint step per frame, in units of ``pi / frames`` (see the module docstring).
MOTION_STEP_FACTOR = 2.0


def check_frames(frames: int) -> int:
    """``--frames``: an integer from 1 to :data:`MAX_FRAMES` (the limits table's row; :class:`InputError` otherwise)."""
    if isinstance(frames, bool) or not isinstance(frames, (int, np.integer)):
        raise InputError(f"--frames {frames!r}: expected an integer")
    return int(check("--frames", frames))


def check_trace_budget(task: Task, frames: int, kept: int) -> None:
    """``kept`` traces of ``frames`` per segment must fit :data:`MAX_TRACE_BYTES` (:class:`InputError`)."""
    F = (task.position_count - 1) * frames + 1
    J, b = task.topology.joint_count, task.fingertip_count
    per_trace = 8 * F * (8 * (J + 1) + 9 * J + 30 * b)
    if kept and per_trace * kept > MAX_TRACE_BYTES:
        raise InputError(f"--frames {frames} with --record-top {kept}: the recorded motions would take "
                         f"{per_trace * kept / 2**30:.1f} GiB (limit {MAX_TRACE_BYTES / 2**30:.0f} GiB); "
                         f"lower --frames or --record-top")


def motion_angles(angles: npt.ArrayLike, frames: int = DEFAULT_FRAMES,
                  unwrap: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint-space motion through the task positions' angles ``(M, J)``.

    Returns ``phase (F,)`` (task position ``k`` reached at phase ``k + 1``), ``qpos (F, J)`` and
    ``task_frame (F,)`` (0-based position index at those frames, -1 between), with
    ``F = (M - 1) * frames + 1``.
    """
    a = np.asarray(angles, float)
    M = a.shape[0]
    check_frames(frames)
    F = (M - 1) * frames + 1
    phase = 1.0 + np.arange(F) / frames
    task_frame = np.full(F, -1, dtype=int)
    task_frame[::frames] = np.arange(M)
    u = unwrap_angles(a) if unwrap else a
    if M == 1:
        return phase, u.copy(), task_frame
    qpos = clamped_spline(u, phase - 1.0)
    qpos[::frames] = u  # exactly the (unwrapped) task angles at the task frames
    return phase, qpos, task_frame


def motion_step_bound(frames: int) -> float:
    """Largest joint step (rad) a continuous motion of ``frames`` per segment may take."""
    return MOTION_STEP_FACTOR * np.pi / frames
