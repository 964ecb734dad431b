"""The shipped model files: each ``models/cand_<id>.xml`` must be the design that passed.

The replay's residuals validate the candidate arrays; the run also ships ``models/cand_<id>.xml``.
Each selected candidate's model file, when simgen wrote one, is checked too
(:func:`check_model_file`): its design fingerprint must be the one recomputed from
``candidates.npz`` (:func:`simgen.files.design_fingerprint`), and the file itself is compiled
and replayed (angles set by joint name, since MuJoCo's qpos order is depth-first) to the task
poses under the same tolerance. A file that fails either fails its candidate (exit 1);
``validation.json`` lists every checked file (``model_files.files``: path, fingerprints,
residuals, SHA-256 of the bytes, verdict) and the failures (``model_failures``, naming the file);
a ``cand_*.xml`` that names no stored candidate fails the run (:func:`stray_model_files`).
Recordings attach the bytes of the checked file.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from hands_kernel.candidates import Candidates
from hands_kernel.rundir import MODELS, RunDir
from synth import dq
from synth.task import Task
from validate.replayer import site_errors
from validate.report_files import ModelFailure, ModelFile
from validate.tolerance import Tolerance

if TYPE_CHECKING:  # for annotations only
    from synth.topology import Topology

__all__ = [
    "ShippedModels",
    "check_model_file",
    "check_shipped",
    "model_xml",
    "read_model_text",
    "stray_model_files",
]


def check_model_file(path: Path, text: str | None, task: Task, axes: npt.ArrayLike,
                     angles: np.ndarray, tol: Tolerance, expected_fingerprint: str) -> ModelFile:
    """Check one shipped model file against the candidate it is named after.

    (a) its design fingerprint (:func:`simgen.files.design_fingerprint`) must equal the one
    recomputed from ``candidates.npz``; (b) the file itself is compiled by MuJoCo, the
    candidate's ``angles`` ``(M, J)`` set joint by joint *by name* (``j<k>``: MuJoCo numbers
    qpos depth-first, not in joint-index order), and every fingertip site ``tip<i>`` is compared
    with the task poses under ``tol``, the same tolerance as the candidate's own residuals, so
    the file passes exactly when it is the design that passed. ``text``: the file's content
    (``None``: unreadable). Returns the record stored in validation.json (``problems``: one line
    each; empty when it passes; ``id`` and ``sha256`` left for the caller).
    """
    import mujoco

    from simgen.files import read_fingerprint

    rec = ModelFile(path=str(path), fingerprint=None, fingerprint_expected=expected_fingerprint,
                    fingerprint_matches=False, max_position_error=None, max_orientation_error=None,
                    problems=[], passed=False)
    if text is None:
        rec.problems.append(f"{path}: not readable as UTF-8 text")
        return rec
    fp = read_fingerprint(text)
    rec = dataclasses.replace(rec, fingerprint=fp, fingerprint_matches=fp == expected_fingerprint)
    if fp is None:
        rec.problems.append(f"{path}: carries no design fingerprint (custom text binary_hands.design)")
    elif fp != expected_fingerprint:
        rec.problems.append(f"{path}: design fingerprint {fp[:12]}... does not match the candidate's "
                            f"{expected_fingerprint[:12]}... (another design or another tool version)")
    try:
        m = mujoco.MjModel.from_xml_string(text)
    except ValueError as exc:
        rec.problems.append(f"{path}: MuJoCo does not compile it ({' '.join(str(exc).split())})")
        return rec
    J, b = task.topology.joint_count, task.fingertip_count
    JOINT, SITE = mujoco.mjtObj.mjOBJ_JOINT, mujoco.mjtObj.mjOBJ_SITE
    jids = [mujoco.mj_name2id(m, JOINT, f"j{k}") for k in range(J)]
    sids = [mujoco.mj_name2id(m, SITE, f"tip{i + 1}") for i in range(b)]
    missing = ([f"joint j{k}" for k, q in enumerate(jids) if q < 0]
               + [f"site tip{i + 1}" for i, q in enumerate(sids) if q < 0])
    if missing:
        rec.problems.append(f"{path}: has no {', '.join(missing[:4])} (the task's hand has {J} joints, {b} fingertips)")
        return rec
    if m.njnt != J or any(m.jnt_type[q] != mujoco.mjtJoint.mjJNT_HINGE for q in jids):
        rec.problems.append(f"{path}: has {m.njnt} joints, not the task hand's {J} hinges")
        return rec
    adr = np.asarray(m.jnt_qposadr[jids], dtype=int)
    d = mujoco.MjData(m)
    M = task.position_count
    raw = np.empty((M, b, 12))
    for k in range(M):
        d.qpos[:] = m.qpos0
        d.qpos[adr] = angles[k]
        mujoco.mj_kinematics(m, d)
        raw[k, :, :3] = d.site_xpos[sids]
        raw[k, :, 3:] = d.site_xmat[sids]
    tR, tt = dq.to_rotation_translation(np.swapaxes(task.poses, 0, 1))  # (M, b, 3, 3), (M, b, 3)
    pe, oe = site_errors(raw, tt, tR.reshape(tt.shape[:-1] + (9,)))  # (M, b)
    bad = np.argwhere((pe > tol.position) | (oe > tol.orientation))
    if bad.size:
        k, i = bad[0]
        rec.problems.append(
            f"{path}: its own replay misses fingertip {i + 1} at position {k + 1} (position error "
            f"{pe[k, i]:.3e}, tol {tol.position:.3g}; orientation error {oe[k, i]:.3e} rad, tol {tol.orientation:.3g})")
    # The task's poses it shows (sites target<i>_<k>, world frame) must be the task's too.
    tids = np.array([[mujoco.mj_name2id(m, SITE, f"target{i + 1}_{k + 1}") for k in range(M)] for i in range(b)])
    if (tids < 0).any():
        i, k = np.argwhere(tids < 0)[0]
        rec.problems.append(f"{path}: has no site target{i + 1}_{k + 1} (the task pose it shows)")
    else:
        d.qpos[:] = m.qpos0
        mujoco.mj_kinematics(m, d)
        raw_t = np.concatenate([d.site_xpos[tids.T.ravel()], d.site_xmat[tids.T.ravel()]], axis=1).reshape(M, b, 12)
        pt, ot = site_errors(raw_t, tt, tR.reshape(tt.shape[:-1] + (9,)))
        moved = np.argwhere((pt > tol.position) | (ot > tol.orientation))
        if moved.size:
            k, i = moved[0]
            rec.problems.append(f"{path}: its site target{i + 1}_{k + 1} is not the task's pose (moved by "
                                f"{pt[k, i]:.3e}, {ot[k, i]:.3e} rad)")
    return dataclasses.replace(rec, max_position_error=float(pe.max()), max_orientation_error=float(oe.max()),
                               passed=not rec.problems)


@dataclass(frozen=True)
class ShippedModels:
    """The checked model files of a selection, keyed by candidate row: the record (with ``id``
    and ``sha256``) and the text that was checked (``None``: not UTF-8); ``stray``: files that
    name no stored candidate."""

    files: dict[int, ModelFile]
    texts: dict[int, str | None]
    stray: list[ModelFailure]

    def failures(self) -> list[ModelFailure]:
        """Every failing file: the checked ones in row order, then the stray ones."""
        return [ModelFailure(f.id, f.path, list(f.problems)) for f in self.files.values() if not f.passed] + self.stray


def check_shipped(run_dir: str | Path, task: Task, cands: Candidates, rows: npt.ArrayLike,
                  tol: Tolerance) -> ShippedModels:
    """Check every selected candidate's ``models/cand_<id>.xml`` that exists, and look for stray files."""
    from simgen.files import design_fingerprint

    run_dir = Path(run_dir)
    rd = RunDir(run_dir)
    rows_l = np.asarray(rows, dtype=int).tolist()
    # One listing of the models folder instead of a path and a stat per selected candidate:
    # a run ships a handful of models for up to 65,536 candidates.
    present = _model_files(run_dir)
    linked = os.path.islink(run_dir / MODELS)  # every file in it is reached through the link
    files: dict[int, ModelFile] = {}
    texts: dict[int, str | None] = {}
    if present:
        ids_l = cands.ids.tolist()
        for r in rows_l:
            cid = ids_l[r]
            if cid not in present:
                continue
            path = rd.model_path(cid, cands.candidate_count)
            if not os.path.lexists(path):
                continue
            axes, angles = cands.axes_of([r])
            expected = design_fingerprint(axes[0], angles[0], task.topology.notation, task.content_hash)
            rel = path.relative_to(run_dir)
            kind = "a symbolic link" if path.is_symlink() or linked else "a directory" if path.is_dir() else \
                None if path.is_file() else "not a regular file"
            if kind is not None:
                # What ships is a file of the run: never a model generated on the spot in its place.
                files[r] = ModelFile(str(rel), None, expected, False, None, None,
                                     [f"{rel}: is {kind}, not the model file simgen wrote"], False, id=cid)
                texts[r] = None
                continue
            data, text = read_model_text(path)
            # Named relative to the run directory: validation.json then reads the same wherever the
            # run lives (sweeps compare digests of it across directories).
            rec = check_model_file(path.relative_to(run_dir), text, task, axes[0], angles[0], tol, expected)
            files[r] = dataclasses.replace(rec, id=cid, sha256=hashlib.sha256(data).hexdigest())
            texts[r] = text
    return ShippedModels(files, texts, stray_model_files(run_dir, cands))


def _model_files(run_dir: Path) -> set[int]:
    """Ids named by the ``models/cand_<digits>.xml`` entries of the run (a superset of the
    files to check: the exact name and kind are checked per hit)."""
    folder = run_dir / MODELS
    if not folder.is_dir():
        return set()
    out = set()
    for f in folder.iterdir():
        m = re.fullmatch(r"cand_(\d+)\.xml", f.name)
        if m:
            out.add(int(m.group(1)))
    return out


def stray_model_files(run_dir: str | Path, cands: Candidates) -> list[ModelFailure]:
    """Model files that belong to no stored candidate (a name simgen never writes for this run)."""
    folder = Path(run_dir) / MODELS
    if not folder.is_dir():
        return []
    stored = set(cands.ids.tolist())
    out = []
    for f in sorted(folder.glob("cand_*.xml")):
        m = re.fullmatch(r"cand_(\d+)\.xml", f.name)
        cid = int(m.group(1)) if m else None
        if cid is None or cid not in stored or RunDir(Path(run_dir)).model_path(cid, cands.candidate_count) != f:
            rel = f.relative_to(run_dir)
            out.append(ModelFailure(cid, str(rel), [f"{rel}: names no stored candidate of {Path(cands.source).name}"]))
    return out


def read_model_text(path: Path) -> tuple[bytes, str | None]:
    """The file's bytes and its text (``None`` where it is not UTF-8)."""
    data = path.read_bytes()
    try:
        return data, data.decode("utf-8")
    except UnicodeDecodeError:
        return data, None


def model_xml(run_dir: str | Path | None, cid: int, candidate_count: int, topo: Topology,
              axes: npt.ArrayLike, task: Task) -> str:
    """The candidate's MJCF: ``models/cand_<id>.xml`` when simgen wrote it, else generated now."""
    if run_dir is not None:
        path = RunDir(Path(run_dir)).model_path(cid, candidate_count)
        if path.exists():
            return path.read_text()
    import simgen

    return simgen.model_xml(topo, axes, task.reference_poses, task.poses, name=f"cand_{cid}")
