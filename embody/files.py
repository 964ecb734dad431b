"""A run's ``embodiment.json``: searched, written and read back against the run's candidates.

:func:`embody_run` checks (and where asked, searches) the embodiments of a run's selected
candidates and returns the :class:`embody.report.EmbodimentReport`; :func:`write_embodiment` puts
``embodiment.json`` into the run through the one output rule (:class:`hands_kernel.outputs.Outputs`);
:func:`load_embodiments` reads it back for the later stages (models, physics, recordings, parts),
refusing an entry whose id or design fingerprint is not a candidate of the run (docs/CONVENTIONS.md,
Section 15). Candidates are shared among the CPUs (forked parts, :func:`hands_kernel.forked.in_parts`):
the same embodiments in one process or several.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt

from embody.model import design_of
from embody.report import (
    FORMAT,
    CandidateEmbodiment,
    EmbodimentReport,
    EmbodyOptions,
    embodiment_from_dict,
    embody_design,
)
from hands_kernel.errors import InputError
from hands_kernel.identity import design_fingerprint
from hands_kernel.numbers import unit_factor
from hands_kernel.rundir import EMBODIMENT, Run, RunDir

__all__ = ["embody_run", "write_embodiment", "load_embodiments", "EMBODIMENT_FILES"]

#: The file of one embodiment check, replaced as a group.
EMBODIMENT_FILES = (EMBODIMENT,)


def embody_run(run: Run, rows: npt.ArrayLike, options: EmbodyOptions | None = None) -> EmbodimentReport:
    """The embodiments of the run's candidates at ``rows`` (rank order), as
    :func:`embody.report.embody_design` finds them."""
    from hands_kernel.forked import in_parts

    opt = EmbodyOptions() if options is None else options
    task, cands = run.task, run.candidates
    rows = np.asarray(rows, dtype=int)
    if rows.size == 0:
        raise InputError(f"{cands.source}: no candidate selected")
    axes, angles = cands.axes_of(rows)

    def part(a: int, b: int) -> list[CandidateEmbodiment]:
        out = []
        for n in range(a, b):
            d = design_of(task.topology, axes[n], angles[n], task.reference_poses, task.poses, task.length_scale)
            fp = design_fingerprint(axes[n], angles[n], task.topology.notation, task.content_hash)
            out.append(embody_design(d, int(cands.ids[rows[n]]), fp, opt, task.unit))
        return out

    found = [c for chunk in in_parts(part, int(rows.size)) for c in chunk]
    return EmbodimentReport(found, opt, unit_factor(task.unit), opt.frames)


def write_embodiment(run_dir: str | Path, report: EmbodimentReport) -> Path:
    """Put ``embodiment.json`` into the run directory (one commit, replacing an earlier one)."""
    from hands_kernel.outputs import Outputs

    run = RunDir.open(run_dir)
    with Outputs(run.path, owns=EMBODIMENT_FILES, shown=run_dir) as out:
        out.write_json(out / EMBODIMENT, report.to_dict())
    return run / EMBODIMENT


def load_embodiments(run: Run, rows: npt.ArrayLike) -> dict:
    """``{candidate id: (chosen Embodiment in task units, default clearance, searched clearance)}``
    (metres; the searched one ``None`` where not searched) for the selected rows that the run's
    ``embodiment.json`` holds; ``{}`` where the run has none. :class:`InputError` (exit 2) for a file
    that is not the tool's embodiment format, or an entry whose id or fingerprint is not the run's."""
    from hands_kernel.fileio import read_json

    path = run.dir / EMBODIMENT
    if not path.exists():
        return {}
    data = read_json(path, "embodiment file")
    if not isinstance(data, dict) or data.get("format") != FORMAT or not isinstance(data.get("candidates"), list):
        raise InputError(f"{path}: not an embodiment file of this tool (format {FORMAT!r})")
    task, cands = run.task, run.candidates
    f = unit_factor(task.unit)
    wanted = {int(cands.ids[r]): int(r) for r in np.asarray(rows, dtype=int)}
    out = {}
    for n, entry in enumerate(data["candidates"]):
        where = f"{path}: candidates[{n}]"
        if not isinstance(entry, dict) or isinstance(entry.get("id"), bool) or not isinstance(entry.get("id"), int):
            raise InputError(f"{where}: expected an object with an integer 'id'")
        cid = entry["id"]
        try:
            r = cands.index_of(cid)
        except InputError:
            raise InputError(f"{where}: candidate {cid} is not in {cands.source}: the embodiments belong to "
                             f"another run") from None
        ax, an = cands.axes_of([r])
        fp = design_fingerprint(ax[0], an[0], task.topology.notation, task.content_hash)
        if entry.get("fingerprint") != fp:
            raise InputError(f"{where}: the fingerprint of candidate {cid} is not that of {cands.source}: the "
                             f"embodiment was made for another design")
        if cid not in wanted:
            continue
        d = design_of(task.topology, ax[0], an[0], task.reference_poses, task.poses, task.length_scale)
        try:
            emb = embodiment_from_dict(entry, d, f)
            default = float(entry["default"]["certified_clearance"])
            searched = entry.get("searched")
            searched_c = None if searched is None else float(searched["certified_clearance"])
        except InputError as exc:
            raise InputError(f"{where}: {exc}") from None
        except (KeyError, TypeError, ValueError):
            raise InputError(f"{where}: fields 'default' / 'searched': expected their certified clearances") from None
        out[cid] = (emb, default, searched_c)
    return out
