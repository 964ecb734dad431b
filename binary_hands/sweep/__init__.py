"""Sweeps: many tasks through the whole pipeline (synth -> simgen -> validate) on Dask.

One concept per module, each importing only those before it:

- :mod:`~binary_hands.sweep.spec`: the sweep spec (its JSON format), resolved into jobs;
- :mod:`~binary_hands.sweep.table`: ``sweep.jsonl``, the append-only results table;
- :mod:`~binary_hands.sweep.worker`: one task on a worker (:func:`run_job`);
- :mod:`~binary_hands.sweep.summary`: ``sweep-summary.json`` (:func:`summarize`);
- :mod:`~binary_hands.sweep.client`: a cluster (:func:`connect`), the output directory and
  :func:`run_sweep`.

The command is :mod:`binary_hands.commands.sweep` (``binary-hands sweep``), the benchmark
:mod:`binary_hands.bench.sweep` (``binary-hands bench sweep``). Pose perturbation is
:func:`synth.dq.perturb_poses`.
"""

from __future__ import annotations

from binary_hands.sweep.client import (
    MANIFEST,
    check_output,
    check_workers,
    connect,
    dashboard_link,
    prepare_output,
    quiet_dask,
    run_sweep,
)
from binary_hands.sweep.spec import (
    DEFAULT_OPTIONS,
    MAX_TASKS,
    Job,
    SweepSpec,
    family_seed,
    load_spec,
    spec_from_dict,
)
from binary_hands.sweep.summary import SUMMARY, summarize
from binary_hands.sweep.table import TABLE, ResultTable, comparable_record
from binary_hands.sweep.worker import match_design, run_job, run_job_error

__all__ = [
    "SweepSpec", "Job", "load_spec", "spec_from_dict", "family_seed", "MAX_TASKS", "DEFAULT_OPTIONS",
    "ResultTable", "TABLE", "comparable_record", "run_job", "run_job_error", "match_design",
    "summarize", "SUMMARY", "connect", "dashboard_link", "quiet_dask", "check_output", "check_workers",
    "prepare_output",
    "run_sweep", "MANIFEST",
]
