"""``binary-hands design TASK``: the task's fingertip poses under every hand this tool synthesises,
each through the whole pipeline, and one table ranking the hands by their best design's verdict.

Which hands
-----------
A task fixes its topology, but its poses do not: the same fingertip poses can be asked of any
tree with as many fingertips. The hands tried are the trees the exact synthesis covers (wristed
binary hands, full or pruned by pairs: :func:`synth.type_synthesis.binary_hands_with`) with the
task's fingertip count, each with every distinct **assignment of the task's fingertips to its
leaves** (:func:`synth.type_synthesis.fingertip_orders`: which fingertips share a split is part
of the hand). One (topology, assignment) is a *hand type*; its task is the task file with
``topology`` replaced and the ``fingertips`` entries reordered, every pose and name as given.
Pre-designed joints (``fixed_axes``) are kept where they still apply: the joint's edge carries
the same task fingertips, and the joints it is solved with (its split's, or the wrist's) are all
kept too (:func:`synth.type_synthesis.map_fixed_axes`); elsewhere they are dropped and the table
says so. The hand type that is the task's own topology and fingertip order runs the task file
exactly as given, so its row is what ``binary-hands run`` reports for the task.

Each hand type is one run directory ``DIR/types/NN`` made by :func:`binary_hands.pipeline.run_task`
(synthesis, models, MuJoCo replay, physics; plots and recordings are left to ``run``). The runs
are independent: with ``--workers``/``--scheduler`` they are Dask tasks
(:func:`binary_hands.sweep.connect`, the sweep's cluster; workers write into ``DIR`` and need to
see the same file system).

The verdict columns
-------------------
:data:`COLUMNS` is the one place that says what a design's verdict is made of: each column reads
its value for one candidate from the run directory's result files (:class:`RunFiles`), and says
whether it is a gate (pass/fail) or a figure (better higher or lower). A candidate's verdict is
its gates first, then its figures, in the order of :data:`COLUMNS`; a hand type's best design is
the candidate with the best verdict among those every check ran on; hand types are ranked by
their best design's verdict (hand types whose runs failed come last). A new verdict (an
embodiment's buildability or mass, actuators' drivability) is one more :class:`Column` reading
its file.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hands_kernel.errors import InputError
from hands_kernel.fileio import record_everything
from hands_kernel.limits import check
from hands_kernel.outputs import Outputs
from hands_kernel.rundir import EMBODIMENT, PHYSICS, TOLERANCE, VALIDATION, RunDir
from hands_kernel.staging import staged_directory
from synth import families
from synth.task import Task, load_task, task_from_dict
from synth.topology import Topology, parse
from synth.type_synthesis import (
    binary_hands_with,
    canonical,
    fingertip_orders,
    labelled_key,
    map_fixed_axes,
    order_count,
)

__all__ = ["Column", "COLUMNS", "RunFiles", "HandType", "hand_types", "read_row", "rank_rows", "run_type",
           "design", "DesignResult", "MAX_HAND_TYPES", "DESIGN", "PLOT", "TYPES_DIR", "DESIGN_FORMAT"]

DESIGN = "design.json"
PLOT = "design.png"
TYPES_DIR = "types"
DESIGN_FORMAT = "binary-hands-design/1"
#: Hand types one design runs without ``--types``: 105 for 5 fingertips; 6 have 945 (give --types).
MAX_HAND_TYPES = 128


# -- the verdict columns: the one place a new verdict is added ---------------------------------------
class RunFiles:
    """A run directory's result files, each read once through the input rule
    (:meth:`hands_kernel.rundir.RunDir.read_json`: listed in the run's manifest, unchanged):
    ``entry(name, id)`` is candidate ``id``'s entry in the ``candidates`` list of ``name`` (``None``
    where the run has no such file or the file no such entry)."""

    def __init__(self, run_dir: Path):
        self.run = RunDir(Path(run_dir))
        self._files: dict[str, Any] = {}

    def json(self, name: str) -> Any:
        if name not in self._files:
            present = os.path.lexists(self.run / name)
            self._files[name] = self.run.read_json(name, name) if present else None
        return self._files[name]

    def entry(self, name: str, cid: int) -> dict | None:
        data = self.json(name)
        if not isinstance(data, dict):
            return None
        for c in data.get("candidates", []):
            if c.get("id") == cid:
                return c
        return None

    def value(self, name: str, cid: int, key: str) -> Any:
        e = self.entry(name, cid)
        return None if e is None else e.get(key)


@dataclass(frozen=True)
class Column:
    """One verdict of a design. ``kind``: ``"gate"`` (``True`` passes; ``None``: not checked) or
    ``"higher"`` / ``"lower"`` (a figure, better when higher / lower; ``None``: not measured).
    ``read(files, id)`` gives candidate ``id``'s value from its run directory's files. ``check``:
    the file that holds it (a candidate is "checked" by a column when that file lists it)."""

    name: str
    kind: str
    label: str
    unit: str
    check: str
    read: Callable[[RunFiles, int], Any]
    fmt: str = ".3g"
    #: ``bound(files, id)``: the value is only a bound (shown with ">="), where a check says so
    bound: Callable[[RunFiles, int], bool] | None = None


def _drive(files: RunFiles, cid: int) -> dict:
    d = files.value(PHYSICS, cid, "drive")
    return d if isinstance(d, dict) else {}


def _peak_required_torque(files: RunFiles, cid: int) -> float | None:
    """The largest torque any joint needs along the motion (inverse dynamics, physics.json's drive)."""
    peaks = [j.get("peak_torque_nm") for j in _drive(files, cid).get("joints", [])]
    peaks = [p for p in peaks if isinstance(p, (int, float))]
    return max(peaks) if peaks else None


COLUMNS: tuple[Column, ...] = (
    Column("kinematic", "gate", "kinematic", "", VALIDATION, lambda f, cid: f.value(VALIDATION, cid, "passed")),
    Column("physics", "gate", "physics", "", PHYSICS, lambda f, cid: f.value(PHYSICS, cid, "passed")),
    # the passive embodiment's certificate (embodiment.json, searched where the default collides);
    # after physics: physics builds the hand again with its actuators' cases and may search again
    Column("buildable", "gate", "buildable", "", EMBODIMENT, lambda f, cid: f.value(EMBODIMENT, cid, "buildable")),
    # clearance beyond the physics check's horizon is reported as the horizon, a lower bound
    Column("clearance", "higher", "clearance", "m", PHYSICS, lambda f, cid: f.value(PHYSICS, cid, "min_clearance"),
           bound=lambda f, cid: bool(f.value(PHYSICS, cid, "clearance_is_bound"))),
    Column("peak_torque", "lower", "peak torque", "N m", PHYSICS, _peak_required_torque),
    Column("mass", "lower", "mass", "kg", PHYSICS, lambda f, cid: _drive(f, cid).get("hand_mass_kg")),
    Column("tolerance_p95", "lower", "tolerance p95", "L", TOLERANCE,
           lambda f, cid: f.value(TOLERANCE, cid, "p95_position_relative")),
)


def _verdict_key(values: dict) -> tuple:
    """A candidate's verdict as a sort key (smaller is better): gates (pass, then not checked,
    then fail), then figures (a missing figure after every measured one)."""
    key: list = []
    for c in COLUMNS:
        v = values.get(c.name)
        if c.kind == "gate":
            key.append(0 if v is True else 1 if v is None else 2)
        else:
            key.append(math.inf if v is None else (-v if c.kind == "higher" else v))
    return tuple(key)


def read_row(run_dir: Path) -> dict:
    """A hand type's row from its run directory's result files (:data:`COLUMNS`): counts, and every
    checked candidate's verdict values, best first (``best`` is the first).

    The candidates considered are those every check that ran lists (a physics run checks the
    models written, the best ``--top K`` by synth's rank); counts say how many passed each gate.
    """
    files = RunFiles(run_dir)
    val = files.json(VALIDATION)
    if not isinstance(val, dict):
        raise InputError(f"{Path(run_dir) / VALIDATION}: missing (the run did not finish)")
    ids = [int(c["id"]) for c in val.get("candidates", [])]
    ran = [c for c in COLUMNS if files.json(c.check) is not None]
    checked = [cid for cid in ids if all(files.entry(c.check, cid) is not None for c in ran)]
    rows = []
    for cid in checked:
        values = {c.name: c.read(files, cid) for c in COLUMNS}
        values["bounds"] = [c.name for c in COLUMNS if c.bound is not None and c.bound(files, cid)]
        values["id"] = cid
        values["rank"] = files.value(VALIDATION, cid, "rank")
        rows.append(values)
    rows.sort(key=lambda v: (_verdict_key(v), v["rank"]))
    summary = files.json("candidates.json") or {}
    gates = {}
    for c in COLUMNS:
        if c.kind == "gate" and c in ran:
            listed = [cid for cid in ids if files.entry(c.check, cid) is not None]
            gates[c.name] = {"passed": sum(c.read(files, cid) is True for cid in listed), "checked": len(listed)}
    return {
        "candidate_count": summary.get("candidate_count"),
        "stored": summary.get("stored"),
        "verified": summary.get("verified"),
        "gates": gates,
        "best": rows[0] if rows else None,
        "designs": rows,
    }


def rank_rows(rows: list[dict]) -> list[dict]:
    """Hand-type rows best first: by their best design's verdict, then their order; errors last."""
    def key(r):
        best = r.get("best")
        if r.get("error") is not None or best is None:
            return (1, (), r["index"])
        return (0, _verdict_key(best), r["index"])

    ranked = sorted(rows, key=key)
    for k, r in enumerate(ranked, 1):
        r["rank"] = k
    return ranked


def passes(best: dict | None) -> bool:
    """Whether a design passes every gate that was checked (and was checked by the kinematic one)."""
    if best is None or best.get("kinematic") is not True:
        return False
    return all(best.get(c.name) is not False for c in COLUMNS if c.kind == "gate")


# -- hand types ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class HandType:
    """One hand tried: ``topology`` carrying task fingertip ``order[i]`` (0-based) on leaf ``i``.

    ``task``: the task object run for it; ``own``: it is the task's own topology and fingertip
    order (the task file as given); ``kept``/``dropped``: pre-designed joints kept (joint
    indices of this topology) and dropped (joint indices of the task's topology)."""

    index: int
    topology: Topology
    order: tuple[int, ...]
    own: bool
    task: dict
    kept: tuple[int, ...] = ()
    dropped: tuple[int, ...] = ()

    @property
    def run_dir(self) -> str:
        return f"{TYPES_DIR}/{self.index:02d}"

    @property
    def fingertips(self) -> str:
        """The task's fingertips on the leaves, 1-based, in the notation's leaf order."""
        return ",".join(str(i + 1) for i in self.order)


def _parse_types(specs: Sequence[str], task: Task) -> list[tuple[Topology, list[tuple[int, ...]] | None]]:
    """``--types`` entries ``NOTATION`` or ``NOTATION:ORDER`` (the task's fingertips, 1-based, on the
    notation's leaves in order): a covered topology with the task's fingertip count each."""
    B = task.fingertip_count
    out: list[tuple[Topology, list[tuple[int, ...]] | None]] = []
    for spec in specs:
        text, _, order_text = spec.partition(":")
        topo = parse(text)
        problem = families.binary_family_problem(topo)
        if problem is not None:
            raise InputError(f"--types {spec!r}: this synthesis does not cover {topo.notation} ({problem})")
        if topo.fingertip_count != B:
            raise InputError(f"--types {spec!r}: {topo.notation} has {topo.fingertip_count} fingertip(s), the task "
                             f"{B}")
        if not order_text:
            out.append((topo, None))
            continue
        try:
            order = tuple(int(x) - 1 for x in order_text.split(","))
        except ValueError:
            order = ()
        if sorted(order) != list(range(B)):
            raise InputError(f"--types {spec!r}: after ':' give the task's fingertips 1..{B}, each once, in the "
                             f"order of the notation's leaves (such as {','.join(str(i) for i in range(1, B + 1))})")
        out.append((topo, [order]))
    return out


def hand_types(task: Task, types: Sequence[str] | None = None) -> list[HandType]:
    """The hand types a design of ``task`` tries (module docstring), in order: topologies in
    canonical order, each with its fingertip assignments (the task's own first where it is one).

    :class:`InputError` for a ``--types`` entry that is not a covered topology with the task's
    fingertip count, and for more than :data:`MAX_HAND_TYPES` hand types without ``--types``.
    """
    B = task.fingertip_count
    if types:
        chosen = _parse_types(types, task)
        for topo, orders in chosen:
            if orders is None and order_count(topo) > MAX_HAND_TYPES:
                raise InputError(f"--types {topo.notation}: {order_count(topo)} fingertip assignments, more than "
                                 f"{MAX_HAND_TYPES}; choose one with {topo.notation}:ORDER")
    else:
        # (2B - 3)!! leaf-labelled binary trees with B leaves: counted before any is built
        total = math.prod(range(2 * B - 3, 0, -2))
        if total > MAX_HAND_TYPES:
            raise InputError(f"{task.source}: {B} fingertips hang on the binary-hand topologies in {total} ways, "
                             f"more than {MAX_HAND_TYPES}; choose with --types NOTATION[:ORDER]")
        chosen = [(t, None) for t in binary_hands_with(B)]
    own_key = labelled_key(task.topology, tuple(range(B)))
    fixed = {int(k): v for k, v in task.raw.get("fixed_axes", {}).items()}
    out: list[HandType] = []
    seen: set[str] = set()
    for topo, orders in chosen:
        topo_c = canonical(topo) if orders is None else topo
        for order in (orders if orders is not None else fingertip_orders(topo_c)):
            key = labelled_key(topo_c, order)
            if key in seen:
                continue
            seen.add(key)
            index = len(out) + 1
            if key == own_key:
                out.append(HandType(index, task.topology, tuple(range(B)), True, task.raw,
                                    tuple(sorted(task.fixed_axes)), ()))
                continue
            kept, dropped = map_fixed_axes(fixed, task.topology, topo_c, order)
            t = {k: v for k, v in task.raw.items() if k not in ("topology", "fingertips", "fixed_axes")}
            t["topology"] = topo_c.notation
            t["fingertips"] = [task.raw["fingertips"][i] for i in order]
            if kept:
                t["fixed_axes"] = {str(k): v for k, v in kept.items()}
            out.append(HandType(index, topo_c, tuple(order), False, t, tuple(kept), tuple(dropped)))
    if len(out) > MAX_HAND_TYPES:
        raise InputError(f"--types: {len(out)} hand types, more than {MAX_HAND_TYPES}; give fewer or add :ORDER")
    return out


# -- running -------------------------------------------------------------------------------------
def run_type(task_json: dict, source: str, run_dir: str, options: dict) -> str | None:
    """One hand type through the pipeline into ``run_dir`` (on a Dask worker or here); ``None`` when
    done, else the one-line reason the run was refused (a degenerate stage, say)."""
    from binary_hands import pipeline

    try:
        task = task_from_dict(task_json, source)
        pipeline.run_task(task, run_dir, quiet=True, progress=False, plots=False, record=False,
                          models_top=options["top"], physics=options["physics"])
        if options.get("tolerance"):
            from validate.manufacturing import tolerance_run

            a, o, j = options["tolerance"]
            tolerance_run(run_dir, top=options["top"], axis_angle=a, axis_offset=o, joint_angle=j,
                          samples=options["samples"], seed=0)
    except InputError as exc:
        return str(exc)
    return None


@dataclass
class DesignResult:
    """What :func:`design` did: the table (``design.json``'s content), the directory and the plot."""

    table: dict
    out_dir: str
    plot: str | None
    seconds: float
    hand_types: list[HandType] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return bool(self.table["passed"])


def _options(top: int, physics: bool, tolerance, samples: int) -> dict:
    top = int(check("design --top", top))
    samples = int(check("--samples", samples))
    tol = None
    if tolerance is not None:
        parts = tolerance.split(",") if isinstance(tolerance, str) else list(tolerance)
        try:
            tol = tuple(float(x) for x in parts)
        except ValueError:
            tol = ()
        if len(tol) != 3:
            raise InputError(f"--tolerance {tolerance!r}: give three numbers AXIS_ANGLE,AXIS_OFFSET,JOINT_ANGLE "
                             f"(radians, task units, radians)")
        tol = tuple(float(check(name, v, f"--tolerance {name[2:]}"))
                    for name, v in zip(("--axis-angle", "--axis-offset", "--joint-angle"), tol, strict=True))
    return {"top": top, "physics": bool(physics), "tolerance": tol, "samples": samples}


def design(task_or_path: Task | str | Path, out_dir: str | Path, *, types: Sequence[str] | None = None, top: int = 4,
           physics: bool = True, tolerance=None, samples: int = 1000, force: bool = False, client=None,
           on_type: Callable[[HandType, str | None], None] | None = None) -> DesignResult:
    """Run every hand type of the task (a :class:`Task` or a task file; :func:`hand_types`) and
    write the ranking into ``out_dir``.

    ``top``: designs per hand type given models and physics checks (the best ``top`` by synth's
    rank); ``physics``: run the physics checks; ``tolerance``: ``(axis angle, axis offset, joint
    angle)`` sigmas for the manufacturing-tolerance Monte Carlo of those designs (``samples``
    each), none by default; ``client``: a Dask client to run the hand types on (else here, one by
    one). ``out_dir`` is one atomic output: a staging directory renamed into place when the table
    is written, so an error or Ctrl-C leaves nothing (or, with ``force``, the previous one).
    ``on_type(hand type, error)`` is called as each run ends. Prints nothing.
    """
    t0 = time.perf_counter()
    task = task_or_path if isinstance(task_or_path, Task) else load_task(task_or_path)
    protect = [] if isinstance(task_or_path, Task) else [task_or_path]
    opts = _options(top, physics, tolerance, samples)
    kinds = hand_types(task, types)
    out = Path(out_dir)
    with staged_directory(out, force=force, protect=protect) as stage:
        errors = _run_all(kinds, task, stage, opts, client, on_type)
        rows = []
        for h in kinds:
            row: dict[str, Any] = {"index": h.index, "run_dir": h.run_dir, "topology": h.topology.notation,
                                   "fingertips": [i + 1 for i in h.order], "own": h.own,
                                   "pre_designed": {"kept": list(h.kept), "dropped": list(h.dropped)},
                                   "error": errors.get(h.index)}
            if row["error"] is None:
                row.update(read_row(stage / h.run_dir))
            rows.append(row)
        ranked = rank_rows(rows)
        table = {
            "format": DESIGN_FORMAT,
            "task": {"file": task.source, "hash": task.content_hash, "topology": task.topology.notation,
                     "fingertips": task.fingertip_count, "positions": task.position_count, "unit": task.unit,
                     "length_scale": task.length_scale},
            "options": {"types": list(types) if types else None, "top": opts["top"], "physics": opts["physics"],
                        "tolerance": list(opts["tolerance"]) if opts["tolerance"] else None,
                        "samples": opts["samples"] if opts["tolerance"] else None},
            "columns": [{"name": c.name, "kind": c.kind, "label": c.label, "unit": c.unit, "file": c.check}
                        for c in COLUMNS],
            "rule": ("a design's verdict: its gates (pass, not checked, fail), then its figures, in the order of "
                     "'columns'; a hand type's best design has the best verdict among the designs every check "
                     "ran on; hand types ranked by their best design's verdict, failed runs last"),
            "passed": any(passes(r.get("best")) for r in ranked),
            "types": ranked,
        }
        record_everything(stage)  # every hand type's run: the tool's files, all of them
        with Outputs(stage) as files:
            files.write_json(stage / DESIGN, table)
            plot = _plot(files, table)
    return DesignResult(table, str(out), str(out / PLOT) if plot else None, time.perf_counter() - t0, kinds)


def _run_all(kinds: list[HandType], task: Task, stage: Path, opts: dict, client, on_type) -> dict[int, str]:
    """Run every hand type into ``stage``; ``{index: error line}`` of those refused."""
    (stage / TYPES_DIR).mkdir()
    errors: dict[int, str] = {}

    def done(h: HandType, err: str | None) -> None:
        if err is not None:
            errors[h.index] = err
        if on_type is not None:
            on_type(h, err)

    def source(h: HandType) -> str:
        return task.source if h.own else f"{task.source} as {h.topology.notation} ({h.fingertips})"

    if client is None:
        for h in kinds:
            done(h, run_type(h.task, source(h), str(stage / h.run_dir), opts))
        return errors
    from distributed import as_completed

    futures = [client.submit(run_type, h.task, source(h), str(stage / h.run_dir), opts, pure=False) for h in kinds]
    owner = {f.key: h for f, h in zip(futures, kinds, strict=True)}
    try:
        for fut in as_completed(futures, loop=client.loop):
            done(owner[fut.key], fut.result())
    finally:
        client.cancel(futures)  # an error or Ctrl-C here: the other runs are not wanted any more
    return errors


# -- the summary plot ----------------------------------------------------------------------------
def _plot(out: Outputs, table: dict) -> bool:
    """``design.png``: each hand type's best clearance, coloured by its best design's gates."""
    from validate.plots import _plt, _png

    rows = table["types"]
    if not rows:
        return False
    plt = _plt()
    fig, ax = plt.subplots(figsize=(max(6.0, 0.45 * len(rows) + 2.5), 4.5))
    labels, heights, colors = [], [], []
    for r in rows:
        best = r.get("best")
        labels.append(f"{r['index']:02d}")
        v = None if best is None else best.get("clearance")
        heights.append(0.0 if v is None else 1e3 * v)
        colors.append("#7f7f7f" if best is None else "#2ca02c" if passes(best) else "#d62728")
    ax.bar(range(len(rows)), heights, color=colors)
    ax.axhline(0.0, color="black", linewidth=0.8)
    ax.set_xticks(range(len(rows)), labels, fontsize=7, rotation=90 if len(rows) > 30 else 0)
    ax.set_xlabel("hand type (rank order; DIR/types/NN)")
    ax.set_ylabel("best design's clearance (mm; < 0: penetration)")
    t = table["task"]
    ax.set_title(f"{Path(t['file']).name}: {t['fingertips']} fingertips, {len(rows)} hand types\n"
                 f"green: its best design passes every check, red: fails one, grey: no design", fontsize=9)
    fig.tight_layout()
    out.write_bytes(out / PLOT, _png(fig))
    return True
