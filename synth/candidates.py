"""The candidates file ``candidates.npz``: synth's output, simgen's and validate's input.

Arrays (``N`` stored candidates, ``J`` joints, ``M`` task positions, ``b`` fingertips):

================================  ===================  =================================================
key                               shape / dtype        meaning
================================  ===================  =================================================
``axes``                          ``(N, J, 6)`` f8     each joint's Plücker line ``(s, s0)`` at position 1
``angles``                        ``(N, M, J)`` f8     joint angles at each task position (row 0 is 0)
``ids``                           ``(N,)`` i8          candidate id: index in the full enumeration
``status``                        ``(N,)`` i4          0 = verified; otherwise a :mod:`synth.rr` status
``residual_position``             ``(N, b, M)`` f8     FK position error per fingertip and position
``residual_orientation``          ``(N, b, M)`` f8     FK orientation error (radians)
``max_position_error``            ``(N,)`` f8          max of ``residual_position`` per candidate
``max_orientation_error``         ``(N,)`` f8          max of ``residual_orientation``
``rank``                          ``(N,)`` i8          0 = best by the ranking metric
``metric_<name>``                 ``(N,)`` f8          ranking metrics (see :mod:`synth.ranking`)
``topology``                      ``()`` str           canonical notation
``task_hash``                     ``()`` str           :attr:`synth.task.Task.content_hash`
``candidate_count``               ``()`` i8            number of candidates the enumeration has
``stage_error_estimate``          ``(N,)`` f8          largest RR error estimate among the candidate's
                                                       stages (:mod:`synth.rr`; per stage, not
                                                       propagated through the stages above it)
================================  ===================  =================================================

Stored candidates are in rank order (``rank == arange(N)``).
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputError
from .fileio import write_npz

__all__ = ["Candidates", "load_candidates", "save_candidates"]


@dataclass(frozen=True, eq=False)
class Candidates:
    axes: np.ndarray
    angles: np.ndarray
    ids: np.ndarray
    status: np.ndarray
    residual_position: np.ndarray
    residual_orientation: np.ndarray
    rank: np.ndarray
    metrics: dict[str, np.ndarray]
    topology: str
    task_hash: str
    candidate_count: int
    source: str = field(default="<memory>")
    stage_error_estimate: np.ndarray | None = None

    @property
    def count(self) -> int:
        return self.axes.shape[0]

    @property
    def max_position_error(self) -> np.ndarray:
        return self.residual_position.reshape(self.count, -1).max(axis=1, initial=0.0)

    @property
    def max_orientation_error(self) -> np.ndarray:
        return self.residual_orientation.reshape(self.count, -1).max(axis=1, initial=0.0)

    def index_of(self, cid: int) -> int:
        """Row of candidate id ``cid``; :class:`InputError` if it is not stored."""
        hits = np.flatnonzero(self.ids == cid)
        if hits.size == 0:
            raise InputError(
                f"{self.source}: candidate id {cid} is not stored "
                f"(stored ids: {_id_summary(self.ids)})"
            )
        return int(hits[0])

    def select(self, rows) -> "Candidates":
        rows = np.asarray(rows, dtype=int)
        return Candidates(
            self.axes[rows], self.angles[rows], self.ids[rows], self.status[rows],
            self.residual_position[rows], self.residual_orientation[rows], self.rank[rows],
            {k: v[rows] for k, v in self.metrics.items()}, self.topology, self.task_hash,
            self.candidate_count, self.source,
            None if self.stage_error_estimate is None else self.stage_error_estimate[rows],
        )


def _id_summary(ids) -> str:
    ids = np.asarray(ids)
    if ids.size == 0:
        return "none"
    if ids.size <= 8:
        return ",".join(str(int(i)) for i in np.sort(ids))
    return f"{ids.size} ids from {int(ids.min())} to {int(ids.max())}"


def save_candidates(path, c: Candidates) -> None:
    arrays = dict(
        axes=c.axes, angles=c.angles, ids=c.ids.astype(np.int64), status=c.status.astype(np.int32),
        residual_position=c.residual_position, residual_orientation=c.residual_orientation,
        max_position_error=c.max_position_error, max_orientation_error=c.max_orientation_error,
        rank=c.rank.astype(np.int64), topology=np.array(c.topology), task_hash=np.array(c.task_hash),
        candidate_count=np.array(c.candidate_count, dtype=np.int64),
    )
    for k, v in c.metrics.items():
        arrays[f"metric_{k}"] = v
    if c.stage_error_estimate is not None:
        arrays["stage_error_estimate"] = c.stage_error_estimate
    write_npz(path, **arrays)


_REQUIRED = ("axes", "angles")


def load_candidates(path) -> Candidates:
    """Read and check ``candidates.npz`` (or a run directory holding one)."""
    path = Path(path)
    if path.is_dir():
        path = path / "candidates.npz"
    if not path.exists():
        raise InputError(f"{path}: candidates file not found (run `python -m synth solve` first)")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise InputError(f"{path}: not a readable candidates file ({exc})") from None
    for k in _REQUIRED:
        if k not in data:
            raise InputError(f"{path}: missing array '{k}'")
    axes, angles = np.asarray(data["axes"], float), np.asarray(data["angles"], float)
    if axes.ndim != 3 or axes.shape[2] != 6:
        raise InputError(f"{path}: 'axes' must have shape (N, J, 6), has {axes.shape}")
    N, J = axes.shape[:2]
    if angles.ndim != 3 or angles.shape[0] != N or angles.shape[2] != J:
        raise InputError(f"{path}: 'angles' must have shape ({N}, M, {J}), has {angles.shape}")
    M = angles.shape[1]
    bad = ~np.isfinite(axes).all(axis=(1, 2)) | ~np.isfinite(angles).all(axis=(1, 2))
    if bad.any():
        raise InputError(f"{path}: candidate row {int(np.flatnonzero(bad)[0])} holds NaN or infinite numbers")
    norms = np.linalg.norm(axes[..., :3], axis=-1)
    if (np.abs(norms - 1.0) > 1e-6).any():
        r, j = np.argwhere(np.abs(norms - 1.0) > 1e-6)[0]
        raise InputError(f"{path}: candidate row {r} joint {j}: axis direction has length {norms[r, j]:.6g}, not 1")
    ids = np.asarray(data.get("ids", np.arange(N)), dtype=np.int64)
    b = int(data["residual_position"].shape[1]) if "residual_position" in data else 0
    metrics = {k[len("metric_"):]: np.asarray(v, float) for k, v in data.items() if k.startswith("metric_")}
    return Candidates(
        axes=axes, angles=angles, ids=ids,
        status=np.asarray(data.get("status", np.zeros(N)), dtype=np.int32),
        residual_position=np.asarray(data.get("residual_position", np.zeros((N, b, M))), float),
        residual_orientation=np.asarray(data.get("residual_orientation", np.zeros((N, b, M))), float),
        rank=np.asarray(data.get("rank", np.arange(N)), dtype=np.int64),
        metrics=metrics,
        topology=str(data["topology"]) if "topology" in data else "",
        task_hash=str(data["task_hash"]) if "task_hash" in data else "",
        candidate_count=int(data.get("candidate_count", N)),
        source=str(path),
        stage_error_estimate=(np.asarray(data["stage_error_estimate"], float)
                              if "stage_error_estimate" in data else None),
    )
