"""``binary-hands bench TARGET``: every benchmark, each measured against a baseline in the same run.

Each prints its figures and ratios, and as its last line one JSON object.

==========  =====================================================================================
rr          closed-form RR solver against multistart least squares (:mod:`binary_hands.bench.synthesis`)
hand        whole-hand synthesis and verification, s = 1..4 and s = 5 ``--top 100``, against no sharing
models      building + compiling one model against ``MjModel.from_xml_string`` (:mod:`.bench.models`)
replay      in-place batch replay against a model per candidate (:mod:`binary_hands.bench.replay`)
sweep       the same tasks on 1 and 2 Dask workers (:mod:`binary_hands.bench.sweep`)
physics     per design: assignment, trajectory, inverse dynamics, sweep, replay against plain kinematics
embody      the embodiment search against rational-linkages' combinatorial search (:mod:`.bench.embody`)
tolerance   Monte Carlo tolerance samples in place against compiling per sample (:mod:`.bench.tolerance`)
recording   recording overhead of an s = 4 run's top candidates (:mod:`binary_hands.bench.recording`)
fit         seeded fit of M = 5 tasks against least squares from random starts (:mod:`.bench.fit`)
scale       s = 4 run compact against flat storage; s = 5 and 6 --top 100 on 1 process and on Dask; s = 6 on
            random and clustered tasks within the memory budget (:mod:`.bench.scale`)
==========  =====================================================================================
"""

from __future__ import annotations

import argparse
import json
from typing import Any

from hands_kernel.errors import InputError

TARGETS = ("rr", "hand", "models", "replay", "sweep", "physics", "embody", "tolerance", "recording", "fit", "scale")


def add_parser(sub: Any) -> None:
    p = sub.add_parser("bench", help="benchmarks, each against a baseline measured in the same run",
                       description=__doc__.split("\n\n")[1])
    targets = p.add_subparsers(metavar="TARGET", dest="target")
    targets.required = True
    for name, (helptext, add, run) in _targets().items():
        t = targets.add_parser(name, help=helptext, description=helptext)
        add(t)
        t.set_defaults(func=run)


def _targets() -> dict:
    return {
        "rr": ("closed-form RR solver against multistart least squares", _rr_args, _run_synthesis("rr")),
        "hand": ("whole-hand synthesis and verification against no sharing", _hand_args, _run_synthesis("hand")),
        "models": ("build + compile one model against MjModel.from_xml_string", _models_args, _run_models),
        "replay": ("in-place batch replay against a model per candidate", _replay_args, _run_replay),
        "sweep": ("the same tasks on 1 and 2 Dask workers", _sweep_args, _run_sweep),
        "physics": ("per design: assignment, trajectory, inverse dynamics, sweep and replay against plain "
                    "kinematics", _physics_args, _run_physics),
        "embody": ("the embodiment search against the combinatorial search of rational-linkages", _embody_args,
                   _run_embody),
        "tolerance": ("tolerance samples written in place against compiling per sample", _tolerance_args,
                      _run_tolerance),
        "recording": ("recording overhead of an s = 4 run's top candidates", _recording_args, _run_recording),
        "fit": ("seeded fit of M > 3 tasks against least squares from random starts", _fit_args, _run_fit),
        "scale": ("s = 4 run compact against flat storage; s = 5 and s = 6 --top 100 on 1 process and on Dask "
                  "workers",
                  _scale_args, _run_scale),
    }


def _scale_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--workers", type=int, default=2, help="Dask worker processes for s = 5 and 6 (default 2)")
    p.add_argument("--no-s5", action="store_true", help="skip s = 5 --top 100")
    p.add_argument("--no-s6", action="store_true", help="skip s = 6 --top 100")
    p.add_argument("--repeat", type=int, default=3, metavar="N",
                   help="s = 4 runs of each layout, alternating (default 3): the median is the figure")
    p.add_argument("--no-s4", action="store_true", help="skip the s = 4 runs")
    p.add_argument("--random", type=int, default=5, metavar="N",
                   help="s = 6 --top 100 on N random tasks (seeds 1..N, default 5), 1 process and workers")
    p.add_argument("--clustered", type=int, default=2, metavar="N",
                   help="and on N clustered tasks, most designs of one size (default 2)")
    p.add_argument("--memory-budget", default="2G", metavar="SIZE", help="their budget per process (default 2G)")
    p.add_argument("--small-budget", default="640M", metavar="SIZE",
                   help="the first of them again under this budget: more passes (default 640M; 0: skip)")


def _run_scale(args: argparse.Namespace) -> int:
    from binary_hands.bench import scale

    if args.workers < 1:
        raise InputError(f"--workers {args.workers}: must be at least 1")
    if args.repeat < 1:
        raise InputError(f"--repeat {args.repeat}: must be at least 1")
    if args.random < 0 or args.clustered < 0:
        raise InputError(f"--random {args.random} --clustered {args.clustered}: must be at least 0")
    return scale.run(args)


def _rr_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("-n", type=int, default=100_000, help="number of random problems (default 100000)")
    p.add_argument("--baseline", type=int, default=20, help="problems for the numerical baseline (default 20)")
    p.add_argument("--max-starts", type=int, default=200, help="baseline starts per problem at most")


def _hand_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--max-stages", type=int, default=4, help="largest s materialised (default 4)")
    p.add_argument("--no-s5", action="store_true", help="skip s = 5 --top 100")


def _run_synthesis(target: str):
    def run(args: argparse.Namespace) -> int:
        from binary_hands.bench import synthesis

        args.target = target
        return synthesis.run(args)
    return run


def _models_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--repeats", type=int, default=50, help="timed runs per figure (median; default 50)")
    p.add_argument("--stages", type=int, default=4, help="binary hand stages s (default 4)")


def _run_models(args: argparse.Namespace) -> int:
    from binary_hands.bench import models

    return models.run(args)


def _replay_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--stages", type=int, default=4, help="splitting stages of the binary hand (default 4: 65,536 "
                                                         "candidates)")
    p.add_argument("--candidates", type=int, default=None,
                   help="candidates to validate (default: all of the hand's 2^(2^stages))")
    p.add_argument("--slow", type=int, default=32, metavar="K",
                   help="candidates for the compile-per-candidate path (default 32; its rate is extrapolated)")
    p.add_argument("--source", choices=("auto", "solve", "random"), default="auto",
                   help="candidates from synth solve (default) or random designs")
    p.add_argument("--bench-seed", type=int, default=0, help="seed of the ground-truth task (default 0)")


def _run_replay(args: argparse.Namespace) -> int:
    from binary_hands.bench.replay import bench_replay

    if args.stages < 1:
        raise InputError(f"--stages {args.stages}: must be at least 1")
    result = bench_replay(stages=args.stages, candidates=args.candidates, slow=args.slow, source=args.source,
                          seed=args.bench_seed)
    print(json.dumps(result))
    return 0


def _sweep_args(p: argparse.ArgumentParser) -> None:
    from binary_hands.bench.sweep import add_bench_arguments

    add_bench_arguments(p)


def _run_sweep(args: argparse.Namespace) -> int:
    from binary_hands.bench.sweep import bench_main

    return int(bench_main(args) or 0)


def _physics_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--bench-seed", type=int, default=0, help="seed of the ground-truth tasks (default 0)")


def _run_physics(args: argparse.Namespace) -> int:
    from binary_hands.bench.physics import main

    return main(args)


def _embody_args(p: argparse.ArgumentParser) -> None:
    from binary_hands import examples

    p.add_argument("--examples", nargs="+", choices=examples.names(), default=None, metavar="NAME",
                   help="built-in examples whose designs are searched (default: all)")
    p.add_argument("--baseline-seconds", type=float, default=30.0,
                   help="the baseline's time per design, at least the search's own (default 30)")


def _run_embody(args: argparse.Namespace) -> int:
    from binary_hands.bench.embody import main
    from hands_kernel.checks import number

    return main(args.examples, number("--baseline-seconds", args.baseline_seconds))


def _tolerance_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--stages", type=int, default=3)
    p.add_argument("--candidates", type=int, default=100)
    p.add_argument("--samples", type=int, default=1000)
    p.add_argument("--slow", type=int, default=64, help="samples compiled one model each (extrapolated)")
    p.add_argument("--bench-seed", type=int, default=0)


def _run_tolerance(args: argparse.Namespace) -> int:
    from binary_hands.bench.tolerance import run

    return run(args)


def _recording_args(p: argparse.ArgumentParser) -> None:
    from binary_hands.bench.recording import add_arguments

    add_arguments(p)


def _run_recording(args: argparse.Namespace) -> int:
    from binary_hands.bench.recording import bench_recording

    bench_recording(args)
    return 0


def _fit_args(p: argparse.ArgumentParser) -> None:
    from binary_hands.bench.fit import add_arguments

    add_arguments(p)


def _run_fit(args: argparse.Namespace) -> int:
    from binary_hands.bench.fit import run

    return run(args)
