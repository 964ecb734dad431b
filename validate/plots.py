"""PNG plots of a run and of a sweep (matplotlib, Agg backend: no display needed).

Per run (:func:`plot_run`, files in ``RUN/plots/`` unless told otherwise):

- ``residuals.png``: the distribution over all candidates of the largest position and
  orientation error (``validation.npz``), log scale, with the tolerances;
- ``metrics.png``: a scatter of the two ranking metrics (``candidates.json``: the one the
  run ranked by and a second one), the best candidates marked and labelled;
- ``tolerance.png``: the largest errors of the best :data:`TOLERANCE_BARS` candidates (rank
  order) as a fraction of the tolerance (below 1 passes);
- ``physics.png`` when physics figures are given or ``RUN/physics.json`` exists: minimum
  clearance, peak actuator force and largest holding torque per candidate, coloured by verdict.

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
import re
import zipfile
from pathlib import Path

import numpy as np

from hands_kernel.errors import InputError
from hands_kernel.fileio import loads_json, read_json
from hands_kernel.outputs import Outputs, governing_root
from hands_kernel.zipwrite import read_npz
from validate.report import ValidationReport

__all__ = ["plot_run", "plot_sweep", "plot_pngs", "render_run_plots", "prepare", "PLOTS_DIR", "RUN_PLOTS",
           "SWEEP_PLOTS", "DEFAULT_BEST", "TOLERANCE_BARS"]

PLOTS_DIR = "plots"
#: Candidates marked as "best" in the metric scatter: the ones recorded by default (--record-top).
DEFAULT_BEST = 4
#: Bar pairs of the tolerance chart: the best candidates in rank order (a chart of hundreds of
#: ids is thousands of pixels wide and read by nobody; residuals.png shows every candidate).
TOLERANCE_BARS = 64
_DPI = 110


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)  # headless: never a display backend
    import matplotlib.pyplot as plt

    return plt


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


def _png(fig) -> bytes:
    import io

    from PIL import Image  # matplotlib's own PNG writer

    # savefig's rendering, then the PNG of the opaque RGB pixels at deflate level 3: an RGBA
    # image at matplotlib's level 6 takes twice as long to encode for a file of about the same size.
    fig.set_dpi(_DPI)
    fig.canvas.draw()
    rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3]
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="png", compress_level=3)
    _plt().close(fig)
    return buf.getvalue()


#: Every plot a run can have, in the order drawn (the group plot_run replaces: a plot an earlier
#: run drew and this one does not, physics.png without physics.json, is removed with it).
RUN_PLOTS = ("residuals.png", "metrics.png", "tolerance.png", "physics.png")


def _write_plots(pngs: dict[str, bytes], folder: Path, names: tuple[str, ...], out: Outputs | None) -> list[Path]:
    """Commit the plots ``pngs`` (name -> PNG bytes) into ``folder`` together, replacing the
    group ``names`` there; through the caller's ``out`` where given (it commits)."""
    if out is not None:
        return [out.write_bytes(folder / n, data) for n, data in pngs.items()]
    root = governing_root(folder)
    rel = Path(os.path.abspath(folder)).relative_to(root)
    with Outputs(root, owns=[(rel / n).as_posix() for n in names], shown=folder) as o:
        return [o.write_bytes(folder / n, data) for n, data in pngs.items()]


def _positive_log(values, floor: float) -> np.ndarray:
    # log axes cannot show 0: an exact residual is drawn at the floor (float64 rounding of the
    # task's coordinates, eps * L), NaN (not measured) is left out.
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    return np.maximum(v, floor)


#: Superscript forms of what a log axis' exponent holds.
_SUPERSCRIPT = str.maketrans("0123456789-", "\u2070\u00b9\u00b2\u00b3\u2074\u2075\u2076\u2077\u2078\u2079\u207b")
_MATHTEXT = re.compile(r"^\$\\mathdefault\{(.*)\}\$$")
_POWER = re.compile(r"\^\{(-?[0-9]+)\}")


def _plain_log_label(text: str) -> str:
    """``$\\mathdefault{2\\times10^{-12}}$`` as the plain ``2\u00d710\u207b\u00b9\u00b2``.

    Log axes label their ticks in mathtext, and laying out mathtext (a pyparsing grammar per
    label) costs more than drawing the rest of a run's figures; the same label in Unicode
    superscripts is plain text. Anything else is returned unchanged (still drawn as mathtext)."""
    m = _MATHTEXT.match(text)
    if m is None:
        return text
    inner = _POWER.sub(lambda p: p.group(1).translate(_SUPERSCRIPT), m.group(1).replace("\\times", "\u00d7"))
    return text if any(c in inner for c in "\\{}^$") else inner


#: A log axis spanning more decades than this has no minor ticks (2..9 x 10^k): on a residual
#: axis of ten decades they are clutter, and laying out their tick objects was a third of the
#: time of drawing a run's figures.
MINOR_TICK_DECADES = 3


def _log_axis(ax, which: str) -> None:
    """Log scale on ``ax``'s ``which`` axis ("x" or "y"), its tick labels in plain text, minor
    ticks only over at most :data:`MINOR_TICK_DECADES` decades."""
    from matplotlib.ticker import LogFormatterSciNotation, LogLocator

    class Plain(LogFormatterSciNotation):
        def __call__(self, x, pos=None):
            return _plain_log_label(super().__call__(x, pos))

    class Minor(LogLocator):
        def tick_values(self, vmin, vmax):
            lo, hi = sorted((vmin, vmax))
            if lo > 0 and hi / lo > 10.0 ** MINOR_TICK_DECADES:
                return np.array([])
            return super().tick_values(vmin, vmax)

    (ax.set_xscale if which == "x" else ax.set_yscale)("log")
    axis = ax.xaxis if which == "x" else ax.yaxis
    # As matplotlib's LogScale sets them (base 10, minor ticks labelled where there is room).
    axis.set_major_formatter(Plain(10.0))
    axis.set_minor_locator(Minor(10.0, subs="auto"))
    axis.set_minor_formatter(Plain(10.0, labelOnlyBase=False))


def _margins(fig, left: float, right: float, bottom: float, top: float, wspace: float | None = None) -> None:
    """Fixed margins in inches (tick labels, axis labels, titles): the room ``tight_layout`` would
    find, without measuring every tick label's extent first (a second text layout pass)."""
    w, h = fig.get_size_inches()
    fig.subplots_adjust(left=left / w, right=1 - right / w, bottom=bottom / h, top=1 - top / h,
                        wspace=wspace)


def _bars(ax, x, heights, width: float, color: str, label: str) -> None:
    """``ax.bar(x, heights, width)`` as one collection: a bar chart of a few hundred candidates
    is otherwise as many patches, each autoscaled and drawn on its own."""
    from matplotlib.collections import PolyCollection

    x, h = np.asarray(x, float), np.asarray(heights, float)
    lo, hi = x - width / 2, x + width / 2
    z = np.zeros_like(h)
    verts = np.stack([np.stack([lo, z], -1), np.stack([lo, h], -1), np.stack([hi, h], -1), np.stack([hi, z], -1)], 1)
    ax.add_collection(PolyCollection(list(verts), facecolors=color, edgecolors="none", linewidths=0, label=label))


def _rotate_ids(labels: list[str]) -> bool:
    """Ids of more than 4 digits at 7 pt are wider than a bar pair (0.35 in): upright they run together."""
    return max(map(len, labels), default=0) > 4


def _id_ticks(ax, k, labels: list[str]) -> float:
    """Tick marks and labels ``labels`` at ``k`` on the x axis: one marker line and one text per
    label instead of a matplotlib tick object each (hundreds of them in a large run). Returns the
    depth in points below the axis that the labels take (the x label goes below it)."""
    from matplotlib.markers import TICKDOWN
    from matplotlib.transforms import ScaledTranslation, blended_transform_factory

    ax.set_xticks([])
    ax.set_xlim(float(np.min(k)) - 0.6, float(np.max(k)) + 0.6)  # the bars, not 5 % of them blank on each side
    under = blended_transform_factory(ax.transData, ax.transAxes)
    ax.plot(k, np.zeros(len(k)), ls="none", marker=TICKDOWN, markersize=3.5, markeredgewidth=0.8, color="black",
            transform=under, clip_on=False)
    gap = 5.5  # points: the tick mark and matplotlib's tick label pad
    offset = under + ScaledTranslation(0, -gap / 72, ax.figure.dpi_scale_trans)
    longest = max(map(len, labels), default=0)
    rotation = 90 if _rotate_ids(labels) else 0
    for x, text in zip(k, labels):
        ax.text(x, 0, text, transform=offset, fontsize=7, ha="center", va="top", rotation=rotation, clip_on=False)
    return gap + (longest * 4.6 if rotation else 8.5)  # a digit is 0.64 em wide, a line 1.2 em high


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
    return written


def _plot_physics(plt, physics: dict, title: str) -> bytes:
    entries = physics.get("candidates") if isinstance(physics, dict) else None
    if not isinstance(entries, list) or not entries:
        raise InputError("physics: expected {\"candidates\": [...]} with at least one entry")
    ids = [str(e.get("id")) for e in entries]
    colors = ["#2ca02c" if e.get("passed") else "#d62728" for e in entries]
    k = np.arange(len(entries))

    def num(e, key):
        # physics.json gives per-joint lists (peak_actuator_force) or one number (min_clearance):
        # a candidate's bar is its largest magnitude.
        v = e.get(key)
        if v is None:
            return math.nan
        a = np.abs(np.asarray(v, float))
        return float(np.asarray(v, float)) if a.ndim == 0 else float(np.nanmax(a, initial=math.nan))

    torque = [float(np.nanmax(np.abs(np.asarray(e.get("holding_torque") or [math.nan], float)))) for e in entries]
    panels = (("min_clearance", [num(e, "min_clearance") for e in entries], "minimum clearance"),
              ("peak_actuator_force", [num(e, "peak_actuator_force") for e in entries], "peak actuator torque (N m)"),
              ("holding_torque", torque, "largest holding torque (N m)"))
    fig, axs = plt.subplots(1, 3, figsize=(12, 3.8))
    for ax, (_, vals, label) in zip(axs, panels):
        ax.bar(k, np.nan_to_num(vals, nan=0.0), color=colors)
        ax.set_xticks(k, ids, fontsize=7)
        ax.set_xlabel("candidate id")
        ax.set_title(label, fontsize=10)
    fig.suptitle(f"{title}: physics (green passed, red failed)")
    _margins(fig, 0.7, 0.2, 0.55, 0.7, wspace=0.3)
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
