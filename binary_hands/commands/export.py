"""``binary-hands export RUN --npz full.npz``: a run's candidates as flat arrays.

``candidates.npz`` stores the stage solution tables and each candidate's index tuple
(:mod:`hands_kernel.candidates`, compact layout). ``export`` writes the flat layout instead,
every candidate's arrays in float64, readable with nothing but numpy::

    z = np.load("full.npz")
    z["axes"]      # (N, J, 6)  each joint's Plücker line (s, s0) at task position 1
    z["angles"]    # (N, M, J)  joint angles at each task position
    z["ids"], z["status"], z["rank"], z["residual_position"] (N, b, M), z["metric_size"], ...

``load_candidates`` reads either layout.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

from hands_kernel.errors import InputError
from hands_kernel.limits import nonempty_path


def add_parser(sub: Any) -> None:
    p = sub.add_parser("export", help="write a run's candidates as flat arrays (every candidate's axes and angles)",
                       description="Write a run's candidates in the flat candidates.npz layout: axes (N, J, 6), "
                                   "angles (N, M, J) and the per-candidate figures, float64.")
    p.add_argument("run_dir", metavar="RUN_DIR", help="run directory holding candidates.npz")
    p.add_argument("--npz", required=True, metavar="FILE", type=nonempty_path, help="the flat .npz to write")
    p.add_argument("--force", action="store_true",
                   help="replace FILE if it exists and binary-hands wrote it (a file of yours is never replaced)")
    p.set_defaults(func=_export)


def _export(args: argparse.Namespace) -> int:
    from hands_kernel.candidates import save_flat
    from hands_kernel.outputs import Outputs
    from hands_kernel.rundir import CANDIDATES, RunDir
    from synth.task import load_task

    rd = RunDir.open(args.run_dir)
    out = Path(args.npz)
    if out.suffix != ".npz":
        raise InputError(f"--npz {out}: the file name must end in .npz")
    if os.path.abspath(out) == os.path.abspath(rd / CANDIDATES) or \
            (out.exists() and (rd / CANDIDATES).exists() and os.path.samefile(out, rd / CANDIDATES)):
        raise InputError(f"--npz {out}: is the run's own {CANDIDATES}; write the export elsewhere")
    if not out.parent.is_dir():
        raise InputError(f"--npz {out}: folder {out.parent} does not exist")
    cands = rd.load(load_task).candidates
    with Outputs.into(out.parent, replace=args.force, protect=[rd / CANDIDATES]) as o:
        with o.writing(out) as tmp:
            save_flat(tmp, cands)
    print(f"wrote {out}: {cands.count} candidate(s), {cands.joint_count} joints, {cands.position_count} positions "
          f"({out.stat().st_size / 1e6:.1f} MB)")
    return 0
