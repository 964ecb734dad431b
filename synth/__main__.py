"""``python -m synth``: topology reports, hand synthesis, benchmarks."""

from __future__ import annotations

import sys

from . import cli


def build_parser():
    parser = cli.make_parser("python -m synth", "Topologies, solvability and exact synthesis of binary hands.")
    sub = parser.add_subparsers(metavar="COMMAND")
    from . import bench, cli_topology, paper, solve

    cli_topology.add_parser(sub)
    solve.add_parser(sub)
    paper.add_parser(sub)
    bench.add_parser(sub)
    return parser


def main(argv=None) -> int:
    return cli.run(build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
