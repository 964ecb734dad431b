"""``binary-hands models RUN``: MuJoCo models of a run's candidates (:func:`simgen.write_models`)."""

from __future__ import annotations

import argparse
from typing import Any

from hands_kernel.cli import add_selection, parse_ids


def add_parser(sub: Any) -> None:
    p = sub.add_parser("models", help="MJCF models (runs/NAME/models/cand_<id>.xml) of a run's candidates",
                       description="Write MuJoCo MJCF models of a run's candidate designs, each with its design "
                                   "fingerprint; --urdf adds URDF files of the simulation-ready models.")
    p.add_argument("run_dir", metavar="RUN_DIR", help="run directory holding task.json and candidates.npz")
    add_selection(p, "the best-ranked candidate, --top 1")
    p.add_argument("--collision", action="store_true",
                   help="give links, shafts, palms and fingers collision geometry (default: none)")
    p.add_argument("--urdf", action="store_true",
                   help="also write models/cand_<id>.urdf of the simulation-ready model (SI units)")
    p.set_defaults(func=_models)


def _models(args: argparse.Namespace) -> int:
    from hands_kernel.outputs import Outputs
    from hands_kernel.rundir import RunDir
    from simgen.files import write_models

    ids = parse_ids(args.ids) if args.ids is not None else None
    run = RunDir.open(args.run_dir)
    # One commit: the MJCF and URDF files are put in place together or not at all.
    with Outputs(run.path, shown=args.run_dir) as out:
        paths = write_models(run.path, ids=ids, top=args.top, all=args.all, collision=args.collision, out=out)
        if args.urdf:
            from simgen.urdf import write_urdfs

            paths += write_urdfs(run.path, ids=ids, top=args.top, all=args.all, out=out)
    for p in paths:
        print(f"wrote {p}")
    print(f"{len(paths)} model(s) in {paths[0].parent}" if paths else "no models written")
    return 0
