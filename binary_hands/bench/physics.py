"""``binary-hands bench physics``: cost of the physics checks per design, against plain ``mj_kinematics``.

Two cases, each on the candidates synth finds for a ground-truth task: the 16 best of an ``s = 4``
wristed binary hand (32 joints, 16 fingertips) and all 16 of an ``s = 2`` hand (8 joints). For every
candidate, in the order the check runs them:

- **assignment**: :func:`drive.assign.assign_actuators` on the built-in catalogue, every pass
  included (model build and compilation, trajectory, inverse dynamics, choice);
- **trajectory**: one :func:`drive.trajectory.fastest_motion` with the assigned actuators' speeds;
- **inverse dynamics**: one :func:`drive.dynamics.required_torques` along it (three ``mj_inverse``
  per physics step);
- **sweep**: MuJoCo's collision sweep (``mj_kinematics`` + ``mj_collision`` per frame);
- **replay**: the actuated replay (``mj_step`` per physics step, then the holds);
- **kinematics** (the baseline, same run, same compiled model): one bare ``mj_kinematics`` per
  sample of the inverse dynamics.

Printed: seconds per design of each, the per-sample cost of the inverse dynamics against plain
kinematics, and the ratios. Synthesis is set-up, not timed. The last line printed is one JSON object.
"""

from __future__ import annotations

import json
import tempfile
import time

import numpy as np

__all__ = ["bench_physics", "main", "CASES"]

#: (stages, candidates); ``None`` candidates: all.
CASES = ((4, 16), (2, None))
_PARTS = ("assignment", "trajectory", "inverse_dynamics", "sweep", "replay", "kinematics")


def _case(stages: int, top: int | None, seed: int) -> dict:
    import mujoco

    from drive.assign import DEFAULT_SPEED_FRACTION, assign_actuators
    from drive.catalogue import load_catalogue
    from drive.dynamics import required_torques
    from drive.trajectory import fastest_motion
    from hands_kernel.rundir import RunDir
    from simgen.options import SimOptions, task_unit, unit_factor
    from simgen.sim import compile_sim, sim_model
    from synth.families import binary_hand
    from synth.groundtruth import ground_truth_task
    from synth.solve import solve_to_directory
    from synth.task import load_task, task_from_dict
    from validate import contacts, physics, servo

    topo = binary_hand(stages).notation
    tj, _, _ = ground_truth_task(topo, seed)
    with tempfile.TemporaryDirectory(prefix="bench-physics-") as tmp:
        solve_to_directory(task_from_dict(tj, f"ground truth {topo}"), f"{tmp}/run", top=top)
        run = RunDir.open(f"{tmp}/run").load(load_task)
        task, cands = run.task, run.candidates
    opt = SimOptions.make()
    unit = task_unit(task)
    catalogue = load_catalogue()
    tol_m = physics.DEFAULT_TRACK_POSITION * task.length_scale * unit_factor(unit)
    t = dict.fromkeys(_PARTS, 0.0)
    samples = passes = 0
    sel_axes, sel_angles = cands.axes_of(range(cands.count))
    for axes, angles in zip(sel_axes, sel_angles):
        def build(actuators, axes=axes, angles=angles):
            sim = sim_model(task.topology, axes, task.reference_poses, task.poses, angles, options=opt,
                            unit=unit, scale=task.length_scale, actuators=actuators)
            return compile_sim(sim.xml), sim

        t0 = time.perf_counter()
        asg = assign_actuators(build, angles, catalogue, same_path=True)
        t1 = time.perf_counter()
        plan = fastest_motion(angles, [DEFAULT_SPEED_FRACTION * a.no_load_speed for a in asg.actuators])
        t2 = time.perf_counter()
        model, sim = asg.built
        prof = required_torques(model, plan.trajectory)
        t3 = time.perf_counter()
        contacts.collision_sweep(model, sim, angles)
        t4 = time.perf_counter()
        servo.actuated_replay(model, sim, asg.plan.trajectory, task.poses, tol_m)
        t5 = time.perf_counter()
        d = mujoco.MjData(model)
        for q in prof.q:  # the baseline: the inverse dynamics' samples with kinematics only
            d.qpos[sim.qpos_address] = q[list(sim.joint_order)]
            mujoco.mj_kinematics(model, d)
        t6 = time.perf_counter()
        for name, dt in zip(_PARTS, np.diff([t0, t1, t2, t3, t4, t5, t6])):
            t[name] += float(dt)
        samples += len(prof.times)
        passes += asg.passes
    n = cands.count
    kin = t["kinematics"] / samples
    return {
        "stages": stages, "joints": task.topology.joint_count, "designs": n,
        **{f"seconds_per_design_{name}": t[name] / n for name in _PARTS},
        # what the check itself spends per design (the assignment includes its trajectories and inverse dynamics)
        "seconds_per_design_check": (t["assignment"] + t["sweep"] + t["replay"]) / n,
        "assignment_passes_per_design": passes / n,
        "inverse_dynamics_samples": samples,
        "us_per_kinematics": kin * 1e6,
        "us_per_inverse_dynamics_sample": t["inverse_dynamics"] / samples * 1e6,
        "inverse_dynamics_vs_kinematics": t["inverse_dynamics"] / samples / kin,
        "trajectory_vs_kinematics": t["trajectory"] / t["kinematics"],
        "assignment_vs_kinematics": t["assignment"] / t["kinematics"],
    }


def bench_physics(seed: int = 0, cases=CASES) -> list[dict]:
    return [_case(stages, top, seed) for stages, top in cases]


def main(args) -> int:
    results = bench_physics(seed=getattr(args, "bench_seed", 0))
    for r in results:
        per = {name: r[f"seconds_per_design_{name}"] for name in _PARTS}
        print(f"s = {r['stages']}: {r['designs']} designs, {r['joints']} joints; seconds per design: "
              + ", ".join(f"{name.replace('_', ' ')} {v:.4f}" for name, v in per.items()))
        print(f"       per sample: kinematics {r['us_per_kinematics']:.1f} us, inverse dynamics "
              f"{r['us_per_inverse_dynamics_sample']:.1f} us ({r['inverse_dynamics_vs_kinematics']:.1f}x); "
              f"trajectory {r['trajectory_vs_kinematics']:.2f}x, assignment {r['assignment_vs_kinematics']:.1f}x "
              f"the kinematics over the same samples; {r['assignment_passes_per_design']:.1f} passes per design")
    print(json.dumps(results))
    return 0
