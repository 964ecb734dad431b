"""The README's picture of an embodiment before and after the search: ``docs/images/embodiment.png``.

Paper example, candidate 1: the default (common-normal) embodiment at the time its certificate
names (its closest pair in red: they pass through each other) beside the searched embodiment at
the time of its own closest approach, both rendered offscreen by MuJoCo from the simulation-ready
models the tool builds (``simgen.sim.sim_model``). Run: ``MUJOCO_GL=egl python tools/embodiment_picture.py``.
"""

from __future__ import annotations

import sys

import numpy as np


def main(out: str = "docs/images/embodiment.png", cid: int = 1) -> int:

    from binary_hands.examples import get
    from embody.model import design_of
    from embody.report import EmbodyOptions, embody_design
    from simgen.sim import compile_sim, sim_model
    from synth.motion import motion_angles
    from synth.solve import solve_task
    from synth.task import task_from_dict
    from validate.render import render_pixels

    ex = get("paper")
    task = task_from_dict(ex.task(), "example paper")
    c = solve_task(task).candidates
    r = c.index_of(cid)
    axes, angles = c.axes[r], c.angles[r]
    d = design_of(task.topology, axes, angles, task.reference_poses, task.poses, task.length_scale)
    res = embody_design(d, cid, "", EmbodyOptions(search="all"), task.unit)
    frames = 60
    _, qpos, _ = motion_angles(angles, frames)
    panels = []
    for side in (res.default, res.searched):
        assert side is not None
        sim = sim_model(task.topology, axes, task.reference_poses, task.poses, angles, unit=task.unit,
                        scale=task.length_scale, embodiment=side.embodiment)
        model = compile_sim(sim.xml)
        i, j = side.certificate.pair
        for name in (side.parts.name[i], side.parts.name[j]):
            model.geom(f"{name}_visual").rgba[:] = (0.9, 0.1, 0.1, 1.0)
        frame = int(round(side.certificate.phase * frames))
        q = np.zeros(model.nq)
        q[sim.qpos_address] = qpos[frame]
        model.vis.headlight.ambient[:] = 0.55
        model.vis.headlight.diffuse[:] = 0.6
        img = render_pixels(model, 640, 560, qpos=q, azimuth=150.0, elevation=-20.0).copy()
        img[(img == 0).all(axis=-1)] = 255  # the empty background white
        mm = side.certificate.clearance * 1e3 * {"m": 1.0, "cm": 1e-2, "mm": 1e-3}[task.unit]
        what = (f"{side.embodiment.name} embodiment, frame {frame}: certified clearance {mm:+.1f} mm\n"
                f"closest pair (red): {side.parts.name[i]}, {side.parts.name[j]}")
        panels.append((img, what))
        print(what.replace("\n", "; "))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(1, 2, figsize=(12.8, 6.0))
    for ax, (img, what) in zip(axs, panels):
        ax.imshow(img)
        ax.set_title(what, fontsize=11)
        ax.axis("off")
    fig.suptitle(f"paper example, candidate {cid}: the same joint axes and fingertips, two embodiments")
    fig.tight_layout(rect=(0, 0, 1, 0.92))
    fig.savefig(out, dpi=100)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
