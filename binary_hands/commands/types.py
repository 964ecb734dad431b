"""``binary-hands types --fingertips B --positions M``: the tree topologies a task can use.

Every wristed tree with ``B`` fingertips that Eq. (2) makes exactly determined for ``M``
positions with no subgraph needing fewer (:func:`synth.type_synthesis.list_types`), once per
isomorphism class, with its joints, splits, candidate count and whether this tool's synthesis
covers it. Exit status 0 (a report, even an empty one), 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from hands_kernel.limits import arg
from synth.type_synthesis import DEFAULT_MAX_JOINTS, MAX_JOINTS_LIMIT, WRISTED, TypeListing, list_types

__all__ = ["add_parser", "format_types"]


def format_types(listing: TypeListing) -> str:
    """The text report of a listing."""
    B, M = listing.fingertips, listing.positions
    head = (f"types: {B} fingertip(s), {M} positions"
            + (f" (Eq. 2: J = 6*{B}*({M}-1)/({M}+3) = {listing.joints} joints)" if listing.joints else ""))
    lines = [head, f"  {WRISTED}; at most {listing.max_joints} joints"]
    if listing.note:
        lines.append(f"  {listing.note}")
    if listing.types:
        covered = sum(t.covered for t in listing.types)
        lines.append(f"  {len(listing.types)} solvable topolog{'y' if len(listing.types) == 1 else 'ies'} of "
                     f"{listing.trees} tree(s); {covered} covered by the exact synthesis")
        w = max(len("topology"), *(len(t.topology.notation) for t in listing.types))
        lines.append(f"  {'#':>4}  {'topology':<{w}}  {'joints':>6}  {'splits':>6}  {'candidates':>10}  covered")
        for i, t in enumerate(listing.types, 1):
            cand = "-" if t.candidates is None else str(t.candidates)
            cov = ("exact (M = 3)" if M == 3 else "fit") if t.covered else "no"
            lines.append(f"  {i:>4}  {t.topology.notation:<{w}}  {t.topology.joint_count:>6}  "
                         f"{t.topology.split_count:>6}  {cand:>10}  {cov}")
        if not covered:
            lines.append("  none is a (partial) binary hand: the exact synthesis of this tool covers wristed binary "
                         "hands only (wrist 2R, one joint per edge, two edges per split)")
    if M > 3:
        if listing.fit:
            names = ", ".join(t.topology.notation for t in listing.fit)
            lines.append(f"  fit: for {M} positions `solve` fits the binary hands with {B} fingertip(s) (m = 3, "
                         f"overdetermined: exact only where the task is exactly reachable): {names}")
        else:
            lines.append(f"  fit: no binary hand with {B} fingertip(s) within {listing.max_joints} joints")
    return "\n".join(lines)


def _main(args: argparse.Namespace) -> int:
    listing = list_types(args.fingertips, args.positions, args.max_joints)
    if args.json:
        sys.stdout.write(json.dumps(listing.to_json(), indent=2) + "\n")
    else:
        print(format_types(listing))
    return 0


def add_parser(sub: Any) -> None:
    p = sub.add_parser("types", help="every wristed tree topology solvable for B fingertips and M positions",
                       description="Type synthesis: list every wristed tree topology with B fingertips that Eq. (2) "
                                   "makes exactly determined for M positions, with every subgraph m_i >= M; "
                                   "isomorphic trees once, in canonical notation; joints, splits, candidate count "
                                   "and whether this tool's synthesis covers it.")
    p.add_argument("--fingertips", type=arg("--fingertips"), required=True, metavar="B",
                   help="number of fingertips (1 or more)")
    p.add_argument("--positions", type=arg("types --positions"), required=True, metavar="M",
                   help="task positions per fingertip")
    p.add_argument("--max-joints", type=arg("--max-joints"), default=DEFAULT_MAX_JOINTS, metavar="J",
                   help=f"largest tree enumerated, in joints (default {DEFAULT_MAX_JOINTS}, at most "
                        f"{MAX_JOINTS_LIMIT})")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the report")
    p.set_defaults(func=_main)
