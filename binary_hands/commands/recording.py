"""Subcommands of ``python -m validate`` that read recordings back: ``inspect``, ``screenshot``, ``plot``.

Only this module prints; the work is :func:`validate.inspect.inspect_recording` /
:func:`validate.inspect.compare`, :func:`validate.recording.rerun.screenshot` and
:func:`validate.plots.plot_run` / :func:`validate.plots.plot_sweep`.
"""

from __future__ import annotations

import os
from pathlib import Path

from hands_kernel.errors import DesignFailure, InputError
from hands_kernel.limits import arg, nonempty_path

__all__ = ["add_parsers"]


def add_parsers(sub) -> None:
    p = sub.add_parser("inspect", help="read a recording back (candidates, residuals, verdicts); compare two",
                       description="Print what a recording holds: candidates, task hash, package versions, the "
                                   "residual table and the physics verdicts. With two recordings (baseline, new), "
                                   "exit 1 on a changed verdict or a residual grown beyond --factor.")
    p.add_argument("recording", type=Path, help="recording.mcap or recording.rrd (or a run directory)")
    p.add_argument("new", type=Path, nargs="?", help="a second recording, compared with the first")
    p.add_argument("--factor", type=arg("--factor"), default=None,
                   help="largest accepted growth of a residual (default 10)")
    from binary_hands.commands.reports import add_json

    add_json(p)
    p.set_defaults(func=_cmd_inspect)

    p = sub.add_parser("screenshot", help="render a run's recording, or its simulation-ready model, headlessly",
                       description="Render RUN/recording.rrd with rerun's viewer and its default blueprint, "
                                   "headless (a GPU, or Mesa's software Vulkan: WGPU_BACKEND=vulkan); with "
                                   "--model ID, render RUN/models/scene_<ID>.xml (written by physics) with "
                                   "MuJoCo's offscreen renderer at keyframe pos1 (EGL, or MUJOCO_GL=osmesa).")
    p.add_argument("run", type=Path, help="run directory (or a .rrd file)")
    p.add_argument("-o", "--output", type=lambda t: Path(nonempty_path(t)), required=True, help="PNG file to write")
    p.add_argument("--model", type=arg("--model"), default=None, metavar="ID",
                   help="render the simulation-ready model of candidate ID instead of the recording")
    p.add_argument("--time", type=arg("screenshot --time"), default=None,
                   help="replay time shown, seconds (default: mid-way)")
    p.add_argument("--settle", type=arg("screenshot --settle"), default=4.0,
                   help="seconds given to the viewer to draw (default 4)")
    p.set_defaults(func=_cmd_screenshot)

    p = sub.add_parser("plot", help="write the PNG plots of a run or of a sweep",
                       description="Write the run's plots (residual distribution, ranking-metric scatter, "
                                   "physics and tolerance figures) or a sweep's (verdicts per family, axis "
                                   "movement against noise).")
    p.add_argument("dir", type=Path, help="run directory (validation.json) or sweep directory (sweep.json)")
    p.add_argument("-o", "--output", type=lambda t: Path(nonempty_path(t)), default=None,
                   help="folder for the PNGs (default DIR/plots)")
    p.set_defaults(func=_cmd_plot)


def _cmd_inspect(args) -> int:
    from binary_hands.commands.reports import give_json
    from validate.inspect import (
        DEFAULT_FACTOR,
        compare,
        comparison_json,
        format_comparison,
        format_inspection,
        inspect_recording,
        inspection_json,
    )

    if args.new is None and args.factor is not None:
        raise InputError("--factor: only with two recordings to compare")
    a = inspect_recording(args.recording)
    if args.new is None:
        print(format_inspection(a))
        give_json(args, inspection_json(a))
        return 0
    b = inspect_recording(args.new)
    result = compare(a, b, DEFAULT_FACTOR if args.factor is None else args.factor)
    print(format_comparison(result))
    give_json(args, comparison_json(result))
    return 0 if result.ok else 1


def _cmd_screenshot(args) -> int:
    from hands_kernel.outputs import Outputs

    if args.output.suffix.lower() != ".png":
        raise InputError(f"-o {args.output}: expected a .png file")
    # The output is checked before the (slow) rendering: a link or a file of the user's there is refused.
    with Outputs.into(args.output.parent) as out:
        out.path(args.output)
        png = _screenshot_model(args) if args.model is not None else _screenshot_recording(args)
        out.write_bytes(args.output, png)
    print(f"screenshot: {args.output}")
    return 0


def _screenshot_recording(args) -> bytes:
    from validate.inspect import inspect_recording

    rrd = args.run if args.run.suffix == ".rrd" else args.run / "recording.rrd"
    if not os.path.lexists(rrd):
        raise InputError(f"{rrd}: no recording (run 'binary-hands run' first, without --no-record)")
    inspect_recording(rrd)  # the recording of the run (its file, its task), as inspect reads it
    from validate.recording.rerun import screenshot

    return screenshot(rrd, time_s=args.time, settle_s=args.settle)


def _screenshot_model(args) -> bytes:
    # MuJoCo picks its OpenGL when it is imported: headless rendering needs EGL (or OSMesa) chosen first.
    os.environ.setdefault("MUJOCO_GL", "egl")
    from hands_kernel.rundir import RunDir
    from simgen.files import design_fingerprint, read_fingerprint
    from synth.task import load_task

    run = RunDir.open(args.run).load(load_task)
    scene, sim = run.model_path(args.model, kind="scene"), run.model_path(args.model, kind="sim")
    if not os.path.lexists(scene):
        raise InputError(f"{scene}: no simulation-ready model of candidate {args.model} (run 'binary-hands "
                         f"physics {args.run} --ids {args.model}' first)")
    row = run.candidates.index_of(args.model)
    # What physics wrote, and the design of this run: the bytes checked are the bytes rendered.
    texts = {p.name: run.dir.check_file(str(p.relative_to(run.dir.path)), "simulation model").read_bytes()
             for p in (scene, sim)}
    axes, angles = run.candidates.axes_of([row])
    want = design_fingerprint(axes[0], angles[0], run.task.topology.notation, run.task.content_hash)
    have = read_fingerprint(texts[sim.name].decode("utf-8", "replace"))
    if have is not None and have != want:
        raise DesignFailure(f"{sim}: design fingerprint {have[:12]}... is not candidate {args.model}'s "
                            f"{want[:12]}...: another design; rerun physics")
    from validate.render import render_model_png

    try:
        return render_model_png(texts[scene.name].decode("utf-8"), {sim.name: texts[sim.name]})
    except Exception as exc:  # no OpenGL context: not the user's input, but one clear line
        raise InputError(f"{scene}: offscreen rendering failed ({exc.__class__.__name__}: "
                         f"{' '.join(str(exc).split())[:160]}); install EGL (Debian: libegl1 libegl-mesa0) or "
                         f"OSMesa (libosmesa6, MUJOCO_GL=osmesa)") from None


def _cmd_plot(args) -> int:
    from validate import plots

    d = args.dir
    if (d / "sweep.json").is_file():
        paths = plots.plot_sweep(d, args.output)
    else:
        paths = plots.plot_run(d, args.output)
    for p in paths:
        print(f"plot: {p}")
    return 0
