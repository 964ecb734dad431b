"""The whole pipeline, task -> synth -> simgen -> validate, and the regression job over the examples.

:func:`run_task` runs the three stages in sequence through their public functions only
(:func:`synth.solve.solve_into`, :func:`simgen.write_models` with the candidates just written,
:func:`validate.replay.replay_run`, which checks every model file against ``candidates.npz``),
each writing its documented files into the run directory. Forked worker processes share the
work on the machine's CPUs: the physics checks run beside the replay, the plots are drawn by a
worker that imported matplotlib while the models were written, and the recordings
(:func:`validate.recording.deferred`) are written meanwhile (where forking is unsafe, all of
it runs in sequence). The run directory
is one atomic output: the stages fill a staging directory
(:func:`hands_kernel.staging.staged_directory`, same base name) that is renamed into place only when
validation is written, so an error or Ctrl-C anywhere leaves no run directory (or the
previous one, with ``--force``). :func:`regress` runs every built-in example (:mod:`binary_hands.examples`) in a
temporary directory and compares the outcome with ``binary_hands/baselines/<name>.json``.

Regression rule
---------------
An example regresses when its definition changed (generator, topology, unit: the baseline's
identity, canonical inputs only), when its task changed (poses beyond round-off,
:data:`TASK_ROUNDOFF`), when
the number of enumerated, stored or passing candidates changed, when its verdict changed, or
when its worst residual grew more than :data:`RESIDUAL_GROWTH` times over the stored bound. Bounds below
:data:`RESIDUAL_FLOOR` (relative to the task's scale for positions, radians for orientations)
count as that floor: below it the residual is round-off, which differs between CPUs and
library builds. This is stricter than the verdict (whose tolerance is 1e-9): a numerical
degradation shows in a regression job long before candidates start failing.
"""

from __future__ import annotations

import contextlib
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from binary_hands import examples as examples_mod
from hands_kernel.fileio import read_json, write_json
from hands_kernel.limits import check
from hands_kernel.outputs import Outputs
from hands_kernel.rundir import Run, RunDir
from hands_kernel.staging import staged_directory
from synth import dq
from synth.motion import DEFAULT_FRAMES, check_frames
from synth.task import Task, load_task, task_from_dict
from validate.replay import replay_run, write_run_recordings
from validate.report import ValidationReport

__all__ = ["RunSummary", "run_task", "run_example", "regress", "baseline_path", "summary_from_run",
           "RESIDUAL_GROWTH", "RESIDUAL_FLOOR", "DEFAULT_MODELS_TOP"]

#: Models written per run (the top candidates): a model per candidate of a large hand would
#: be thousands of files nobody opens.
DEFAULT_MODELS_TOP = 4
RESIDUAL_GROWTH = 10.0
RESIDUAL_FLOOR = 1e-13
#: Largest difference of an example's task poses that still counts as the same task: dual-quaternion
#: entries, the dual part divided by the length scale. The poses are forward kinematics of a few
#: dozen float64 operations from angles that are themselves determined to ~1e-14 (the ground
#: truth's are drawn from a seeded generator, exact; the paper's are a converged least-squares
#: optimum, 1e-14 under one-ulp changes of its data, tested), so another machine's rounding moves
#: them by ~1e-14 at most: 1e-12 leaves a factor 100.
TASK_ROUNDOFF = 1e-12
BASELINE_DIR = Path(__file__).resolve().parent / "baselines"


def _as_task(task) -> Task:
    if isinstance(task, Task):
        return task
    if isinstance(task, dict):
        return task_from_dict(task, "<task>")
    return load_task(task)


@dataclass(frozen=True)
class RunSummary:
    """What :func:`run_task` did: the run directory (its final name), the verdict (validation and,
    where run, physics), synth's summary (:func:`synth.solve.solve_into`'s), the model
    files and recordings written (final paths), the typed validation report, the seconds per
    stage (``synth``, ``simgen``, ``validate``, ``physics``) and the physics report
    (:func:`validate.physics.physics_run`'s; ``None`` where not run)."""

    run_dir: str
    passed: bool
    synth: dict
    models: list[str]
    report: ValidationReport
    recordings: list[str]
    seconds: dict[str, float]
    physics: Any = None

    def to_json(self) -> dict:
        """The summary as JSON (the validation part: counts, tolerance, selection, worst)."""
        rep = self.report.to_json()
        return {
            "run_dir": self.run_dir, "passed": self.passed, "synth": self.synth, "models": list(self.models),
            "validation": {k: rep[k] for k in ("counts", "tolerance", "selection") if k in rep}
            | {"worst": rep.get("worst")},
            "recordings": list(self.recordings),
            "physics": None if self.physics is None else {
                "passed": self.physics.passed, "path": str(Path(self.run_dir) / "physics.json"),
                "failed": [c.id for c in self.physics.candidates if not c.passed]},
            "seconds": dict(self.seconds),
        }


def run_task(task, run_dir, *, force: bool = False, quiet: bool = False, rank_by: str | None = None,
             top: int | None = None, limit: int | None = None, tol_pos=None, tol_rot=None,
             frames: int = DEFAULT_FRAMES, models_top: int = DEFAULT_MODELS_TOP, record_top: int = 4,
             record: bool = True, motion_top: int = 16, progress: bool | None = None,
             physics: bool = True, plots: bool = True, embody: bool = True, physics_options: dict | None = None,
             on_stage: Callable[[str], None] | None = None) -> RunSummary:
    """synth -> simgen -> validate for ``task`` (a path, a task dict or a :class:`Task`) into ``run_dir``.

    ``top``/``limit``/``rank_by`` go to synth (stored candidates, enumeration limit, ranking
    metric); every stored candidate is then validated. ``embody``: certify the embodiment of the
    candidates with a model, and search one where the default collides
    (:func:`embody.files.embody_run`; ``embodiment.json``); ``physics``: also run the physics checks
    (:func:`validate.physics.physics_run`) on those candidates, built with that embodiment; a
    failing check fails the run. ``physics_options``: :func:`validate.physics.check_physics`'s
    keyword options (``options``, ``embody``, ``drive``, ...). Returns a :class:`RunSummary`. Prints
    nothing: ``on_stage`` (unless ``quiet``) receives one line as each stage ends (the CLI prints them).
    """
    import simgen
    from synth.solve import solve_into
    from validate import recording as recording_mod

    # Every option before the synthesis: a bad value costs nothing.
    models_top = int(check("--models-top", models_top))
    check("--record-top", record_top)
    check("--motion-top", motion_top)
    check_frames(frames)
    say = (lambda *a: None) if quiet or on_stage is None else on_stage
    protect = [] if isinstance(task, (Task, dict)) else [task]
    task = _as_task(task)
    run_dir = Path(run_dir)
    t0 = time.perf_counter()
    kwargs: dict[str, Any] = {"top": top, "limit": limit}
    if rank_by is not None:
        kwargs["rank_by"] = rank_by
    # The whole run directory is one atomic output: every stage writes into the staging
    # directory (which has the final base name), renamed into place only once validation is
    # written. An interruption or error anywhere leaves no run directory (or the old one).
    with staged_directory(run_dir, force=force, protect=protect) as stage:
        final = _final_paths(stage, run_dir)
        solved = solve_into(task, stage, **kwargs)
        synth_summary = dict(solved.summary, out_dir=str(run_dir))
        t1 = time.perf_counter()
        say(f"synth: {task.topology.notation}, {_count_text(synth_summary)} -> {run_dir} ({t1 - t0:.2f} s)")
        # Worker processes: the plots' (forked now, it imports matplotlib while the models are
        # written), the physics checks' beside the replay (they read only the models), and the
        # recordings' while the plots draw (they need the physics verdict: a recording says what
        # the run says); the blocks end when every worker is done.
        with _Plots(stage, plots) as plotter:
            # From the candidates just written (validate checks each model file against the file).
            solved.candidates.source = str(stage / "candidates.npz")
            written = Run(RunDir(stage), solved.task, solved.candidates)
            models = simgen.write_models(stage, top=models_top, run=written) if models_top else []
            t2 = time.perf_counter()
            say(f"simgen: {len(models)} model(s) in {run_dir / 'models'} ({t2 - t1:.2f} s)")
            popt = dict(physics_options or {})
            if embody and models:
                from embody.files import embody_run, write_embodiment

                chosen = [int(Path(m).stem.split("_")[1]) for m in models]
                built = embody_run(written, np.array([written.candidates.index_of(i) for i in chosen]),
                                   popt.get("embody"))
                write_embodiment(stage, built)
                n_ok = sum(c.buildable for c in built.candidates)
                t2b = time.perf_counter()
                say(f"embody: {n_ok} of {len(built.candidates)} candidate(s) buildable (certified clearance > 0 "
                    f"along the motion; searched where the default collides) ({t2b - t2:.2f} s)")
                t2 = t2b
            times: dict[str, float] = {}

            def record_run(report) -> None:
                # Once the physics verdict is known: a recording says what the run says.
                times["physics"] = time.perf_counter()
                if record and res.traces:
                    verdict = bool(res.report.passed) and (report is None or report.passed)
                    res.recordings = write_run_recordings(
                        rec_out, stage, res, solved.task, solved.candidates.candidate_count,
                        physics=report.to_dict() if report is not None else None, passed=verdict)

            # The recordings are committed after their worker ends (the deferred block closes first).
            with Outputs(stage) as rec_out, recording_mod.deferred() if record else contextlib.nullcontext(), \
                    _Physics(stage, bool(physics and models), popt) as phys_checks:
                res = replay_run(stage, tol_pos=tol_pos, tol_rot=tol_rot, frames=frames, record_top=record_top,
                                 record=record, motion_top=motion_top, progress=progress, report_run=run_dir,
                                 record_later=True)
                t3 = time.perf_counter()
                phys = _physics_and_plots(stage, phys_checks, plotter, record_run)
        t4 = time.perf_counter()
    tp = times.get("physics", t4)
    passed = bool(res.report.passed) and (phys is None or phys.passed)
    rep = res.report
    recordings = [final(p) for p in res.recordings]
    say(f"validate: {rep.selection.count} candidate(s) replayed in MuJoCo ({t3 - t2:.2f} s)")
    if phys is not None:
        say(f"physics: {len(phys.candidates)} candidate(s) checked under gravity ({tp - t3:.2f} s)")
    return RunSummary(
        run_dir=str(run_dir),
        passed=passed,
        synth=synth_summary,
        models=[final(p) for p in models],
        report=rep,
        recordings=recordings,
        seconds={"synth": t1 - t0, "simgen": t2 - t1, "validate": t3 - t2, "physics": tp - t3,
                 "recordings and plots": t4 - tp},
        physics=phys,
    )


class _Physics:
    """The physics checks of the candidates with a model in ``stage/models``
    (:func:`validate.physics.check_physics`), started in a forked worker when the block opens,
    so that they run beside the replay; :meth:`result` waits for them and writes their files
    (in this process: the manifest has one writer). In sequence, after the replay, where forking
    is not safe (no ``fork``, a daemonic process, other Python threads running). ``enabled``
    false: no checks, :meth:`result` is ``None``. Leaving the block ends a worker still running
    (the stage is being discarded) or waits for one that finished."""

    def __init__(self, stage: Path, enabled: bool, options: dict | None = None):
        from hands_kernel.forked import Forked

        self.stage, self.enabled, self.options = stage, enabled, dict(options or {})
        self._worker: Forked | None = None
        self._report = None

    def __enter__(self) -> _Physics:
        from hands_kernel.forked import Forked, can_fork

        if self.enabled and can_fork():
            self._worker = Forked(_check_physics, self.stage, self.options)
        return self

    @property
    def forked(self) -> bool:
        return self._worker is not None

    def result(self):
        """The physics report (its files written), or ``None`` when not enabled."""
        from validate import physics as physics_mod

        if not self.enabled:
            return None
        if self._report is None:
            checked = self._worker.result() if self._worker is not None else _check_physics(self.stage, self.options)
            physics_mod.write_physics(self.stage, checked)
            self._report = checked.report
        return self._report

    def __exit__(self, kind, exc, tb) -> None:
        if self._worker is not None:
            self._worker.close(stop=kind is not None)


def _check_physics(stage: Path, options: dict):
    from validate import physics as physics_mod

    return physics_mod.check_physics(stage, **options)


class _Plots:
    """The run's plots (:func:`validate.plots.plot_run`, from the files already written), drawn
    by a worker forked when the block opens: it imports matplotlib while this process writes the
    models and loads the run (on one CPU), then waits for :meth:`draw`; this process records the
    files (the manifest has one writer). Drawn here where forking is not safe; ``enabled``
    false: no plots. Leaving the block ends a worker that has not finished."""

    def __init__(self, stage: Path, enabled: bool):
        from hands_kernel.forked import Waiting

        self.stage, self.enabled = stage, enabled
        self._worker: Waiting | None = None

    def __enter__(self) -> _Plots:
        from hands_kernel.forked import Waiting, can_fork
        from validate import plots as plots_mod

        if self.enabled and can_fork():
            self._worker = Waiting(_draw_plots, plots_mod.prepare)
        return self

    def draw(self, physics: dict | None) -> list[Path]:
        """Draw the plots (in the worker where one was forked) and commit them into ``stage/plots``."""
        from validate import plots as plots_mod

        if self._worker is None:
            return plots_mod.plot_run(self.stage, physics=physics)
        self._worker.start(self.stage, physics)
        # The worker returns the PNG bytes; this process writes them (one writer per directory).
        return plots_mod.plot_pngs(self._worker.result(), self.stage / plots_mod.PLOTS_DIR)

    def __exit__(self, kind, exc, tb) -> None:
        if self._worker is not None:
            self._worker.close(stop=kind is not None)


def _draw_plots(stage: Path, physics: dict | None) -> dict[str, bytes]:
    from validate import plots as plots_mod

    return plots_mod.render_run_plots(stage, physics=physics)


def _physics_and_plots(stage: Path, phys: _Physics, plots: _Plots, then=None):
    """The physics report (or ``None``; its files written first, as its errors come first), then
    ``then(report)`` (the recordings), then the plots (``stage/plots/*.png``) with the physics figure."""
    report = phys.result()
    if then is not None:
        then(report)
    if plots.enabled:
        plots.draw(report.to_dict() if report is not None else None)
    return report


def _final_paths(stage: Path, run_dir: Path):
    """``path under the staging directory -> str(the same path under run_dir)``."""
    def final(p) -> str:
        try:
            return str(run_dir / Path(p).relative_to(stage))
        except ValueError:
            return str(p)
    return final


def _count_text(s) -> str:
    try:
        text = f"{s['candidate_count']} candidate(s)"
        if s["stored"] != s["candidate_count"]:
            text += f", {s['stored']} kept"
        return text + f", {s['verified']} verified by synth"
    except (KeyError, TypeError):
        return "done"


def run_example(name: str, run_dir, **kwargs) -> RunSummary:
    """:func:`run_task` on the built-in example ``name``."""
    ex = examples_mod.get(name)
    task = task_from_dict(ex.task(), f"example {name}")
    return run_task(task, run_dir, **kwargs)


# --------------------------------------------------------------------------------------------
# Regression job
# --------------------------------------------------------------------------------------------
def baseline_path(name: str) -> Path:
    return BASELINE_DIR / f"{name}.json"


def summary_from_run(name: str, run_dir) -> dict:
    """The baseline record of an example's run directory (read from its documented files)."""

    from hands_kernel.candidates import load_candidates

    run_dir = Path(run_dir)
    task = load_task(run_dir / "task.json")
    cands = load_candidates(run_dir)
    vpath = run_dir / "validation.json"
    val = ValidationReport.from_json(read_json(vpath, "validation report"), str(vpath))
    cl = val.candidates
    return {
        "example": name,
        "definition": examples_mod.get(name).definition,
        "topology": task.topology.notation,
        "length_scale": task.length_scale,
        "candidates": {"enumerated": int(cands.candidate_count), "stored": int(cands.count),
                       "passed": int(sum(c.passed for c in cl))},
        "passed": bool(val.passed),
        "max_position_error": max((c.max_position_error for c in cl), default=0.0),
        "max_orientation_error": max((c.max_orientation_error for c in cl), default=0.0),
        "tolerance": {"position": val.tolerance.position, "orientation": val.tolerance.orientation},
        "task_poses": dq.canonical_sign(task.poses).tolist(),
    }


def compare(stored: dict, now: dict) -> list[str]:
    """What changed between a stored baseline and a new summary (empty: no regression)."""
    out = []
    if stored.get("definition") != now["definition"]:
        out.append(f"example definition changed ({stored.get('definition')} -> {now['definition']})")
    # The same definition computes the same task up to the last bits of its floats, which differ
    # between CPUs and library builds: only a difference above round-off is a change.
    a, b = np.asarray(stored.get("task_poses", []), float), np.asarray(now.get("task_poses", []), float)
    if a.shape != b.shape or a.size == 0:
        out.append(f"task changed (pose array {a.shape} -> {b.shape})")
    else:
        d = np.abs(dq.canonical_sign(a) - dq.canonical_sign(b))
        diff = float(max(d[..., :4].max(), d[..., 4:].max() / now["length_scale"]))
        if diff > TASK_ROUNDOFF:
            out.append(f"task changed (poses differ by up to {diff:.3g} relative, more than round-off "
                       f"{TASK_ROUNDOFF:g})")
    for key in ("enumerated", "stored", "passed"):
        a, b = stored.get("candidates", {}).get(key), now["candidates"][key]
        if a != b:
            out.append(f"{key} candidates {a} -> {b}")
    if stored.get("passed") != now["passed"]:
        out.append(f"verdict {_verdict(stored.get('passed'))} -> {_verdict(now['passed'])}")
    L = now["length_scale"]
    for key, floor, unit in (("max_position_error", RESIDUAL_FLOOR * L, ""),
                             ("max_orientation_error", RESIDUAL_FLOOR, " rad")):
        bound = RESIDUAL_GROWTH * max(float(stored.get(key, 0.0)), floor)
        if now[key] > bound:
            out.append(f"{key} {now[key]:.3e}{unit} exceeds {RESIDUAL_GROWTH:g} x the stored "
                       f"{float(stored.get(key, 0.0)):.3e}{unit} (bound {bound:.3e}{unit})")
    return out


def _verdict(p) -> str:
    return "pass" if p else ("fail" if p is not None else "none")


def regress(names=None, *, update: bool = False, quiet: bool = False,
            on_row: Callable[[dict], None] | None = None, junit: bool = False) -> tuple[bool, list[dict]]:
    """Run the examples ``names`` (default: all) and compare with (or, ``update``, write) baselines.

    Returns ``(ok, rows)``; each row has ``example``, ``status`` ("ok", "regressed",
    "updated", "no baseline"), ``changes``, the new ``summary`` and ``seconds``; with ``junit``
    also ``suite``, the example's :class:`validate.junit.Suite` (its candidates' kinematic cases,
    read from its run before the temporary directory goes, and one ``baseline`` case). Prints
    nothing: ``on_row`` (unless ``quiet``) receives each row as its example finishes (the CLI
    prints it).
    """
    names = list(names) if names else examples_mod.names()
    for n in names:
        examples_mod.get(n)  # unknown names are bad input before anything runs
    rows = []
    with tempfile.TemporaryDirectory(prefix="validate-regress-") as tmp:
        for n in names:
            t = time.perf_counter()
            run_example(n, Path(tmp) / n, quiet=True, record=False, models_top=1, progress=False,
                        physics=False, plots=False)  # the baselines are kinematic
            now = summary_from_run(n, Path(tmp) / n)
            path = baseline_path(n)
            if update:
                write_json(path, now)
                status, changes = "updated", []
            elif not path.exists():
                status, changes = "no baseline", [f"{path} not found (run `python -m validate regress --update`)"]
            else:
                stored = read_json(path, "baseline")
                changes = compare(stored, now)
                status = "regressed" if changes else "ok"
            rows.append({"example": n, "status": status, "changes": changes, "summary": now,
                         "seconds": time.perf_counter() - t})
            if junit:
                rows[-1]["suite"] = _regress_suite(n, Path(tmp) / n, status, changes)
            if not quiet and on_row is not None:
                on_row(rows[-1])
    ok = all(r["status"] in ("ok", "updated") for r in rows)
    return ok, rows


def _regress_suite(name: str, run_dir: Path, status: str, changes: list[str]):
    """The JUnit suite of one example of :func:`regress`."""
    from validate import junit

    suite = junit.run_suite(run_dir, name=name, checks=("kinematic",))
    failure = None if status in ("ok", "updated") else f"{status}: " + "; ".join(changes)
    suite.cases.append(junit.single_case("baseline", "baseline", failure=failure,
                                         output=f"compared with {baseline_path(name)}"))
    return suite
