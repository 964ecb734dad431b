"""PNG plots of a run and of a sweep (matplotlib, Agg backend: no display needed).

Per run (:func:`plot_run`, files in ``RUN/plots/`` unless told otherwise):

- ``residuals.png``: the distribution over all candidates of the largest position and
  orientation error (``validation.npz``), log scale, with the tolerances;
- ``metrics.png``: a scatter of the two ranking metrics (``candidates.json``: the one the
  run ranked by and a second one), the best candidates marked and labelled;
- ``tolerance.png``: the largest errors of the best :data:`TOLERANCE_BARS` candidates (rank
  order) as a fraction of the tolerance (below 1 passes);
- ``physics.png`` when physics figures are given or ``RUN/physics.json`` exists: per candidate,
  coloured by verdict, the certified clearance of the default and of the embodiment used, the
  hand's mass with its actuators' share, the largest load on an actuator's torque-speed line
  and the tracking error;
- ``torques.png`` with it: for the first :data:`TORQUE_CANDIDATES` candidates of ``physics.json``
  (rank order), per joint the peak and RMS required torque (inverse dynamics) against its
  actuator's stall and continuous torque, log scale.

Per sweep (:func:`plot_sweep`, files in ``SWEEP/plots/``):

- ``verdicts.png``: passed / failed / error tasks per topology family (``sweep.jsonl``);
- ``perturbation.png`` when the sweep has noisy copies: the best design's axis movement
  against the noise, each copy measured, and the linear prediction from the sweep's mean
  sensitivity (``sweep-summary.json``'s ``distance_per_sigma_position``).

Every function returns the paths written; a command's plots are committed together
(:class:`hands_kernel.outputs.Outputs`), replacing the plots an earlier call drew there.
"""

from __future__ import annotations

import math
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from hands_kernel.errors import InputError
from hands_kernel.fileio import loads_json, read_json
from hands_kernel.outputs import Outputs, governing_root
from hands_kernel.zipwrite import read_npz
from validate.figures import bars as _bars
from validate.figures import id_ticks as _id_ticks
from validate.figures import log_axis as _log_axis
from validate.figures import margins as _margins
from validate.figures import png as _png
from validate.figures import positive_log as _positive_log
from validate.figures import pyplot as _plt
from validate.figures import rotate_ids as _rotate_ids
from validate.report import ValidationReport

__all__ = ["plot_run", "plot_sweep", "plot_pngs", "render_run_plots", "prepare", "PLOTS_DIR", "RUN_PLOTS",
           "SWEEP_PLOTS", "DEFAULT_BEST", "TOLERANCE_BARS"]

PLOTS_DIR = "plots"
#: Candidates marked as "best" in the metric scatter: the ones recorded by default (--record-top).
DEFAULT_BEST = 4
#: Bar pairs of the tolerance chart: the best candidates in rank order (a chart of hundreds of
#: ids is thousands of pixels wide and read by nobody; residuals.png shows every candidate).
TOLERANCE_BARS = 64


def _read_json(path: Path) -> dict:
    if not path.is_file():
        raise InputError(f"{path}: missing (needed for the plots)")
    return read_json(path, "report")


def _run_reports(run: Path):
    """The reports a run's plots draw, checked against the run before a figure is drawn
    (docs/CONVENTIONS.md, Section 10): each is the file the tool wrote (the manifest's digest),
    validation.json is of this run's task and names validation.npz's digest, and no verdict
    contradicts the figures it sums up. Returns ``(report, summary, arrays, physics or None)``."""
    from hands_kernel.fileio import file_digest
    from hands_kernel.rundir import RunDir

    rd = RunDir(run)
    vpath = run / "validation.json"
    report = ValidationReport.from_json(rd.read_json("validation.json", "validation report"), str(vpath))
    summary = rd.read_json("candidates.json", "candidates summary")
    task_hash = None
    if (run / "task.json").exists():
        from synth.task import load_task

        task_hash = load_task(rd.check_file("task.json", "task file")).content_hash
        if report.task.hash != task_hash:
            raise InputError(f"{vpath}: reports task {report.task.hash[:12]}..., but {run / 'task.json'} is task "
                             f"{task_hash[:12]}...: the report of another run")
    npz = rd.check_file("validation.npz", "residual arrays")
    if report.files is not None and file_digest(npz) != report.files.arrays_sha256:
        raise InputError(f"{npz}: is not the validation.npz {vpath.name} was written with (SHA-256 differs)")
    try:
        z = read_npz(npz, ["ids", "position_error", "orientation_error", "passed"])
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as exc:
        raise InputError(f"{npz}: not a readable validation.npz ({exc.__class__.__name__}: {exc})") from None
    # The verdict is every candidate's (the arrays' flags) and no stray model file's failure.
    every = bool(np.all(z["passed"])) and z["passed"].size > 0
    if bool(report.passed) != every and (report.passed or not report.model_failures):
        raise InputError(f"{vpath}: says {'passed' if report.passed else 'failed'}, but {npz.name} has "
                         f"{'failing' if report.passed else 'only passing'} candidates: an edited report")
    physics = None
    if os.path.lexists(run / "physics.json"):
        physics = rd.read_json("physics.json", "physics report")
        settings = physics.get("settings") if isinstance(physics, dict) else None
        theirs = settings.get("task_hash") if isinstance(settings, dict) else None
        if task_hash is not None and theirs is not None and theirs != task_hash:
            raise InputError(f"{run / 'physics.json'}: is the physics report of another task")
        entries = physics.get("candidates") if isinstance(physics, dict) else None
        if isinstance(entries, list) and all(isinstance(e, dict) for e in entries):
            each = [bool(e.get("passed")) == (not e["failures"]) for e in entries if "failures" in e]
            if not all(each) or bool(physics.get("passed")) != all(bool(e.get("passed")) for e in entries):
                raise InputError(f"{run / 'physics.json'}: its verdicts contradict its own checks "
                                 f"(passed against failures): an edited report")
    return report, summary, z, physics


#: Every plot a run can have, in the order drawn (the group plot_run replaces: a plot an earlier
#: run drew and this one does not, physics.png without physics.json, is removed with it).
RUN_PLOTS = ("residuals.png", "metrics.png", "tolerance.png", "physics.png", "torques.png")
#: Candidates drawn in ``torques.png`` (one panel each).
TORQUE_CANDIDATES = 4


def _write_plots(pngs: dict[str, bytes], folder: Path, names: tuple[str, ...], out: Outputs | None) -> list[Path]:
    """Commit the plots ``pngs`` (name -> PNG bytes) into ``folder`` together, replacing the
    group ``names`` there; through the caller's ``out`` where given (it commits)."""
    if out is not None:
        return [out.write_bytes(folder / n, data) for n, data in pngs.items()]
    root = governing_root(folder)
    rel = Path(os.path.abspath(folder)).relative_to(root)
    with Outputs(root, owns=[(rel / n).as_posix() for n in names], shown=folder) as o:
        return [o.write_bytes(folder / n, data) for n, data in pngs.items()]


def prepare() -> None:
    """Import matplotlib (Agg) now: a worker that will draw a run's plots does it while it waits."""
    _plt()


def plot_run(run_dir: str | Path, out_dir: str | Path | None = None, *,
             physics: dict | None = None,
             metrics: tuple[str, str] | None = None, best: int = DEFAULT_BEST,
             out: Outputs | None = None) -> list[Path]:
    """Write the run's plots (:func:`render_run_plots`) into ``out_dir`` (default ``RUN/plots``),
    all in one commit (:class:`hands_kernel.outputs.Outputs`; ``out``: the caller's); return
    their paths."""
    folder = Path(out_dir) if out_dir is not None else Path(run_dir) / PLOTS_DIR
    pngs = render_run_plots(run_dir, physics=physics, metrics=metrics, best=best)
    return _write_plots(pngs, folder, RUN_PLOTS, out)


def plot_pngs(pngs: dict[str, bytes], folder: str | Path) -> list[Path]:
    """Commit plots already drawn (:func:`render_run_plots`) into ``folder``, as :func:`plot_run` does."""
    return _write_plots(pngs, Path(folder), RUN_PLOTS, None)


def render_run_plots(run_dir: str | Path, *, physics: dict | None = None,
                     metrics: tuple[str, str] | None = None, best: int = DEFAULT_BEST) -> dict[str, bytes]:
    """The run's plots as PNG bytes by file name (:data:`RUN_PLOTS`), writing nothing.

    ``physics``: ``physics.json``'s content (``{"candidates": [...]}``); default: read
    ``RUN/physics.json`` where it exists. ``metrics``: the two ranking metrics of the scatter
    (default: the one the run ranked by and the next one in ``candidates.json``).
    """
    plt = _plt()
    run = Path(run_dir)
    report, summary, z, stored_physics = _run_reports(run)
    if physics is None:
        physics = stored_physics
    ids, pos, ori, passed = z["ids"], z["position_error"], z["orientation_error"], z["passed"]
    tol_p, tol_o = report.tolerance.position, report.tolerance.orientation
    L = float(summary.get("length_scale") or 1.0)
    eps = float(np.finfo(float).eps)
    written: dict[str, bytes] = {}

    # -- residual distribution
    fig, axs = plt.subplots(1, 2, figsize=(10, 4))
    for ax, err, t, floor, label in ((axs[0], pos, tol_p, eps * L, "largest position error (task units)"),
                                     (axs[1], ori, tol_o, eps, "largest orientation error (rad)")):
        worst = np.nanmax(err.reshape(len(ids), -1), axis=1) if err.size else np.zeros(0)
        v = _positive_log(worst, floor)
        hi = max(float(v.max()) if v.size else floor, t if math.isfinite(t) else floor) * 3
        bins = np.logspace(np.log10(floor), np.log10(hi), 30)
        ax.hist(v, bins=bins, color="#1f77b4", edgecolor="white")
        if math.isfinite(t):
            ax.axvline(t, color="#d62728", ls="--", label=f"tolerance {t:.2g}")
            ax.legend(loc="upper left", fontsize=8)
        _log_axis(ax, "x")
        ax.set_xlabel(label)
        ax.set_ylabel("candidates")
    fig.suptitle(f"{run.name}: residuals of {len(ids)} candidate(s), {int(np.sum(passed))} passed")
    _margins(fig, 0.8, 0.2, 0.6, 0.45, wspace=0.25)
    written["residuals.png"] = _png(fig)

    # -- ranking metrics scatter
    cands = summary.get("candidates") or []
    names = list((cands[0].get("metrics") or {}) if cands else {})
    if metrics is None:
        first = summary.get("rank_by") if summary.get("rank_by") in names else (names[0] if names else None)
        second = next((n for n in names if n != first), None)
        mx, my = first, second
    else:
        mx, my = metrics
    if mx and my:
        for m in (mx, my):
            if m not in names:
                raise InputError(f"{run / 'candidates.json'}: metric {m!r} not among the candidates' metrics {names}")
        x = np.array([c["metrics"][mx] for c in cands], float)
        y = np.array([c["metrics"][my] for c in cands], float)
        rank = np.array([c.get("rank", i) for i, c in enumerate(cands)])
        top = rank < best
        fig, ax = plt.subplots(figsize=(6, 5))
        ax.scatter(x[~top], y[~top], s=18, color="#7f7f7f", label="candidates")
        ax.scatter(x[top], y[top], s=90, marker="*", color="#d62728", label=f"best {int(top.sum())} (by {mx})")
        for c, xi, yi, t in zip(cands, x, y, top):
            if t:
                ax.annotate(str(c["id"]), (xi, yi), textcoords="offset points", xytext=(5, 4), fontsize=8)
        for vals, which in ((x, "x"), (y, "y")):
            pos = vals[np.isfinite(vals)]
            if pos.size and pos.min() > 0 and pos.max() / pos.min() > 30:  # spread over decades: log
                _log_axis(ax, which)
        ax.set_xlabel(mx)
        ax.set_ylabel(my)
        ax.set_title(f"{run.name}: ranking metrics")
        ax.legend(loc="best", fontsize=8)
        _margins(fig, 0.85, 0.2, 0.6, 0.4)
        written["metrics.png"] = _png(fig)

    # -- tolerance ratios
    rows = report.candidates[:TOLERANCE_BARS]
    if rows and math.isfinite(tol_p) and math.isfinite(tol_o):
        ids = [str(r.id) for r in rows]
        # A bar pair per candidate: 0.35 in under an upright id, 0.2 in under a rotated one (5+ digits).
        per = 0.2 if _rotate_ids(ids) else 0.35
        fig, ax = plt.subplots(figsize=(max(6, per * len(rows) + 2), 4))
        k = np.arange(len(rows))
        rp = np.array([(r.max_position_error or math.nan) / tol_p for r in rows], float)
        ro = np.array([(r.max_orientation_error or math.nan) / tol_o for r in rows], float)
        floor = eps * L / tol_p
        _bars(ax, k - 0.2, np.maximum(np.nan_to_num(rp, nan=floor), floor), 0.4, "#1f77b4", "position / tolerance")
        _bars(ax, k + 0.2, np.maximum(np.nan_to_num(ro, nan=floor), eps / tol_o), 0.4, "#ff7f0e",
              "orientation / tolerance")
        ax.axhline(1.0, color="#d62728", ls="--", label="tolerance")
        _log_axis(ax, "y")
        depth = _id_ticks(ax, k, ids)
        ax.set_xlabel("candidate id (rank order)", labelpad=depth)
        ax.set_ylabel("largest error / tolerance")
        shown = f"best {len(rows)} of {report.selection.count}" if report.selection.count > len(rows) else "all"
        ax.set_title(f"{run.name}: errors against the tolerance, {shown} (below 1 passes)")
        ax.legend(loc="upper left", fontsize=8, framealpha=0.8)
        _margins(fig, 0.85, 0.2, (depth + 22) / 72, 0.4)  # ids, then the x label (10 pt and its pad)
        written["tolerance.png"] = _png(fig)

    # -- physics
    if physics is not None:
        written["physics.png"] = _plot_physics(plt, physics, run.name)
        written["torques.png"] = _plot_torques(plt, physics, run.name)
    return written


def _entries(physics: dict) -> list:
    entries = physics.get("candidates") if isinstance(physics, dict) else None
    if not isinstance(entries, list) or not entries or not all(isinstance(e, dict) for e in entries):
        raise InputError("physics: expected {\"candidates\": [...]} with at least one entry")
    return entries


def _get(e: dict, *keys: str) -> float:
    """``e[k0][k1]...`` as a float; NaN where a level is missing (a report of an older run)."""
    v: Any = e
    for k in keys:
        v = v.get(k) if isinstance(v, dict) else None
    return math.nan if v is None or isinstance(v, bool) else float(v)


def _plot_physics(plt, physics: dict, title: str) -> bytes:
    entries = _entries(physics)
    ids = [str(e.get("id")) for e in entries]
    colors = ["#2ca02c" if e.get("passed") else "#d62728" for e in entries]
    k = np.arange(len(entries))
    fig, axs = plt.subplots(1, 4, figsize=(15, 3.8))
    # clearance: the default embodiment's beside the one used (mm), zero line
    used = [1e3 * _get(e, "embodiment", "certified_clearance") for e in entries]
    default = [1e3 * _get(e, "embodiment", "default_clearance") for e in entries]
    ax = axs[0]
    ax.bar(k - 0.2, np.nan_to_num(default), 0.4, color="#bbbbbb", label="default embodiment")
    ax.bar(k + 0.2, np.nan_to_num(used), 0.4, color=colors, label="embodiment used")
    ax.axhline(0.0, color="black", lw=0.8)
    ax.set_title("certified clearance (mm)", fontsize=10)
    ax.legend(fontsize=7, loc="best")
    # mass: the parts and the actuators (g)
    mass = np.array([1e3 * _get(e, "drive", "hand_mass_kg") for e in entries])
    motors = np.array([1e3 * _get(e, "drive", "actuator_mass_kg") for e in entries])
    ax = axs[1]
    ax.bar(k, np.nan_to_num(mass - motors), color=colors, label="parts")
    ax.bar(k, np.nan_to_num(motors), bottom=np.nan_to_num(mass - motors), color="#1f77b4", label="actuators")
    ax.set_title("hand mass (g)", fontsize=10)
    ax.legend(fontsize=7, loc="best")
    # the most loaded actuator: its share of the torque-speed line (1: at the line)
    load = [max((1.0 - _get(j, "margins", "torque_speed_line") for j in e.get("drive", {}).get("joints", [])),
                default=math.nan) for e in entries]
    ax = axs[2]
    ax.bar(k, np.nan_to_num(load), color=colors)
    ax.axhline(1.0, color="black", lw=0.8, ls="--")
    ax.set_title("largest actuator load (torque-speed line)", fontsize=10)
    # tracking: the largest fingertip error at a task position (mm)
    track = [1e3 * max((max(t.get("position", [math.nan]), default=math.nan) for t in e.get("tracking_error", [])),
                       default=math.nan) for e in entries]
    ax = axs[3]
    ax.bar(k, np.nan_to_num(track), color=colors)
    tol = _get(physics, "tolerance", "position")
    if np.isfinite(tol):
        ax.axhline(1e3 * tol, color="black", lw=0.8, ls="--")
    ax.set_title("tracking error (mm; dashed: tolerance)", fontsize=10)
    for ax in axs:
        ax.set_xticks(k, ids, fontsize=7)
        ax.set_xlabel("candidate id")
    fig.suptitle(f"{title}: physics (green passed, red failed)")
    _margins(fig, 0.6, 0.2, 0.55, 0.7, wspace=0.3)
    return _png(fig)


def _plot_torques(plt, physics: dict, title: str) -> bytes:
    entries = _entries(physics)[:TORQUE_CANDIDATES]
    fig, axs = plt.subplots(len(entries), 1, figsize=(10, 2.6 * len(entries) + 0.6), squeeze=False)
    for ax, e in zip(axs[:, 0], entries):
        joints = e.get("drive", {}).get("joints", [])
        k = np.arange(len(joints))
        peak = np.array([_get(j, "peak_torque_nm") for j in joints])
        rms = np.array([_get(j, "rms_torque_nm") for j in joints])
        stall = np.array([_get(j, "stall_torque_nm") for j in joints])
        cont = np.array([_get(j, "continuous_torque_nm") for j in joints])
        known = np.concatenate([rms, peak, [1.0]])
        floor = 0.5 * float(np.nanmin(known[known > 0]))  # log axes cannot show 0: drawn at the floor
        ax.bar(k - 0.2, np.maximum(np.nan_to_num(peak, nan=floor), floor), 0.4, color="#d62728",
               label="peak required")
        ax.bar(k + 0.2, np.maximum(np.nan_to_num(rms, nan=floor), floor), 0.4, color="#ff9896", label="RMS required")
        ax.scatter(k, stall, marker="_", s=400, color="black", label="actuator stall", zorder=3)
        ax.scatter(k, cont, marker="_", s=400, color="#1f77b4", label="actuator continuous", zorder=3)
        ax.set_yscale("log")
        _log_axis(ax, "y")
        names = [str(j.get("actuator", "")) for j in joints]
        ax.set_xticks(k, [f"j{j.get('joint')}\n{n.split()[-1] if n else ''}" for j, n in zip(joints, names)],
                      fontsize=7)
        ax.set_ylabel("N m")
        verdict = "passed" if e.get("passed") else "failed: " + ", ".join(e.get("failures", []))
        ax.set_title(f"candidate {e.get('id')} ({verdict}; motion {_get(e, 'drive', 'duration_s'):.3g} s)",
                     fontsize=9)
        ax.legend(fontsize=7, loc="upper right", ncol=4)
    fig.suptitle(f"{title}: required torque (inverse dynamics) against each joint's actuator")
    _margins(fig, 0.8, 0.2, 0.6, 0.6)
    return _png(fig)


#: Every plot a sweep can have.
SWEEP_PLOTS = ("verdicts.png", "perturbation.png")


def plot_sweep(sweep_dir: str | Path, out_dir: str | Path | None = None) -> list[Path]:
    """Write the sweep's plots from ``sweep.jsonl`` (and ``sweep-summary.json``) in one commit; return the paths."""
    plt = _plt()
    sweep = Path(sweep_dir)
    folder = Path(out_dir) if out_dir is not None else sweep / PLOTS_DIR
    table = sweep / "sweep.jsonl"
    if not table.is_file():
        raise InputError(f"{table}: missing (needed for the plots)")
    rows = []
    for n, line in enumerate(table.read_text().splitlines(), 1):
        if line.strip():
            rows.append(loads_json(line, f"{table}: line {n}"))
    written: dict[str, bytes] = {}
    fams: dict[str, list[int]] = {}
    for r in rows:
        c = fams.setdefault(str(r.get("topology")), [0, 0, 0])
        c[0 if r.get("status") == "ok" and r.get("verdict") == "passed" else 2 if r.get("status") != "ok" else 1] += 1
    if fams:
        labels = list(fams)
        counts = np.array([fams[f] for f in labels])
        fig, ax = plt.subplots(figsize=(max(6, 1.2 * len(labels) + 2), 4.5))
        bottom = np.zeros(len(labels))
        for j, (name, color) in enumerate((("passed", "#2ca02c"), ("failed", "#d62728"), ("error", "#7f7f7f"))):
            ax.bar(range(len(labels)), counts[:, j], bottom=bottom, color=color, label=name)
            bottom += counts[:, j]
        ax.set_xticks(range(len(labels)), labels, rotation=20, ha="right", fontsize=7)
        ax.set_ylabel("tasks")
        ax.set_title(f"{sweep.name}: verdicts per family")
        ax.legend(fontsize=8)
        fig.tight_layout()
        written["verdicts.png"] = _png(fig)
    pert = [r for r in rows if r.get("kind") == "perturbed" and isinstance(r.get("match"), dict)
            and "axis_distance" in r["match"]]
    if pert:
        summary = _read_json(sweep / "sweep-summary.json") if (sweep / "sweep-summary.json").is_file() else {}
        fig, axs = plt.subplots(1, 2, figsize=(10, 4))
        for ax, noise_key, move_key, sens_key, label in (
                (axs[0], "sigma_position", "axis_distance", "distance_per_sigma_position",
                 "axis distance (task units)"),
                (axs[1], "sigma_rotation", "axis_angle", "angle_per_sigma_rotation", "axis angle (rad)")):
            s = np.array([r["noise"][noise_key] for r in pert], float)
            m = np.array([r["match"][move_key] for r in pert], float)
            ax.scatter(s, m, s=20, color="#1f77b4", label="measured (each copy)")
            for p in summary.get("perturbation") or []:
                k = p.get(sens_key)
                if k is not None and p.get(noise_key):
                    xs = np.array([0.0, p[noise_key]])
                    ax.plot(xs, k * xs, color="#ff7f0e", label=f"predicted: {k:.3g} x sigma ({p.get('base')})")
            ax.set_xlabel(noise_key)
            ax.set_ylabel(label)
            ax.legend(fontsize=7, loc="upper left")
        fig.suptitle(f"{sweep.name}: best design's axis movement against noise")
        fig.tight_layout()
        written["perturbation.png"] = _png(fig)
    return _write_plots(written, folder, SWEEP_PLOTS, None)
