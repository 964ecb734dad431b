"""Recorded-playback inspection: read a recording back and compare two of them.

:func:`inspect_recording` reads ``recording.mcap`` with the ``mcap`` reader (metadata records
and the ``/cand_<id>/task_residuals`` messages) or ``recording.rrd`` with rerun's reader
(``rerun.chunk.RrdReader``: the recording's properties), and returns what a regression job
needs from the recording alone: candidates, task hash, package versions, the residual table
(every fingertip at every task position) and the physics verdicts where recorded.

:func:`compare` sets two inspections side by side (a baseline and a new run): a changed
verdict, a candidate present in one only, a different task, or a residual grown beyond
``factor`` is a :class:`Difference`. ``python -m validate inspect A [B]`` prints
:func:`format_inspection` / :func:`format_comparison` and exits 1 on any difference.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hands_kernel.errors import InputError
from hands_kernel.fileio import MANIFEST, loads_json
from hands_kernel.rundir import RunDir
from validate.report import CandidateEntry

__all__ = ["CandidateRecord", "Inspection", "Difference", "Comparison", "inspect_recording", "compare",
           "format_inspection", "format_comparison", "inspection_json", "comparison_json", "DEFAULT_FACTOR",
           "NEGLIGIBLE"]

#: A residual may grow by this factor before ``inspect A B`` flags it (option ``--factor``).
DEFAULT_FACTOR = 10.0
#: Residuals below ``NEGLIGIBLE`` times the task's length scale (positions) or radians
#: (orientations) are treated as zero when comparing: exact designs replay with errors of
#: 1e-16..1e-13 that vary with the BLAS and the platform, far inside any tolerance, and a
#: factor between two such noise values means nothing.
NEGLIGIBLE = 1e-12


@dataclass(frozen=True)
class CandidateRecord:
    """One recorded candidate. ``position_error``, ``orientation_error``: ``(M, b)`` (task units,
    radians; NaN where not measured), measured along the recorded replay at the task frames;
    ``physics``, ``validation``: its ``physics.json`` / ``validation.json`` entries or ``None``.
    The verdict and the maxima are ``validation.json``'s where recorded (its batch replay can
    differ from the recorded motion's in the last digits), else the table's."""

    id: int
    name: str
    recorded_passed: bool | None
    position_error: np.ndarray
    orientation_error: np.ndarray
    physics: dict | None = None
    validation: CandidateEntry | None = None

    @property
    def passed(self) -> bool | None:
        if self.validation is not None:
            return self.validation.passed
        return self.recorded_passed

    @property
    def max_position_error(self) -> float:
        if self.validation is not None:
            return self.validation.max_position_error
        return _nanmax(self.position_error)

    @property
    def max_orientation_error(self) -> float:
        if self.validation is not None:
            return self.validation.max_orientation_error
        return _nanmax(self.orientation_error)

    @property
    def physics_passed(self) -> bool | None:
        if not self.physics or "passed" not in self.physics:
            return None
        return bool(self.physics["passed"])


@dataclass(frozen=True)
class Inspection:
    path: Path
    format: str  # "mcap" | "rrd"
    task_hash: str
    topology: str
    length_scale: float
    package_versions: dict[str, str]
    fingertips: list[str]
    candidates: list[CandidateRecord]
    metadata: dict[str, str] = field(default_factory=dict)

    def candidate(self, cid: int) -> CandidateRecord | None:
        return next((c for c in self.candidates if c.id == cid), None)


@dataclass(frozen=True)
class Difference:
    candidate: int | None  # None: the recording as a whole
    field: str
    baseline: object
    new: object
    message: str


@dataclass(frozen=True)
class Comparison:
    baseline: Inspection
    new: Inspection
    factor: float
    differences: list[Difference]

    @property
    def ok(self) -> bool:
        return not self.differences


def _nanmax(a: np.ndarray) -> float:
    a = np.asarray(a, float)
    return float(np.nanmax(a)) if a.size and np.any(np.isfinite(a)) else math.nan


def _table(rows: list[dict], fingertips: list[str], key: str) -> np.ndarray:
    return np.array([[math.nan if r[key].get(n) is None else float(r[key][n]) for n in fingertips] for r in rows],
                    dtype=np.float64).reshape(len(rows), len(fingertips))


def _json(path: Path, where: str, text: str | bytes) -> Any:
    if not isinstance(text, (str, bytes)):
        raise InputError(f"{path}: {where}: not JSON text ({type(text).__name__})")
    return loads_json(text, f"{path}: {where}")


def _entry(path: Path, where: str, text: str) -> CandidateEntry:
    """A recorded ``validation.json`` candidate entry, typed (:class:`InputError` if malformed)."""
    d = _json(path, where, text)
    try:
        return CandidateEntry.from_json(d)
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise InputError(f"{path}: {where}: not a validation.json candidate entry "
                         f"({type(exc).__name__}: {exc})") from None


def _read_mcap(path: Path) -> Inspection:
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            # The CRCs MCAP stores for every chunk and attachment: a flipped bit is found, not read.
            reader = make_reader(f, validate_crcs=True)
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            rows: dict[str, list[dict]] = {}
            for _, channel, message in reader.iter_messages(log_time_order=False):
                if channel.topic.endswith("/task_residuals"):
                    rows.setdefault(channel.topic.split("/")[1], []).append(
                        _json(path, f"message on {channel.topic}", message.data))
    except InputError:
        raise
    except Exception as exc:
        # Only the reader runs in this block: any error is its error on a damaged file (a record
        # that points nowhere, a length past the end, a bad compression stream, a CRC).
        raise InputError(f"{path}: not a readable MCAP file ({type(exc).__name__}: "
                         f"{' '.join(str(exc).split())[:120]})") from None
    if "binary_hands" not in metadata:
        raise InputError(f"{path}: metadata record 'binary_hands' missing: not a binary-hands recording")
    run = metadata["binary_hands"]
    ids = _json(path, "metadata binary_hands.candidate_ids", run.get("candidate_ids", "[]"))
    si = _metres_per_unit(path, run)
    names = [n for n, m in metadata.items() if n != "binary_hands" and "candidate_id" in m]
    cands, fingertips = [], []
    for name in names:
        m = metadata[name]
        fingertips = _json(path, f"metadata {name}.fingertips", m.get("fingertips", "[]"))
        got = sorted(rows.get(name, []), key=lambda r: r["task_position"])
        physics = _json(path, f"metadata {name}.physics", m["physics"]) if "physics" in m else None
        valid = _entry(path, f"metadata {name}.validation", m["validation"]) if "validation" in m else None
        cands.append(CandidateRecord(
            id=int(m["candidate_id"]), name=name,
            recorded_passed=_json(path, f"metadata {name}.passed", m.get("passed", "null")),
            position_error=_table(got, fingertips, "position_error") / si,
            orientation_error=_table(got, fingertips, "orientation_error"), physics=physics, validation=valid))
    order = {int(i): n for n, i in enumerate(ids)}
    cands.sort(key=lambda c: order.get(c.id, len(order)))
    return _inspection(path, "mcap", run, cands, fingertips)


def _read_rrd(path: Path) -> Inspection:
    from rerun.chunk import RrdReader

    from hands_kernel.stdio import captured_stderr

    # rerun's reader logs what it skips of a damaged file (Rust, on descriptor 2): the one line
    # the command prints says it instead.
    with captured_stderr():
        return _rrd_inspection(path, RrdReader)


def _rrd_inspection(path: Path, RrdReader) -> Inspection:
    try:
        store = RrdReader(str(path)).store().stream().collect()
        props: dict[str, dict[str, str]] = {}
        for chunk in store.stream():
            if not chunk.entity_path.startswith("/__properties/"):
                continue
            rb = chunk.to_record_batch()
            entry = props.setdefault(chunk.entity_path.split("/", 2)[2], {})
            for col in rb.schema.names:
                if col.startswith("rerun.") or ":" in col:
                    continue
                v = rb.column(col).to_pylist()[-1]
                entry[col] = v[0] if isinstance(v, list) else v
    except (OSError, ValueError, RuntimeError, KeyError, IndexError, TypeError) as exc:
        raise InputError(f"{path}: not a readable rerun recording ({type(exc).__name__}: "
                         f"{' '.join(str(exc).split())[:120]})") from None
    except BaseException as exc:  # a panic inside rerun's reader (pyo3's PanicException is no Exception)
        if type(exc).__name__ != "PanicException":
            raise
        raise InputError(f"{path}: not a readable rerun recording (the reader failed: "
                         f"{' '.join(str(exc).split())[:120]})") from None
    if "binary_hands" not in props:
        raise InputError(f"{path}: property 'binary_hands' missing: not a binary-hands recording")
    run = props["binary_hands"]
    ids = _json(path, "property binary_hands.candidate_ids", run.get("candidate_ids", "[]"))
    si = _metres_per_unit(path, run)
    cands, fingertips = [], []
    for name, m in props.items():
        if name == "binary_hands" or "candidate_id" not in m:
            continue
        fingertips = _json(path, f"property {name}.fingertips", m.get("fingertips", "[]"))
        pe = np.array(_json(path, f"property {name}.position_error", m.get("position_error", "[]")), float)
        oe = np.array(_json(path, f"property {name}.orientation_error", m.get("orientation_error", "[]")), float)
        physics = _json(path, f"property {name}.physics", m["physics"]) if "physics" in m else None
        valid = _entry(path, f"property {name}.validation", m["validation"]) if "validation" in m else None
        cands.append(CandidateRecord(id=int(m["candidate_id"]), name=name,
                                     recorded_passed=_json(path, f"property {name}.passed", m.get("passed", "null")),
                                     position_error=pe.reshape(-1, len(fingertips)) / si,
                                     orientation_error=oe.reshape(-1, len(fingertips)), physics=physics,
                                     validation=valid))
    order = {int(i): n for n, i in enumerate(ids)}
    cands.sort(key=lambda c: order.get(c.id, len(order)))
    return _inspection(path, "rrd", run, cands, fingertips)


def _metres_per_unit(path: Path, run: dict) -> float:
    """A recording's residuals are in metres (``length_unit`` m, ``unit_factor`` metres per task
    unit); inspect reports them in task units, as validation.json. Older recordings: task units."""
    if run.get("length_unit") != "m":
        return 1.0
    try:
        f = float(json.loads(run.get("unit_factor", "null")))
    except (TypeError, ValueError):
        f = math.nan
    if not (math.isfinite(f) and f > 0):
        raise InputError(f"{path}: metadata unit_factor {run.get('unit_factor')!r}: not a positive number")
    return f


def _inspection(path, fmt, run: dict, cands, fingertips) -> Inspection:
    versions = {k.split(".", 1)[1]: v for k, v in run.items() if k.startswith("package_versions.")}
    try:
        scale = float(json.loads(run["length_scale"])) if "length_scale" in run else math.nan
    except (TypeError, ValueError):
        raise InputError(f"{path}: metadata length_scale {run['length_scale']!r}: not a number") from None
    return Inspection(path=path, format=fmt, task_hash=run.get("task_hash", ""), topology=run.get("topology", ""),
                      length_scale=scale, package_versions=versions, fingertips=list(fingertips),
                      candidates=cands, metadata=dict(run))


def inspect_recording(path: str | Path) -> Inspection:
    """Read ``recording.mcap`` or ``recording.rrd`` (or a run directory: its MCAP) back.

    Raises :class:`InputError` for a missing file, another suffix, or a file that is not a
    binary-hands recording.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "recording.mcap"
    if not os.path.lexists(path):
        raise InputError(f"{path}: no such recording")
    if path.suffix not in (".mcap", ".rrd"):
        raise InputError(f"{path}: suffix {path.suffix!r}: expected a .mcap or .rrd recording")
    # A recording in a run directory is that run's (the input rule, docs/CONVENTIONS.md Section 10):
    # the file the tool wrote there, and of the run's task.
    run = RunDir(path.parent)
    in_run = os.path.lexists(run / MANIFEST) or os.path.lexists(run / "task.json")
    if in_run:
        run.check_file(path.name, "recording")
    elif not path.is_file():
        raise InputError(f"{path}: no such recording (not a regular file)")
    ins = _read_mcap(path) if path.suffix == ".mcap" else _read_rrd(path)
    if in_run and os.path.lexists(run / "task.json"):
        from synth.task import load_task

        own = load_task(run.check_file("task.json", "task file")).content_hash
        if ins.task_hash != own:
            raise InputError(f"{path}: records task {ins.task_hash[:12] or '(none)'}..., but {run / 'task.json'} is "
                             f"task {own[:12]}...: the recording of another run")
    return ins


def _grown(a: float, b: float, factor: float, negligible: float) -> bool:
    if math.isnan(b):
        return not math.isnan(a)  # measured before, not any more
    if math.isnan(a):
        return False
    return b > factor * max(a, negligible)


def compare(baseline: Inspection, new: Inspection, factor: float = DEFAULT_FACTOR) -> Comparison:
    """Differences between two recordings: task, candidates, verdicts and residual growth.

    A residual (any fingertip at any task position) has grown when ``new > factor *
    max(baseline, NEGLIGIBLE * L)`` (``L`` the task's length scale; orientations in radians
    against ``NEGLIGIBLE``). ``factor`` must be at least 1.
    """
    if not (isinstance(factor, (int, float)) and math.isfinite(factor) and factor >= 1.0):
        raise InputError(f"--factor {factor!r}: must be a number >= 1")
    out: list[Difference] = []
    if baseline.task_hash != new.task_hash:
        out.append(Difference(None, "task_hash", baseline.task_hash, new.task_hash,
                              "the recordings are of different tasks"))
    L = baseline.length_scale if math.isfinite(baseline.length_scale) else 1.0
    for a in baseline.candidates:
        b = new.candidate(a.id)
        if b is None:
            out.append(Difference(a.id, "candidate", a.name, None, "recorded in the baseline only"))
            continue
        if a.passed != b.passed:
            out.append(Difference(a.id, "passed", a.passed, b.passed, "verdict changed"))
        if a.physics_passed != b.physics_passed:
            out.append(Difference(a.id, "physics.passed", a.physics_passed, b.physics_passed,
                                  "physics verdict changed"))
        for fld, neg in (("position_error", NEGLIGIBLE * L), ("orientation_error", NEGLIGIBLE)):
            ra, rb = getattr(a, fld), getattr(b, fld)
            if ra.shape != rb.shape:
                out.append(Difference(a.id, fld, ra.shape, rb.shape, "residual tables of different shapes"))
                continue
            for m, i in np.ndindex(ra.shape):
                if _grown(float(ra[m, i]), float(rb[m, i]), factor, neg):
                    tip = new.fingertips[i] if i < len(new.fingertips) else str(i)
                    out.append(Difference(a.id, f"{fld}[{m + 1}][{tip}]", float(ra[m, i]), float(rb[m, i]),
                                          f"grew beyond {factor:g}x"))
    for b in new.candidates:
        if baseline.candidate(b.id) is None:
            out.append(Difference(b.id, "candidate", None, b.name, "recorded in the new recording only"))
    return Comparison(baseline=baseline, new=new, factor=float(factor), differences=out)


def _fmt(x) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.3e}"


def format_inspection(ins: Inspection) -> str:
    """The inspection as text: header, versions, residual table, verdicts."""
    lines = [f"recording: {ins.path} ({ins.format})",
             f"task hash: {ins.task_hash}", f"topology:  {ins.topology}",
             f"candidates: {', '.join(f'{c.name} (id {c.id})' for c in ins.candidates)}",
             "package versions: " + ", ".join(f"{k} {v}" for k, v in sorted(ins.package_versions.items())),
             "", "residuals (position: task units; orientation: rad)",
             f"  {'candidate':<12}{'pos':>4} {'fingertip':<10}{'position':>12}{'orientation':>13}"]
    for c in ins.candidates:
        for m, i in np.ndindex(c.position_error.shape):
            lines.append(f"  {c.name:<12}{m + 1:>4} {ins.fingertips[i]:<10}{_fmt(float(c.position_error[m, i])):>12}"
                         f"{_fmt(float(c.orientation_error[m, i])):>13}")
    lines += ["", "verdicts", f"  {'candidate':<12}{'passed':<8}{'max position':>14}{'max orientation':>17}  physics"]
    for c in ins.candidates:
        ph = "not recorded" if c.physics is None else (
            f"passed={c.physics_passed} self_collision={c.physics.get('self_collision')} "
            f"min_clearance={c.physics.get('min_clearance')}")
        lines.append(f"  {c.name:<12}{str(c.passed):<8}{_fmt(c.max_position_error):>14}"
                     f"{_fmt(c.max_orientation_error):>17}  {ph}")
    return "\n".join(lines)


def format_comparison(cmp: Comparison) -> str:
    head = f"baseline: {cmp.baseline.path}\nnew:      {cmp.new.path}\nfactor:   {cmp.factor:g}"
    if cmp.ok:
        return head + "\nno changed verdict, no residual grown beyond the factor"
    rows = [f"  {'-' if d.candidate is None else d.candidate}: {d.field}: {d.baseline} -> {d.new} ({d.message})"
            for d in cmp.differences]
    return head + f"\n{len(rows)} difference(s):\n" + "\n".join(rows)


def inspection_json(ins: Inspection) -> dict:
    """What ``inspect --json`` prints: the recording's identity, metadata and each candidate's verdicts."""
    return {"path": str(ins.path), "format": ins.format, "task_hash": ins.task_hash, "topology": ins.topology,
            "length_scale": ins.length_scale, "package_versions": dict(ins.package_versions),
            "fingertips": list(ins.fingertips), "metadata": dict(ins.metadata),
            "candidates": [{"id": c.id, "name": c.name, "passed": c.passed, "physics_passed": c.physics_passed,
                            "max_position_error": c.max_position_error,
                            "max_orientation_error": c.max_orientation_error} for c in ins.candidates]}


def comparison_json(result: Comparison) -> dict:
    """What ``inspect A B --json`` prints: both recordings and every difference."""
    return {"ok": result.ok, "factor": result.factor, "baseline": inspection_json(result.baseline),
            "new": inspection_json(result.new),
            "differences": [{"candidate": d.candidate, "field": d.field, "baseline": d.baseline, "new": d.new,
                             "message": d.message} for d in result.differences]}
