"""run_task's physics and plots stage: the physics runs beside the replay and the plots, with the sequence's
results and errors."""

from __future__ import annotations

import json
import os
import shutil
import threading
import time

import pytest

from binary_hands import pipeline
from hands_kernel.errors import InputError
from hands_kernel.forked import can_fork


def test_run_writes_the_physics_and_plots_of_the_sequence(tmp_path):
    from binary_hands.cli import main
    from validate import physics

    out = tmp_path / "hand4"
    code = main(["run", "--example", "hand4", "-o", str(out), "--no-record", "--models-top", "2"])
    verdicts = [json.loads((out / f).read_text())["passed"] for f in ("validation.json", "physics.json")]
    assert code == (0 if all(verdicts) else 1)
    assert sorted(p.name for p in (out / "plots").iterdir()) == ["metrics.png", "physics.png", "residuals.png",
                                                                  "tolerance.png", "torques.png"]
    # The oracle: physics_run on its own, on a copy without the pipeline's physics.json.
    alone = tmp_path / "alone"
    shutil.copytree(out, alone)
    (alone / "physics.json").unlink()
    physics.physics_run(alone)
    assert (out / "physics.json").read_text() == (alone / "physics.json").read_text()
    manifest = (out / ".binary-hands-run.json").read_text()
    for name in ("physics.json", "plots/physics.png", "plots/tolerance.png"):
        assert name in manifest


@pytest.fixture
def forking():
    """The tests of the forked worker need a process where forking is safe (no stray threads)."""
    if not can_fork():
        pytest.skip(f"threads running: {[t.name for t in threading.enumerate()]}")


class _Report:
    def __init__(self, pid):
        self.pid = pid

    def to_dict(self):
        return {"candidates": [{"id": 1, "passed": True}]}


class _Checked:
    def __init__(self, pid):
        self.report = _Report(pid)


def _slow_physics(error=None, seconds=0.3):
    """A check_physics stand-in: sleeps, then writes ``done`` into the stage (the parent sees the
    file, not the child's memory) and returns a result or raises."""
    def run(stage):
        try:
            time.sleep(seconds)
            if error:
                raise InputError(error)
            return _Checked(os.getpid())
        finally:
            (stage / "done").write_text("")
    return run


def _writes(monkeypatch):
    """write_physics stand-in: records the process that writes (the parent: one manifest writer)."""
    from validate import physics

    writers = []
    monkeypatch.setattr(physics, "write_physics", lambda stage, checked: writers.append(os.getpid()))
    return writers


def _stage(tmp_path, enabled=True, plots=True):
    with pipeline._Plots(tmp_path, plots) as plotter, pipeline._Physics(tmp_path, enabled) as phys:
        return pipeline._physics_and_plots(tmp_path, phys, plotter)


def _plot_stand_in(seen):
    """render_run_plots stand-in: one plot noting its process, whether the physics was written and
    the physics given (the test reads it back with :func:`_drawn`, as a worker's memory is its
    own); in this process ``seen`` notes it too."""
    def render_run_plots(stage, physics=None):
        note = [os.getpid(), (stage / "done").exists(), physics]
        seen.append(note)
        return {"p.png": json.dumps(note).encode()}
    return render_run_plots


def _drawn(stage):
    p = stage / "plots" / "p.png"
    return [tuple(json.loads(p.read_text()))] if p.exists() else []


def _commits(monkeypatch):
    """Records the process that commits the plots (the parent: one writer per directory)."""
    from validate import plots

    committers = []
    real = plots.plot_pngs

    def plot_pngs(pngs, folder):
        committers.append(os.getpid())
        return real(pngs, folder)
    monkeypatch.setattr(plots, "plot_pngs", plot_pngs)
    return committers


def test_the_physics_runs_beside_the_replay_and_the_plots_in_a_worker_after_it(tmp_path, monkeypatch, forking):
    from validate import physics, plots

    seen = []
    monkeypatch.setattr(physics, "check_physics", _slow_physics())
    writers = _writes(monkeypatch)
    monkeypatch.setattr(plots, "render_run_plots", _plot_stand_in(seen))
    committers = _commits(monkeypatch)
    with pipeline._Plots(tmp_path, True) as plotter, pipeline._Physics(tmp_path, True) as phys:
        assert phys.forked and not (tmp_path / "done").exists()  # started with the block (the replay runs)
        rep = pipeline._physics_and_plots(tmp_path, phys, plotter)
    assert isinstance(rep, _Report) and rep.pid != os.getpid()
    # The plots: drawn by another process, once the physics was written, with its figures' data;
    # committed (and recorded in the manifest) here.
    assert seen == []  # not drawn here
    ((pid, physics_done, given),) = _drawn(tmp_path)
    assert pid != os.getpid() and physics_done and given == {"candidates": [{"id": 1, "passed": True}]}
    assert committers == [os.getpid()]
    manifest = json.loads((tmp_path / "plots" / ".binary-hands-run.json").read_text())
    assert manifest["files"] == ["p.png"]
    assert writers == [os.getpid()]


def test_a_physics_error_surfaces_and_no_plot_is_drawn(tmp_path, monkeypatch, forking):
    from validate import physics, plots

    seen = []
    monkeypatch.setattr(physics, "check_physics", _slow_physics("physics: no model"))
    writers = _writes(monkeypatch)
    monkeypatch.setattr(plots, "render_run_plots", _plot_stand_in(seen))
    with pytest.raises(InputError, match="physics: no model"):
        _stage(tmp_path)
    assert (tmp_path / "done").exists() and writers == [] and seen == []
    assert not (tmp_path / "plots").exists()


def test_a_plot_error_in_the_worker_surfaces(tmp_path, monkeypatch, forking):
    from validate import physics, plots

    monkeypatch.setattr(physics, "check_physics", _slow_physics())
    _writes(monkeypatch)

    def render_run_plots(stage, physics=None):
        raise InputError("plots: no validation.json")
    monkeypatch.setattr(plots, "render_run_plots", render_run_plots)
    with pytest.raises(InputError, match="plots: no validation.json"):
        _stage(tmp_path)
    assert (tmp_path / "done").exists()


def test_an_interrupt_ends_the_workers_before_they_write(tmp_path, monkeypatch, forking):
    import signal

    from validate import physics, plots

    seen = []
    monkeypatch.setattr(physics, "check_physics", _slow_physics(seconds=2.0))
    writers = _writes(monkeypatch)
    monkeypatch.setattr(plots, "render_run_plots", _plot_stand_in(seen))

    def interrupt(signum, frame):
        raise KeyboardInterrupt
    old = signal.signal(signal.SIGALRM, interrupt)
    signal.setitimer(signal.ITIMER_REAL, 0.3)  # while waiting for the physics
    t = time.perf_counter()
    try:
        with pytest.raises(KeyboardInterrupt):
            _stage(tmp_path)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    assert time.perf_counter() - t < 1.5
    time.sleep(0.1)
    assert not (tmp_path / "done").exists()  # ended, not left writing into a stage being removed
    assert writers == [] and seen == [] and _drawn(tmp_path) == []


def test_a_replay_error_ends_the_workers(tmp_path, monkeypatch, forking):
    from validate import physics, plots

    seen = []
    monkeypatch.setattr(physics, "check_physics", _slow_physics(seconds=2.0))
    writers = _writes(monkeypatch)
    monkeypatch.setattr(plots, "render_run_plots", _plot_stand_in(seen))
    t = time.perf_counter()
    with pytest.raises(InputError, match="replay"):
        with pipeline._Plots(tmp_path, True), pipeline._Physics(tmp_path, True):
            raise InputError("replay: no candidates")
    assert time.perf_counter() - t < 1.5
    time.sleep(0.1)
    assert not (tmp_path / "done").exists() and writers == [] and seen == [] and _drawn(tmp_path) == []


def test_a_worker_that_dies_is_an_error(tmp_path, monkeypatch, forking):
    from validate import physics, plots

    monkeypatch.setattr(physics, "check_physics", lambda stage: os._exit(3))
    monkeypatch.setattr(plots, "render_run_plots", _plot_stand_in([]))
    with pytest.raises(RuntimeError, match="check_physics|<lambda>.*status 3"):
        _stage(tmp_path)
    monkeypatch.setattr(physics, "check_physics", _slow_physics(seconds=0.0))
    _writes(monkeypatch)
    monkeypatch.setattr(plots, "render_run_plots", lambda stage, physics=None: os._exit(4))
    with pytest.raises(RuntimeError, match="status 4"):
        _stage(tmp_path)


def test_without_a_safe_fork_the_stages_run_in_sequence_here(tmp_path, monkeypatch):
    from validate import physics, plots

    pids = []
    monkeypatch.setattr(physics, "check_physics", lambda stage: pids.append(os.getpid()) or _Checked(0))
    writers = _writes(monkeypatch)
    monkeypatch.setattr(plots, "render_run_plots", lambda stage, physics=None, **kw: pids.append(os.getpid()) or {})
    stop = threading.Event()
    other = threading.Thread(target=stop.wait)
    other.start()
    try:
        assert not can_fork()  # a thread may hold a lock the child would inherit
        assert isinstance(_stage(tmp_path, plots=False), _Report)
        assert _stage(tmp_path, enabled=False) is None
        assert _stage(tmp_path, enabled=False, plots=False) is None
        assert isinstance(_stage(tmp_path), _Report)
    finally:
        stop.set()
        other.join()
    me = os.getpid()
    # physics; plots; physics then plots
    assert pids == [me, me, me, me]
    assert writers == [me] * 2


def test_tqdm_monitor_alone_does_not_stop_the_fork(forking):
    import sys

    from tqdm import tqdm

    bar = tqdm(total=2, file=sys.stderr, disable=False, leave=False)  # starts tqdm's monitor thread
    bar.update(2)
    bar.close()
    assert {t.name for t in threading.enumerate() if t is not threading.main_thread()} <= {"tqdm_monitor"}
    assert can_fork()


def _fork_from_here():
    from hands_kernel.forked import Forked, can_fork

    w = Forked(os.getpid)
    try:
        return can_fork(), os.getpid(), w.result()
    finally:
        w.close()


def test_a_pool_worker_forks_too():
    """``bench scale`` runs ``run`` in a (daemonic) pool worker, which multiprocessing forbids children."""
    import multiprocessing

    with multiprocessing.get_context("spawn").Pool(1) as pool:
        safe, worker, child = pool.apply(_fork_from_here)
    assert safe and child not in (worker, os.getpid())


def test_rows_in_parts_are_the_rows_in_one_piece_and_errors_come_back(monkeypatch):
    import os

    import numpy as np

    from hands_kernel import forked

    monkeypatch.setattr(forked, "can_fork", lambda: True)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    parent = os.getpid()
    seen = []

    def part(a, b):
        seen.append((a, b))
        return np.arange(a, b) ** 2, os.getpid()

    outs = forked.in_parts(part, 10_000, align=4096)
    assert np.array_equal(np.concatenate([o[0] for o in outs]), np.arange(10_000) ** 2)
    # Two parts at a block boundary, the second computed in another process.
    assert seen == [(0, 4096)] and outs[0][1] == parent and outs[1][1] != parent

    def bad(a, b):
        if a:
            raise ValueError(f"rows {a}..{b}")
        return a

    with pytest.raises(ValueError, match="rows 4096..10000"):
        forked.in_parts(bad, 10_000, align=4096)
    # Where forking is not safe: one piece, here.
    monkeypatch.setattr(forked, "can_fork", lambda: False)
    assert forked.in_parts(lambda a, b: (a, b), 10_000, align=4096) == [(0, 10_000)]


def _prepared_then(path):
    def prepare():
        path.write_text(str(os.getpid()))
    return prepare


def _echo(big, tag):
    return os.getpid(), len(big), tag


def test_a_waiting_worker_prepares_at_once_and_runs_when_started(tmp_path, forking):
    from hands_kernel.forked import Waiting

    mark = tmp_path / "prepared"
    w = Waiting(_echo, _prepared_then(mark))
    try:
        for _ in range(100):  # it prepares before it is given anything
            if mark.exists() and mark.read_text():
                break
            time.sleep(0.02)
        assert mark.read_text() != str(os.getpid())
        big = b"x" * (3 << 20)  # beyond a pipe's buffer: written while the child reads
        w.start(big, "tag")
        pid, n, tag = w.result()
        assert pid == int(mark.read_text()) and n == len(big) and tag == "tag"
    finally:
        w.close()
    # Closed before it was started: the worker ends, nothing runs.
    never = Waiting(_echo, None)
    t = time.perf_counter()
    never.close()
    assert time.perf_counter() - t < 1.5


def test_parts_write_their_rows_into_shared_memory(forking, monkeypatch):
    # A forked part's writes into a shared_empty array are the parent's to read (no pickling);
    # an ordinary array written by a child stays the child's.
    import numpy as np

    from hands_kernel import forked

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    shared, private = forked.shared_empty((8, 3)), np.zeros((8, 3))
    pids = forked.shared_empty((8,), np.int64)

    def part(a, b):
        shared[a:b] = np.arange(a, b)[:, None] * 10.0
        private[a:b] = 1.0
        pids[a:b] = os.getpid()
    forked.in_parts(part, 8, align=4)
    assert np.array_equal(shared, np.arange(8)[:, None] * np.ones(3) * 10.0)
    assert len(set(pids.tolist())) == 2 and os.getpid() in pids.tolist()  # one part here, one forked
    assert private[:4].sum() == 12 and private[4:].sum() == 0
    assert forked.shared_empty((0, 3)).shape == (0, 3)


def test_a_ctrl_c_during_a_fork_is_not_lost(forking):
    # An interrupt arriving while os.fork runs its at-fork handlers (logging registers some) used
    # to be reported and dropped there: the run went on. Held across the fork, it is raised after.
    import signal

    from hands_kernel.forked import Forked

    armed = [True]

    def interrupt_now():
        if armed[0]:
            armed[0] = False
            os.kill(os.getpid(), signal.SIGINT)
    os.register_at_fork(after_in_parent=interrupt_now)
    try:
        with pytest.raises(KeyboardInterrupt):
            Forked(os.getpid)
            time.sleep(0.5)  # not reached: the interrupt comes as the fork returns
    finally:
        armed[0] = False
        os.wait()  # the child (it ran os.getpid and exited)
