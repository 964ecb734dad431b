"""The candidates file ``candidates.npz``: synth's output, simgen's and validate's input.

Two layouts are read; synth writes the compact one.

**Compact** (``format == "binary-hands-candidates/2"``): what the synthesis shares is stored
once. The joints are split into ``K`` groups (the stage solution tables: the two subtree tables
below the first split, the first split's own pair, the wrist's pair); table ``k`` holds
``n_k`` rows of its joints' lines and angles, and ``index[i, k]`` picks candidate ``i``'s row of
table ``k``. A candidate's axes and angles are the gather of its rows, materialised on demand
(:attr:`Candidates.axes`, :attr:`Candidates.angles`, :meth:`Candidates.axes_of`).
``binary-hands export RUN --npz full.npz`` writes the flat layout below.

================================  ===================  =================================================
key                               shape / dtype        meaning
================================  ===================  =================================================
``format``                        ``()`` str           ``binary-hands-candidates/2``
``table_joints_<k>``              ``(J_k,)`` i8        joint indices of table ``k`` (every joint once)
``table_axes_<k>``                ``(n_k, J_k, 6)`` f8 lines of those joints at position 1
``table_angles_<k>``              ``(n_k, M, J_k)`` f8 their angles at each task position
``index``                         ``(N, K)`` i4/i8     row of each table that candidate ``i`` uses
``residual_position``             ``(M, b, N)`` f4     position-major (the exact zeros of position 1
``residual_orientation``          ``(M, b, N)`` f4     compress away); float32: a residual's digits
================================  ===================  =================================================

plus ``ids``, ``status``, ``rank``, ``metric_<name>``, ``stage_error_estimate``, ``topology``,
``task_hash``, ``candidate_count`` as below. The archive is deflated (level 1).

**Flat** (every candidate's arrays; written by ``export`` and by older versions):

================================  ===================  =================================================
key                               shape / dtype        meaning
================================  ===================  =================================================
``axes``                          ``(N, J, 6)`` f8     each joint's Plücker line ``(s, s0)`` at position 1
``angles``                        ``(N, M, J)`` f8     joint angles at each task position (row 0 is 0)
``ids``                           ``(N,)`` i8          candidate id: index in the full enumeration (u8
                                                       for a hand of more than 2^63 candidates, s = 6)
``status``                        ``(N,)`` i4          0 = verified; otherwise a :mod:`synth.rr` status
``residual_position``             ``(N, b, M)`` f8     FK position error per fingertip and position
``residual_orientation``          ``(N, b, M)`` f8     FK orientation error (radians)
``max_position_error``            ``(N,)`` f8          max of ``residual_position`` per candidate
``max_orientation_error``         ``(N,)`` f8          max of ``residual_orientation``
``rank``                          ``(N,)`` i8          0 = best by the ranking metric
``metric_<name>``                 ``(N,)`` f8          ranking metrics (see :mod:`synth.ranking`)
``topology``                      ``()`` str           canonical notation
``task_hash``                     ``()`` str           :attr:`synth.task.Task.content_hash`
``candidate_count``               ``()`` i8            number of candidates the enumeration has (a
                                                       decimal string beyond int64: 2^64 for s = 6)
``stage_error_estimate``          ``(N,)`` f8          largest RR error estimate among the candidate's
                                                       stages (:mod:`synth.rr`; per stage, not
                                                       propagated through the stages above it)
================================  ===================  =================================================

Stored candidates are in rank order (``rank == arange(N)``).
"""

from __future__ import annotations

import hashlib
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from hands_kernel.errors import InputError
from hands_kernel.fileio import write_npz
from hands_kernel.npzfields import I64, count_field, describe, float_field, id_array, int_field, text_field
from hands_kernel.zipwrite import read_npz, write_npz_deflated

__all__ = ["Candidates", "CandidateTables", "load_candidates", "save_candidates", "save_flat", "COMPACT_FORMAT"]

COMPACT_FORMAT = "binary-hands-candidates/2"
#: Candidates per block of :meth:`CandidateTables.materialise`.
_BLOCK = 4096
_REQUIRED = ("axes", "angles")


@dataclass(frozen=True, eq=False)
class CandidateTables:
    """Stage solution tables and the index tuple of every candidate (see the module docstring)."""

    joints: tuple[np.ndarray, ...]  # K arrays (J_k,)
    axes: tuple[np.ndarray, ...]  # K arrays (n_k, J_k, 6)
    angles: tuple[np.ndarray, ...]  # K arrays (n_k, M, J_k)
    index: np.ndarray  # (N, K)

    @property
    def joint_count(self) -> int:
        return int(sum(j.size for j in self.joints))

    @property
    def position_count(self) -> int:
        return int(self.angles[0].shape[1])

    def select(self, rows: npt.ArrayLike) -> CandidateTables:
        return CandidateTables(self.joints, self.axes, self.angles, self.index[np.asarray(rows, dtype=int)])

    def materialise(self, rows: npt.ArrayLike | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Flat ``(axes (n, J, 6), angles (n, M, J))`` of candidates ``rows`` (all by default)."""
        idx = self.index if rows is None else self.index[np.asarray(rows, dtype=int)]
        n, J, M = idx.shape[0], self.joint_count, self.position_count
        axes, angles = np.empty((n, J, 6)), np.empty((n, M, J))
        order = np.argsort(np.concatenate(self.joints), kind="stable")
        reorder = not np.array_equal(order, np.arange(order.size))
        # In blocks of candidates: the gathered block stays in cache for its reorder (the whole
        # s = 4 run at once is ~8x slower, bound by memory traffic of two full-size passes).
        for s in range(0, n, _BLOCK):
            e = min(n, s + _BLOCK)
            self._gather(idx[s:e], order if reorder else None, axes[s:e], angles[s:e])
        return axes, angles

    def _gather(self, idx, order, axes_out, angles_out) -> None:
        # Gather each table's rows side by side, then one reorder into joint order: a scatter
        # into non-contiguous joint columns per table is several times slower.
        n = idx.shape[0]
        axes = axes_out if order is None else np.empty(axes_out.shape)
        angles = angles_out if order is None else np.empty(angles_out.shape)
        off = 0
        for k, j in enumerate(self.joints):
            axes[:, off:off + j.size] = self.axes[k][idx[:, k]]
            angles[:, :, off:off + j.size] = self.angles[k][idx[:, k]]
            off += j.size
        if order is not None and n:
            np.take(axes, order, axis=1, out=axes_out, mode="clip")  # valid indices: no buffered check
            np.take(angles, order, axis=2, out=angles_out, mode="clip")

    def compacted(self) -> CandidateTables:
        """The same candidates with only the table rows they use (kept in row order, renumbered)."""
        axes, angles, cols = [], [], []
        for k in range(len(self.joints)):
            # A mark per row instead of np.unique's sort (the same rows and numbers): a table
            # of every candidate's wrist (65,536 rows for s = 4) is usually used whole.
            col = self.index[:, k]
            used = np.zeros(self.axes[k].shape[0], dtype=bool)
            used[col] = True
            if used.all():
                axes.append(self.axes[k])
                angles.append(self.angles[k])
                cols.append(col)
                continue
            renumber = np.cumsum(used) - 1
            axes.append(self.axes[k][used])
            angles.append(self.angles[k][used])
            cols.append(renumber[col])
        index = np.stack(cols, axis=1) if cols else self.index
        return CandidateTables(self.joints, tuple(axes), tuple(angles), index)


class Candidates:
    """Stored candidates. ``axes``/``angles`` are flat arrays, or materialised on first use from
    ``tables`` (:class:`CandidateTables`) when given that instead."""

    def __init__(self, axes=None, angles=None, ids=None, status=None, residual_position=None,
                 residual_orientation=None, rank=None, metrics=None, topology: str = "", task_hash: str = "",
                 candidate_count: int = 0, source: str = "<memory>", stage_error_estimate=None,
                 tables: CandidateTables | None = None):
        if (axes is None) != (angles is None) or (axes is None and tables is None):
            raise ValueError("Candidates needs axes and angles, or tables")
        self._axes, self._angles, self.tables = axes, angles, tables
        self.ids, self.status = ids, status
        self.residual_position, self.residual_orientation = residual_position, residual_orientation
        self.rank, self.metrics = rank, metrics if metrics is not None else {}
        self.topology, self.task_hash, self.candidate_count = topology, task_hash, candidate_count
        self.source, self.stage_error_estimate = source, stage_error_estimate

    def _table_source(self) -> CandidateTables:
        # __init__ guarantees tables whenever the flat arrays are absent.
        assert self.tables is not None
        return self.tables

    def _materialise(self) -> tuple[np.ndarray, np.ndarray]:
        if self._axes is None or self._angles is None:
            self._axes, self._angles = self._table_source().materialise()
        return self._axes, self._angles

    @property
    def axes(self) -> np.ndarray:
        return self._materialise()[0]

    @property
    def angles(self) -> np.ndarray:
        return self._materialise()[1]

    def axes_of(self, rows: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """``(axes, angles)`` of ``rows`` only, without materialising every candidate."""
        r = np.asarray(rows, dtype=int)
        if self._axes is not None and self._angles is not None:
            return self._axes[r], self._angles[r]
        return self._table_source().materialise(r)

    @property
    def joint_count(self) -> int:
        return self._axes.shape[1] if self._axes is not None else self._table_source().joint_count

    @property
    def position_count(self) -> int:
        if self._angles is not None:
            return self._angles.shape[1]
        return self._table_source().position_count

    @property
    def count(self) -> int:
        return int(self.ids.shape[0])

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

    def select(self, rows: npt.ArrayLike) -> Candidates:
        rows = np.asarray(rows, dtype=int)
        flat = self._axes is not None
        return Candidates(
            self._axes[rows] if flat else None, self._angles[rows] if flat else None, self.ids[rows],
            self.status[rows], self.residual_position[rows], self.residual_orientation[rows], self.rank[rows],
            {k: v[rows] for k, v in self.metrics.items()}, self.topology, self.task_hash,
            self.candidate_count, self.source,
            None if self.stage_error_estimate is None else self.stage_error_estimate[rows],
            tables=None if self.tables is None else self.tables.select(rows),
        )


def _id_summary(ids) -> str:
    ids = np.asarray(ids)
    if ids.size == 0:
        return "none"
    if ids.size <= 8:
        return ",".join(str(int(i)) for i in np.sort(ids))
    return f"{ids.size} ids from {int(ids.min())} to {int(ids.max())}"


def _common(c: Candidates) -> dict:
    arrays = dict(
        ids=id_array(c.ids), status=np.asarray(c.status, dtype=np.int32),
        rank=np.asarray(c.rank, dtype=np.int64), topology=np.array(c.topology), task_hash=np.array(c.task_hash),
        # 2^64 (s = 6) fits no integer dtype: written as its decimal digits there.
        candidate_count=(np.array(c.candidate_count, dtype=np.int64) if c.candidate_count <= I64
                         else np.array(str(c.candidate_count))),
    )
    for k, v in c.metrics.items():
        arrays[f"metric_{k}"] = v
    if c.stage_error_estimate is not None:
        arrays["stage_error_estimate"] = c.stage_error_estimate
    return arrays


def save_flat(path: str | Path, c: Candidates) -> None:
    """The flat layout: every candidate's arrays in float64 (``export``, and candidates without tables)."""
    write_npz(path, axes=c.axes, angles=c.angles, residual_position=c.residual_position,
              residual_orientation=c.residual_orientation, max_position_error=c.max_position_error,
              max_orientation_error=c.max_orientation_error, **_common(c))


def save_candidates(path: str | Path, c: Candidates) -> None:
    """The compact layout when ``c`` has tables (synth's output), the flat one otherwise."""
    if c.tables is None:
        save_flat(path, c)
        return
    t = c.tables.compacted()
    arrays = _common(c)
    arrays["format"] = np.array(COMPACT_FORMAT)
    for k in range(len(t.joints)):
        arrays[f"table_joints_{k}"] = np.asarray(t.joints[k], dtype=np.int64)
        arrays[f"table_axes_{k}"] = t.axes[k]
        arrays[f"table_angles_{k}"] = t.angles[k]
    small = t.index.size == 0 or int(t.index.max()) < np.iinfo(np.int32).max
    arrays["index"] = t.index.astype(np.int32 if small else np.int64)
    # Residuals are round-off figures (1e-16..1e-9 of the task's scale): float32's 7 digits keep
    # every digit anyone reads of them, and position-major order puts position 1's exact zeros
    # in one run that deflate removes.
    for name in ("residual_position", "residual_orientation"):
        arrays[name] = np.ascontiguousarray(
            np.asarray(getattr(c, name), dtype=np.float32).transpose(2, 1, 0))
    write_npz_deflated(path, arrays)
    _remember(Path(path), arrays)


def _remember(path: Path, arrays: dict) -> None:
    """Let the next read of the file just written skip inflating it (:data:`_LAST`): ``np.load``
    returns exactly these arrays for C-ordered ones (it keeps each array's dtype and shape)."""
    if all(np.asanyarray(a).flags.c_contiguous for a in arrays.values()):
        _LAST["file"] = (hashlib.sha256(path.read_bytes()).digest(),
                         {k: np.array(a, copy=True) for k, a in arrays.items()})


#: The arrays of the last candidates file read, by the SHA-256 of its bytes: a run's stages
#: (models, validation, physics) each load the same file, and inflating it again costs several
#: times more than hashing its bytes. Callers get copies: nothing read is shared.
_LAST: dict[str, tuple[bytes, dict]] = {}


def _read(path: Path) -> dict:
    try:
        raw = path.read_bytes()
        digest = hashlib.sha256(raw).digest()
        hit = _LAST.get("file")
        if hit is None or hit[0] != digest:
            hit = (digest, read_npz(raw))
            _LAST["file"] = hit
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise InputError(f"{path}: not a readable candidates file ({exc})") from None
    return {k: v.copy() for k, v in hit[1].items()}


def load_candidates(path: str | Path) -> Candidates:
    """Read and check ``candidates.npz`` (or a run directory holding one), compact or flat."""
    path = Path(path)
    if path.is_dir():
        path = path / "candidates.npz"
    if not path.exists():
        raise InputError(f"{path}: candidates file not found (run `python -m synth solve` first)")
    data = _read(path)
    if "format" in data:
        mixed = [k for k in _REQUIRED if k in data]
        if mixed:
            raise InputError(f"{path}: holds the compact tables ('format') and the flat '{mixed[0]}' too: "
                             f"one layout per file")
        fmt = text_field(path, data, "format")
        if fmt != COMPACT_FORMAT:
            raise InputError(f"{path}: field 'format': {fmt!r} is not a known candidates format "
                             f"(this version reads {COMPACT_FORMAT!r} and the flat layout)")
        tables = _tables(path, data)
        N, J, M = tables.index.shape[0], tables.joint_count, tables.position_count
        axes = angles = None
        t_axes = tables.axes
        for name in ("residual_position", "residual_orientation"):
            if name in data:
                a = float_field(path, data, name, 3)
                if a.shape[2] != N:
                    raise InputError(
                        f"{path}: field '{name}': expected shape (M, b, {N}), got {a.shape}")
                data[name] = np.ascontiguousarray(a.transpose(2, 1, 0))
    else:
        for name in _REQUIRED:
            if name not in data:
                raise InputError(f"{path}: missing array '{name}'")
        tables = None
        axes = float_field(path, data, "axes", 3)
        angles = float_field(path, data, "angles", 3)
        if axes.shape[2] != 6:
            raise InputError(f"{path}: 'axes' must have shape (N, J, 6), has {axes.shape}")
        N, J = axes.shape[:2]
        if angles.shape[0] != N or angles.shape[2] != J:
            raise InputError(f"{path}: 'angles' must have shape ({N}, M, {J}), has {angles.shape}")
        M = angles.shape[1]
        bad = ~np.isfinite(axes).all(axis=(1, 2)) | ~np.isfinite(angles).all(axis=(1, 2))
        if bad.any():
            raise InputError(f"{path}: candidate row {int(np.flatnonzero(bad)[0])} holds NaN or infinite numbers")
        t_axes = (axes,)
    for k, ax in enumerate(t_axes):
        norms = np.linalg.norm(ax[..., :3], axis=-1)
        if (np.abs(norms - 1.0) > 1e-6).any():
            r, j = np.argwhere(np.abs(norms - 1.0) > 1e-6)[0]
            where = f"candidate row {r} joint {j}" if tables is None else f"table {k} row {r} column {j}"
            raise InputError(f"{path}: {where}: axis direction has length {norms[r, j]:.6g}, not 1")
    ids = int_field(path, data, "ids", (N,), np.arange(N), unsigned=True)
    if ids.dtype.kind == "i" and (ids < 0).any():
        raise InputError(f"{path}: field 'ids': negative id {int(ids[ids < 0][0])}")
    uniq, counts = np.unique(ids, return_counts=True)
    if (counts > 1).any():
        raise InputError(f"{path}: field 'ids': id {int(uniq[counts > 1][0])} appears {int(counts.max())} times")
    status = int_field(path, data, "status", (N,), np.zeros(N, np.int64))
    rank = int_field(path, data, "rank", (N,), np.arange(N))
    b = 0
    if "residual_position" in data:
        rp = float_field(path, data, "residual_position", 3)
        b = rp.shape[1]
    shape_r = (N, b, M)
    residual_position = float_field(path, data, "residual_position", 3, shape_r, np.zeros(shape_r))
    residual_orientation = float_field(path, data, "residual_orientation", 3, shape_r, np.zeros(shape_r))
    metrics = {k[len("metric_"):]: float_field(path, data, k, 1, (N,), allow_nonfinite=True)
               for k in data if k.startswith("metric_")}
    stage = (float_field(path, data, "stage_error_estimate", 1, (N,), allow_nonfinite=True)
             if "stage_error_estimate" in data else None)
    topology = text_field(path, data, "topology")
    task_hash = text_field(path, data, "task_hash")
    candidate_count = count_field(path, data, N)
    if candidate_count < N:
        raise InputError(f"{path}: field 'candidate_count': {candidate_count} is smaller than the {N} "
                         "stored candidates")
    return Candidates(
        axes=axes, angles=angles, tables=tables, ids=ids, status=status.astype(np.int32),
        residual_position=residual_position, residual_orientation=residual_orientation,
        rank=rank, metrics=metrics, topology=topology, task_hash=task_hash,
        candidate_count=candidate_count, source=str(path), stage_error_estimate=stage,
    )




def _tables(path, data) -> CandidateTables:
    K = 0
    while f"table_joints_{K}" in data:
        K += 1
    if K == 0:
        raise InputError(f"{path}: missing array 'table_joints_0'")
    joints: list[np.ndarray] = []
    axes: list[np.ndarray] = []
    angles: list[np.ndarray] = []
    for k in range(K):
        j = int_field(path, data, f"table_joints_{k}", data[f"table_joints_{k}"].shape, None)
        for key in (f"table_axes_{k}", f"table_angles_{k}"):
            if key not in data:
                raise InputError(f"{path}: missing array '{key}'")
        a = float_field(path, data, f"table_axes_{k}", 3)
        q = float_field(path, data, f"table_angles_{k}", 3)
        if j.ndim != 1 or a.shape[1:] != (j.size, 6) or q.shape[0] != a.shape[0] or q.shape[2] != j.size:
            raise InputError(f"{path}: table {k}: joints {j.shape}, axes {a.shape} and angles {q.shape} "
                             f"do not fit together (expected (J_k,), (n_k, J_k, 6), (n_k, M, J_k))")
        if angles and q.shape[1] != angles[0].shape[1]:
            raise InputError(f"{path}: table {k}: angles for {q.shape[1]} positions, table 0 has "
                             f"{angles[0].shape[1]}")
        joints.append(j)
        axes.append(a)
        angles.append(q)
    allj = np.concatenate(joints)
    if not np.array_equal(np.sort(allj), np.arange(allj.size)):
        raise InputError(f"{path}: the tables' joints {sorted(allj.tolist())} are not every joint 0..J-1 once")
    if "index" not in data:
        raise InputError(f"{path}: missing array 'index'")
    idx = data["index"]
    if idx.dtype.kind not in "iu" or idx.ndim != 2 or idx.shape[1] != K:
        raise InputError(f"{path}: field 'index': expected integers of shape (N, {K}), got {describe(idx)}")
    idx = idx.astype(np.int64)
    for k in range(K):
        col = idx[:, k]
        if col.size and (col.min() < 0 or col.max() >= axes[k].shape[0]):
            bad = int(col[(col < 0) | (col >= axes[k].shape[0])][0])
            raise InputError(f"{path}: field 'index': row {bad} of table {k} does not exist "
                             f"(it has {axes[k].shape[0]} rows)")
    return CandidateTables(tuple(joints), tuple(axes), tuple(angles), idx)
