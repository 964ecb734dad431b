"""Memory budget and liveness of the streamed top-K search on Dask workers.

Oracles: the single-process result (a solve that lost a worker, or that ran in many passes,
must equal it bit for bit), the clock (a stalled solve ends within its stated time), the exit
statuses and one-line messages of :mod:`hands_kernel.cli`, and the output directory after a
failure (nothing written).

A Dask client leaves threads in this process, and a process with threads does not fork: the
tests of the forked pipeline workers (test_pipeline_stages) run before this file, by its name.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import time

import numpy as np
import pytest

from binary_hands import distributed
from binary_hands.cli import main
from hands_kernel.errors import ComputeError
from synth.budget import Limits
from synth.families import binary_hand
from synth.groundtruth import ground_truth_task
from synth.ranking import METRICS
from synth.solve import solve_task, solve_to_directory
from synth.task import task_from_dict

ARRAYS = ("ids", "axes", "angles", "status", "rank", "residual_position", "residual_orientation")
#: Blocks of a few thousand designs (s = 5 sides have 32,768): many passes, many rounds.
SMALL = Limits(side_designs=40000, scan_pairs=8192, batch_pairs=1024, side_pairs=4096)


@pytest.fixture(scope="module")
def s5(tmp_path_factory):
    """An s = 5 task file, its raw dict and the single-process best 20 (the oracle)."""
    raw = ground_truth_task(binary_hand(5), 0)[0]
    path = tmp_path_factory.mktemp("s5") / "s5.json"
    path.write_text(json.dumps(raw))
    return path, raw, solve_task(task_from_dict(raw, "<s5>"), top=20)


@pytest.fixture(scope="module")
def cluster():
    """Two worker processes for the module (tests kill, stall and reconfigure them)."""
    client, cl = _cluster()
    yield client, cl
    client.close()
    cl.close()


def _cluster(**kw):
    from distributed import Client, LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                           silence_logs=logging.ERROR, **kw)
    return Client(cluster, set_as_default=False), cluster


def _same(a, b) -> None:
    for k in ARRAYS:
        assert np.array_equal(getattr(a, k), getattr(b, k)), k
    assert all(np.array_equal(a.metrics[m], b.metrics[m], equal_nan=True) for m in METRICS)


def _kill(client, address: str) -> None:
    """Kill a worker process outright (as the kernel's OOM killer does): its nanny starts another."""
    pid = client.run(os.getpid, workers=[address])[address]
    os.kill(pid, signal.SIGKILL)


def _on_gather(monkeypatch, what: str, action, call: int = 1):
    """Run ``action(search)`` just before the ``call``-th wait for ``what`` (its tasks are in flight)."""
    real = distributed._DaskSearch._gather
    seen = []

    def gather(self, futures, label):
        if label == what:
            seen.append(label)
            if len(seen) == call:
                action(self)
        return real(self, futures, label)

    monkeypatch.setattr(distributed._DaskSearch, "_gather", gather)
    return seen


def test_a_worker_killed_mid_solve_is_replaced_and_the_result_is_the_same(s5, cluster, monkeypatch):
    """A worker killed while its steps run (in small blocks: several passes): Dask runs its tasks
    on the other worker, its replacement rebuilds the held blocks from the plan; the result is
    the single-process one bit for bit."""
    _, raw, one = s5
    client, _ = cluster
    killed = []

    def kill(search):
        killed.append(search.workers[0])
        _kill(client, search.workers[0])

    _on_gather(monkeypatch, "stepping the search", kill, call=3)
    two = solve_task(task_from_dict(raw, "<s5>"), top=20,
                     stream=distributed.DaskStream(client, raw, stall_s=60, limits=SMALL))
    assert killed and killed[0] not in client.scheduler_info()["workers"]
    assert two.summary["search"]["passes"] > 1 and two.summary["search"]["workers"] == 2
    _same(one.candidates, two.candidates)


def test_a_worker_lost_again_and_again_ends_in_one_line(s5, cluster, tmp_path, monkeypatch):
    """Dask gives up on a task whose worker died more often than allowed (KilledWorker): one
    ComputeError line naming the likely cause, nothing written."""
    _, raw, _ = s5
    client, cl = cluster
    client.wait_for_workers(2, timeout=60)
    monkeypatch.setattr(cl.scheduler, "allowed_failures", 0)
    _on_gather(monkeypatch, "stepping the search", lambda search: _kill(client, search.workers[0]))
    out = tmp_path / "run"
    t = time.monotonic()
    with pytest.raises(ComputeError) as err:
        solve_to_directory(raw, out, top=20, stream=distributed.DaskStream(client, raw, stall_s=60))
    assert time.monotonic() - t < 60
    assert "lost the worker" in str(err.value) and "\n" not in str(err.value)
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_an_interrupted_solve_on_workers_says_so_in_one_line(s5, cluster, tmp_path, monkeypatch, capsys):
    path, _, _ = s5
    client, cl = cluster
    client.wait_for_workers(2, timeout=60)

    def interrupt(search):
        raise KeyboardInterrupt

    _on_gather(monkeypatch, "stepping the search", interrupt)
    out = tmp_path / "run"
    code = main(["solve", str(path), "-o", str(out), "--top", "20", "--scheduler", cl.scheduler_address,
                 "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert code == 130 and err.count("\n") == 0 and err.startswith("interrupted: no partial output"), err
    assert not out.exists()


def test_workers_with_too_little_memory_are_refused_before_any_work(s5, tmp_path, capsys):
    """Workers whose Dask memory limit cannot hold the search: one line, exit 2 (the cluster's
    setting cannot work), before any table is built; nothing written."""
    path, _, _ = s5
    client, cluster = _cluster(memory_limit="160MB")
    try:
        out = tmp_path / "run"
        code = main(["solve", str(path), "-o", str(out), "--top", "20", "--scheduler", cluster.scheduler_address,
                     "--no-progress"])
        err = capsys.readouterr().err.strip()
        assert code == 2 and err.count("\n") == 0, err
        assert "the Dask workers' memory limit" in err and "--memory-limit" in err
        assert not out.exists()
        assert all(st["status"] != "paused" for st in client.scheduler_info()["workers"].values())
    finally:
        client.close()
        cluster.close()


@pytest.mark.parametrize("argv, message", [
    (["--memory-budget", "lots"], "--memory-budget 'lots': not a size"),
    (["--memory-budget", "0"], "must be at least one byte"),
    (["--memory-budget", "1M"], "--memory-budget 1 MB: too small for this hand"),
    (["--stall-timeout", "5"], "--stall-timeout: applies to a distributed solve"),
    (["--workers", "2", "--stall-timeout", "0"], "--stall-timeout 0: must be a positive number, at most 86400 s"),
    (["--workers", "2", "--stall-timeout", "nan"], "--stall-timeout nan: must be a finite number"),
])
def test_budget_and_stall_options_are_checked_in_one_line(s5, tmp_path, capsys, argv, message):
    path, _, _ = s5
    out = tmp_path / "run"
    t = time.monotonic()
    code = main(["solve", str(path), "-o", str(out), "--top", "20", "--no-progress", *argv])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0 and message in err, err
    assert time.monotonic() - t < 5 and not out.exists()


def test_a_stalled_cluster_ends_within_the_stall_timeout_with_one_line(s5, cluster, tmp_path, monkeypatch, capsys):
    """Every worker stuck mid-solve (each thread busy with something else for a minute): the
    command stops within --stall-timeout with one line and exit status 3, nothing written.
    (Last in this module: its workers stay busy until the module's cluster closes.)"""
    path, _, _ = s5
    client, cl = cluster
    client.wait_for_workers(2, timeout=60)
    stuck = []

    def block(search):
        busy = [search.client.submit(time.sleep, 60, workers=[w], pure=False) for w in search.workers]
        stuck.append((time.monotonic(), busy))  # held: a future let go is cancelled

    _on_gather(monkeypatch, "stepping the search", block)
    out = tmp_path / "run"
    code = main(["solve", str(path), "-o", str(out), "--top", "20", "--scheduler", cl.scheduler_address,
                 "--stall-timeout", "3", "--no-progress"])
    elapsed = time.monotonic() - stuck[0][0]
    err = capsys.readouterr().err.strip()
    assert code == 3 and err.count("\n") == 0, err
    assert err.startswith("error: distributed solve: no answer from the Dask workers for 3 s"), err
    assert "--stall-timeout" in err
    # 3 s of waiting (after the round in flight), then the client closes (bounded).
    assert 3 <= elapsed <= 15, elapsed
    assert not out.exists()
