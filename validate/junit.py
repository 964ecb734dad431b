"""JUnit XML of a run's verdicts, built from the run's own result files (docs/CONVENTIONS.md, Section 18).

One test case per candidate and check; a check is one result file's verdict:

==========  =====================================================================================
kinematic   ``validation.json`` (with ``validation.npz``): every fingertip within the tolerances
collision   ``physics.json``: ``self_collision`` and ``embodiment.certified_clearance`` > 0
actuation   ``physics.json``: ``drive.drivable``, no ``saturated`` joint, the tracking error
tolerance   ``tolerance.json``: the p95 within the budget
buildable   ``embodiment.json``: a collision-free embodiment along the whole motion
==========  =====================================================================================

A check's file lists the candidates it judged; a candidate of the run that another checked file
lists but this one does not gets a ``skipped`` case saying why, so a suite always holds
candidates x checks cases. The file records no time (the run directory's bytes do not depend on
when the run was made). Library code: it reads and returns; :mod:`binary_hands.commands.reports`
writes the file.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hands_kernel.errors import InputError
from hands_kernel.fileio import read_json
from hands_kernel.rundir import RunDir
from validate.verdicts import actuation_problems, collision_problems
from validate.verdicts import mm as _mm

__all__ = ["CHECKS", "Case", "Suite", "run_suite", "junit_xml", "single_case"]

#: The checks, in the order a suite lists them, and the file each one reads.
CHECKS = {"kinematic": "validation.json", "collision": "physics.json", "actuation": "physics.json",
          "tolerance": "tolerance.json", "buildable": "embodiment.json"}


@dataclass(frozen=True)
class Case:
    """One test case: ``check`` (a key of :data:`CHECKS`, or ``baseline`` / ``task`` for a case
    about a whole run) named ``name`` (``candidate <id>``); ``failure``, ``error`` or ``skipped``
    (one line each) or none of them (a pass); ``output``: the figures behind the verdict."""

    check: str
    name: str
    failure: str | None = None
    skipped: str | None = None
    output: str = ""
    error: str | None = None


@dataclass
class Suite:
    name: str
    cases: list[Case] = field(default_factory=list)


def _read(run: Path, name: str, what: str) -> Any:
    """A result file of the run, as the input rule reads it (the tool's own bytes, no link)."""
    return read_json(RunDir(run).check_file(name, what), what)


# ----------------------------------------------------------------------------- kinematic
def _kinematic(run: Path) -> dict[int, Case]:
    v = _read(run, "validation.json", "validation report")
    tol = v.get("tolerance", {})
    tp, tr = float(tol.get("position", 0.0)), float(tol.get("orientation", 0.0))
    names = v.get("task", {}).get("fingertip_names") or []
    detail: dict[int, list[str]] = {}
    for f in v.get("failures") or []:
        if "motion" in f:
            line = f"motion: {f['motion']}"
        else:
            line = (f"fingertip {f['fingertip']} ({f['name']}) at task position {f['position']}: position error "
                    f"{f['position_error']:.3e} (tol {tp:.3g}), orientation error {f['orientation_error']:.3e} rad "
                    f"(tol {tr:.3g})")
        detail.setdefault(int(f["id"]), []).append(line)
    for mf in v.get("model_failures") or []:
        for problem in mf.get("problems", []):
            detail.setdefault(int(mf["id"]), []).append(f"model {mf['path']}: {problem}")
    entries = {int(e["id"]): e for e in v.get("candidates", [])}
    ids, passed, worst = _npz_verdicts(run, entries)
    cases = {}
    for cid, ok in zip(ids, passed):
        e = entries.get(cid)
        out = (f"max position error {e['max_position_error']:.3e} (tol {tp:.3g}), max orientation error "
               f"{e['max_orientation_error']:.3e} rad (tol {tr:.3g})") if e else ""
        if ok and cid not in detail:
            cases[cid] = Case("kinematic", f"candidate {cid}", output=out)
            continue
        lines = detail.get(cid) or [_worst_line(worst.get(cid), names, tp, tr)]
        more = f" (and {len(lines) - 1} more)" if len(lines) > 1 else ""
        cases[cid] = Case("kinematic", f"candidate {cid}", failure=lines[0] + more, output="\n".join([out, *lines]))
    return cases


def _npz_verdicts(run: Path, entries: dict) -> tuple[list[int], list[bool], dict]:
    """Every validated candidate's id and verdict (validation.npz holds them all; validation.json
    may list only some), and for each failing one its worst fingertip and position."""
    if not (run / "validation.npz").is_file():
        return list(entries), [bool(e["passed"]) for e in entries.values()], {}
    npz = RunDir(run).check_file("validation.npz", "residual arrays")
    try:
        with np.load(npz, allow_pickle=False) as z:
            ids = [int(i) for i in z["ids"]]
            passed = [bool(p) for p in z["passed"]]
            pe, oe = np.asarray(z["position_error"], float), np.asarray(z["orientation_error"], float)
    except (OSError, ValueError, KeyError) as exc:
        raise InputError(f"{npz}: not a readable validation.npz ({exc.__class__.__name__}: {exc})") from None
    worst = {}
    for n, (cid, ok) in enumerate(zip(ids, passed)):
        if not ok:
            i, k = np.unravel_index(int(np.argmax(pe[n])), pe[n].shape)
            worst[cid] = (int(i) + 1, int(k) + 1, float(pe[n, i, k]), float(oe[n].max()))
    return ids, passed, worst


def _worst_line(w, names: Sequence[str], tp: float, tr: float) -> str:
    if w is None:
        return "failed (validation.json names no failure)"
    i, k, p, o = w
    name = f" ({names[i - 1]})" if i - 1 < len(names) else ""
    return (f"fingertip {i}{name} at task position {k}: position error {p:.3e} (tol {tp:.3g}); largest "
            f"orientation error {o:.3e} rad (tol {tr:.3g})")


# ----------------------------------------------------------------------------- physics
def _collision(c: dict) -> Case:
    emb = c["embodiment"]
    out = (f"certified clearance {_mm(emb['certified_clearance'])} ({emb['used']} embodiment, closest "
           f"{emb['closest_parts'][0]} and {emb['closest_parts'][1]} at frame {emb['frame']}); MuJoCo clearance "
           f"{_mm(c['mujoco_clearance'])}")
    problems = [p.message for p in collision_problems(c)]
    return Case("collision", f"candidate {c['id']}", failure="; ".join(problems) or None,
                output="\n".join([out, *problems]))


def _actuation(c: dict, tol: dict) -> Case:
    d = c["drive"]
    problems = [p.message for p in actuation_problems(c, tol)]
    out = f"{d['message']}; duration {d['duration_s']:.3g} s, hand mass {d['hand_mass_kg'] * 1e3:.1f} g"
    return Case("actuation", f"candidate {c['id']}", failure="; ".join(problems) or None,
                output="\n".join([out, *problems]))


def _physics(run: Path) -> tuple[dict[int, Case], dict[int, Case]]:
    p = _read(run, "physics.json", "physics report")
    col, act = {}, {}
    for c in p.get("candidates", []):
        col[int(c["id"])] = _collision(c)
        act[int(c["id"])] = _actuation(c, p.get("tolerance", {}))
    return col, act


# ----------------------------------------------------------------------------- tolerance, buildable
def _tolerance(run: Path) -> dict[int, Case]:
    t = _read(run, "tolerance.json", "tolerance report")
    bud = t.get("budget", {})
    cases = {}
    for e in t.get("candidates", []):
        out = (f"p95 position {e['p95_position']:.3e} (budget {bud.get('position')}), p95 orientation "
               f"{e['p95_orientation']:.3e} rad (budget {bud.get('orientation')}), {t.get('samples')} samples")
        fail = None
        if not e["within_budget"]:
            worst = max(((f["fingertip"], f["name"], q["position"], q["position_error"]["p95"])
                         for f in e["fingertips"] for q in f["positions"]), key=lambda w: w[3])
            fail = (f"p95 beyond the budget: fingertip {worst[0]} ({worst[1]}) at task position {worst[2]}, "
                    f"p95 position {worst[3]:.3e}; " + out)
        cases[int(e["id"])] = Case("tolerance", f"candidate {e['id']}", failure=fail, output=out)
    return cases


def _buildable(run: Path) -> dict[int, Case]:
    emb = _read(run, "embodiment.json", "embodiment file")
    cases = {}
    for c in emb.get("candidates", []):
        cases[int(c["id"])] = Case("buildable", f"candidate {c['id']}", output=str(c.get("verdict", "")),
                                   failure=None if c["buildable"] else str(c.get("verdict", "not buildable")))
    return cases


_READERS = {"kinematic": _kinematic, "tolerance": _tolerance, "buildable": _buildable}


def run_suite(run_dir: str | Path, name: str | None = None, checks: Iterable[str] | None = None) -> Suite:
    """The suite of run directory ``run_dir``: for each of ``checks`` (default: every check whose
    file the run holds) and each candidate any of them judged, one case. A check named in ``checks``
    whose file is missing is bad input (the command that should have written it did not)."""
    run = Path(run_dir)
    wanted = list(CHECKS) if checks is None else list(checks)
    by_check: dict[str, dict[int, Case]] = {}
    physics = None
    for check in wanted:
        if not (run / CHECKS[check]).is_file():
            if checks is None:
                continue
            raise InputError(f"{run / CHECKS[check]}: not found, the {check} check has no result to report")
        if check in ("collision", "actuation"):
            physics = physics or _physics(run)
            by_check[check] = physics[0] if check == "collision" else physics[1]
        else:
            by_check[check] = _READERS[check](run)
    ids: list[int] = []
    for cases in by_check.values():
        ids += [i for i in cases if i not in ids]
    suite = Suite(name or run.name)
    for cid in ids:
        for check, cases in by_check.items():
            suite.cases.append(cases.get(cid) or Case(
                check, f"candidate {cid}", skipped=f"not checked: {CHECKS[check]} has no result for candidate {cid}"))
    return suite


def single_case(check: str, name: str, failure: str | None = None, error: str | None = None,
                output: str = "") -> Case:
    """A case about something other than one candidate (regress's baseline, a sweep task that erred)."""
    return Case(check, name, failure=failure, error=error, output=output)


def junit_xml(suites: Sequence[Suite], name: str = "binary-hands") -> str:
    """The JUnit XML text (Jenkins/Ant layout: ``testsuites`` > ``testsuite`` > ``testcase`` with
    ``failure``, ``error`` or ``skipped`` and ``system-out``); classnames ``<suite>.<check>``."""
    root = ET.Element("testsuites", name=name)
    totals = dict.fromkeys(("tests", "failures", "errors", "skipped"), 0)
    for s in suites:
        counts = {"tests": len(s.cases), "failures": sum(c.failure is not None for c in s.cases),
                  "errors": sum(c.error is not None for c in s.cases),
                  "skipped": sum(c.skipped is not None for c in s.cases)}
        el = ET.SubElement(root, "testsuite", {"name": s.name, **{k: str(v) for k, v in counts.items()}})
        for k, v in counts.items():
            totals[k] += v
        for c in s.cases:
            tc = ET.SubElement(el, "testcase", name=c.name, classname=f"{s.name}.{c.check}")
            if c.error is not None:
                ET.SubElement(tc, "error", message=c.error, type=c.check).text = c.error
            elif c.failure is not None:
                ET.SubElement(tc, "failure", message=c.failure, type=c.check).text = c.output or c.failure
            elif c.skipped is not None:
                ET.SubElement(tc, "skipped", message=c.skipped)
            if c.output and c.failure is None:  # a failure's text holds its figures already
                ET.SubElement(tc, "system-out").text = c.output
    for k, v in totals.items():
        root.set(k, str(v))
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"

