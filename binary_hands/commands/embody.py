"""``binary-hands embody RUN``: the solids that carry a run's designs, searched for a collision-free
embodiment along the whole motion (:func:`embody.files.embody_run`), and ``embodiment.json``.

The embodiment options (:func:`add_embody_options`) are shared with ``run`` and ``physics``, which
build what this command chooses.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from hands_kernel.cli import add_selection, parse_ids
from hands_kernel.limits import arg

__all__ = ["add_parser", "add_embody_options", "embody_options", "format_embodiment"]


def add_embody_options(p: argparse.ArgumentParser, search_default: str = "colliding") -> None:
    """The solids' sizes and the embodiment search's space and budget."""
    from embody.report import DEFAULT_DENSITY, SEARCH_MODES
    from embody.search import DEFAULT_REACH, DEFAULT_WORK

    g = p.add_argument_group("embodiment (the solids; sizes are fractions of the task's length scale L)")
    for name, what in (("link-radius", "link and finger radius (default 0.02)"),
                       ("housing-radius", "joint housing radius (default 0.035)"),
                       ("palm-radius", "palm node radius (default 0.06)")):
        g.add_argument(f"--{name}", default=None, metavar="R", type=arg(f"--{name}"), help=what)
    g.add_argument("--min-housing", default=None, metavar="N", type=arg("--min-housing"),
                   help="shortest housing between its end centres, in housing radii (default 2: the bearing "
                        "seat a link's bending moment needs)")
    g.add_argument("--reach", default=None, metavar="R", type=arg("--reach"),
                   help=f"how far the search moves an attachment along its axis (default {DEFAULT_REACH:g})")
    g.add_argument("--bends", action="store_true", help="let the search bend each link once")
    g.add_argument("--max-link-length", default=None, metavar="R", type=arg("--max-link-length"),
                   help="longest link the search may build (default: none)")
    g.add_argument("--max-mass", default=None, metavar="KG", type=arg("--max-mass"),
                   help="heaviest solids the search may build, kg (default: none)")
    g.add_argument("--density", default=None, metavar="KG_M3", type=arg("--density"),
                   help=f"the parts' density (default {DEFAULT_DENSITY:g}, aluminium)")
    g.add_argument("--work", default=None, metavar="N", type=arg("--work"),
                   help=f"pair distances the search may compute per design (default {DEFAULT_WORK:,}: about two "
                        f"seconds of one core for a 4-fingertip hand; deterministic on any machine)")
    g.add_argument("--time-budget", default=None, metavar="S", type=arg("--time-budget"),
                   help="also stop each design's search after S seconds (the result then depends on the "
                        "machine's speed; default: none)")
    g.add_argument("--search-seed", default=None, metavar="N", type=arg("--search-seed"),
                   help="the search's random seed (default 0)")
    g.add_argument("--search", choices=SEARCH_MODES, default=search_default,
                   help=f"which candidates the search runs for (default {search_default}: those whose default "
                        f"embodiment collides)")


def embody_options(args: argparse.Namespace) -> Any:
    """The :class:`embody.report.EmbodyOptions` of parsed arguments (defaults where not given)."""
    from embody.report import EmbodyOptions

    given = dict(link_radius=args.link_radius, housing_radius=args.housing_radius, palm_radius=args.palm_radius,
                 min_housing=args.min_housing, reach=args.reach, bends=args.bends or None,
                 max_link_length=args.max_link_length, max_mass=args.max_mass, density=args.density,
                 work=args.work, time_budget=args.time_budget, seed=args.search_seed, search=args.search)
    return EmbodyOptions(**{k: v for k, v in given.items() if v is not None})


def format_embodiment(report: Any) -> str:
    """The embodiment table: per candidate the default's and the chosen embodiment's certified
    clearance (mm), the chosen one's mass, and the verdict line."""
    mm = 1e3 * report.unit
    hdr = f"{'id':>6} {'default mm':>11} {'chosen mm':>10} {'mass g':>8} {'search':>14}  verdict"
    lines = [hdr, "-" * len(hdr)]
    for c in report.candidates:
        s = c.chosen
        search = "-" if c.searched is None else f"{c.evaluations} evals"
        lines.append(f"{c.id:>6} {c.default.certificate.clearance * mm:11.3f} {s.certificate.clearance * mm:10.3f} "
                     f"{s.mass * 1e3:8.1f} {search:>14}  {report.verdict(c)}")
    n_ok = sum(c.buildable for c in report.candidates)
    lines.append(f"{'PASS' if report.buildable else 'FAIL'}: {n_ok} of {len(report.candidates)} candidate(s) "
                 f"buildable (certified clearance > 0 along the whole motion)")
    return "\n".join(lines)


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "embody", help="the solids that carry a run's designs: a collision-free embodiment along the whole motion",
        description="Certify the default (common-normal) embodiment of each selected candidate along its whole "
                    "motion and, where it collides, search the attachments along the axes for one that does "
                    "not. Writes RUN/embodiment.json, which models, physics and recordings then build. Exit 0: "
                    "every candidate buildable, 1: a candidate with no collision-free embodiment found (named "
                    "with its closest parts and frame), 2: bad input.")
    p.add_argument("run_dir", metavar="RUN", help="run directory with task.json and candidates.npz")
    add_selection(p, "the candidates with a model in RUN/models, else the best one")
    add_embody_options(p)
    from binary_hands.commands.reports import add_junit

    add_junit(p, checks=("buildable",))
    p.set_defaults(func=_embody)


def _embody(args: argparse.Namespace) -> int:
    import time

    from embody.files import embody_run, write_embodiment
    from hands_kernel.rundir import RunDir
    from synth.task import load_task

    opt = embody_options(args)
    run = RunDir.open(args.run_dir).load(load_task)
    ids = parse_ids(args.ids) if args.ids is not None else None
    if ids is None and args.top is None and not args.all:
        have = sorted((Path(args.run_dir) / "models").glob("cand_*.xml"))
        ids = [int(p.stem.split("_")[1]) for p in have] or None
    rows = run.select(ids, args.top, args.all, default_top=1).rows
    t0 = time.perf_counter()
    report = embody_run(run, rows, opt)
    path = write_embodiment(args.run_dir, report)
    print(format_embodiment(report))
    print(f"wrote {path} ({time.perf_counter() - t0:.2f} s)")
    return 0 if report.buildable else 1
