"""Output safety of run directories: --force, concurrent writers, stale temporaries, write errors, Ctrl-C."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest
from conftest import run_cli

from binary_hands import sweep
from hands_kernel import fileio, staging
from hands_kernel.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
TASK = ROOT / "examples" / "tasks" / "paper-section9.json"  # a 2-fingertip task: solves in well under a second
SOLVE_FILES = {fileio.MANIFEST, "candidates.json", "candidates.npz", "task.json"}


def tree(root: Path) -> dict:
    """Every entry under ``root``: relative path -> file bytes, link target or "<dir>" (the oracle of "unchanged")."""
    out = {}
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root).as_posix()
        if p.is_symlink():
            out[rel] = ("link", os.readlink(p))
        elif p.is_dir():
            out[rel] = "<dir>"
        else:
            out[rel] = p.read_bytes()
    return out


def one_line_error(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in err, err
    return lines[0]


def dead_pid() -> int:
    p = subprocess.Popen(["true"])
    p.wait()
    return p.pid


@pytest.fixture
def task(tmp_path):
    path = tmp_path / "in" / "task.json"
    path.parent.mkdir()
    shutil.copy(TASK, path)
    return path


@pytest.fixture
def solved(tmp_path, task, capsys):
    out = tmp_path / "runs" / "a"
    assert run_cli(capsys, "solve", task, "-o", out, "--quiet")[0] == 0
    return out


# ----------------------------------------------------------------------------- manifest
def test_solve_writes_a_manifest_of_exactly_its_files(solved):
    m = json.loads((solved / fileio.MANIFEST).read_text())
    assert m["format"] == "binary-hands-run/2" and m["tool"] == "binary-hands"
    assert set(m["files"]) == SOLVE_FILES - {fileio.MANIFEST}
    # Each file's digest is the SHA-256 of its bytes (hashlib here, not the tool's helper).
    assert m["digests"] == {f: hashlib.sha256((solved / f).read_bytes()).hexdigest() for f in m["files"]}
    assert {p.name for p in solved.iterdir()} == SOLVE_FILES
    assert fileio.foreign_entry(solved) is None
    # Nothing else was left in the parent: no temporary folder, no lock.
    assert [p.name for p in solved.parent.iterdir()] == ["a"]


def test_record_outputs_adds_files_and_their_folders(solved):
    (solved / "models").mkdir()
    (solved / "models" / "m.xml").write_text("x")
    assert fileio.foreign_entry(solved) == "models"
    assert fileio.record_outputs(solved, [solved / "models" / "m.xml"]) is True
    assert fileio.foreign_entry(solved) is None
    files = json.loads((solved / fileio.MANIFEST).read_text())["files"]
    assert "models" in files and "models/m.xml" in files
    with pytest.raises(ValueError):
        fileio.record_outputs(solved, [solved.parent / "elsewhere"])


def test_record_outputs_never_claims_a_directory_without_manifest(tmp_path):
    (tmp_path / "f").write_text("mine")
    assert fileio.record_outputs(tmp_path, ["f"]) is False
    assert not (tmp_path / fileio.MANIFEST).exists()


# ----------------------------------------------------------------------------- --force
@pytest.mark.parametrize("foreign", ["notes.txt", "sub/deep.txt", "models/extra.xml"])
def test_force_refuses_foreign_entries_and_changes_nothing(tmp_path, task, solved, capsys, foreign):
    (solved / foreign).parent.mkdir(parents=True, exist_ok=True)
    (solved / foreign).write_text("the user's own data\n")
    before = tree(tmp_path)
    code, _, err = run_cli(capsys, "solve", task, "-o", solved, "--force", "--quiet")
    line = one_line_error(err)
    assert code == 2
    first = foreign.split("/")[0]  # the first foreign entry of a sorted walk: the unlisted folder itself
    assert f"it holds {first}, which this tool did not write" in line
    assert tree(tmp_path) == before


def test_force_refuses_a_directory_without_manifest(tmp_path, task, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "candidates.json").write_text("{}")  # looks like ours, but nothing vouches for it
    before = tree(tmp_path)
    code, _, err = run_cli(capsys, "solve", task, "-o", out, "--force", "--quiet")
    assert code == 2 and "it holds candidates.json" in one_line_error(err)
    assert tree(tmp_path) == before


@pytest.mark.parametrize("target", ["folder", "parent", "link"])
def test_force_never_replaces_the_input_files_folder_or_its_parents(tmp_path, task, capsys, target):
    if target == "folder":
        out = task.parent
    elif target == "parent":
        out = tmp_path
    else:  # the task reached through a symbolic link to its folder: the real folder is protected
        (tmp_path / "alias").symlink_to(task.parent)
        task = tmp_path / "alias" / task.name
        out = task.parent.resolve()
    # Even a manifest claiming everything must not make the input's folder replaceable.
    files = sorted(p.relative_to(out).as_posix() for p in out.rglob("*"))
    (out / fileio.MANIFEST).write_text(json.dumps({"format": "binary-hands-run/1", "files": files}))
    before = tree(tmp_path)
    code, _, err = run_cli(capsys, "solve", task, "-o", out, "--force", "--quiet")
    assert code == 2 and "it holds the input file" in one_line_error(err)
    assert tree(tmp_path) == before


def test_force_refuses_the_current_directory(tmp_path, task, solved, capsys, monkeypatch):
    monkeypatch.chdir(solved)  # a tool-made directory, so only "it is the cwd" can refuse it
    before = tree(tmp_path)
    code, _, err = run_cli(capsys, "solve", task, "-o", ".", "--force", "--quiet")
    assert code == 2 and "it holds the current directory" in one_line_error(err)
    assert tree(tmp_path) == before


def test_force_replaces_a_tool_made_directory(tmp_path, task, solved, capsys):
    code, _, _ = run_cli(capsys, "replay", solved, "--no-record")
    assert code == 0 and (solved / "validation.json").exists()
    assert fileio.foreign_entry(solved) is None  # replay's outputs were added to the manifest
    code, _, err = run_cli(capsys, "solve", task, "-o", solved, "--force", "--quiet")
    assert code == 0, err
    # The old directory (with validation.json) was replaced as a whole, and the task is the input's bytes.
    assert {p.name for p in solved.iterdir()} == SOLVE_FILES
    assert (solved / "task.json").read_bytes() == task.read_bytes()
    assert [p.name for p in solved.parent.iterdir()] == ["a"]


def test_validate_run_force_refuses_foreign_and_replaces_its_own(tmp_path, task, capsys):
    out = tmp_path / "v"
    args = ("run", task, "-o", out, "--no-record", "--frames", "2", "--models-top", "1", "--no-physics", "--no-plots")
    assert run_cli(capsys, *args)[0] == 0
    assert {p.name for p in out.iterdir()} == SOLVE_FILES | {"models", "validation.json", "validation.npz",
                                                              "embodiment.json"}
    assert fileio.foreign_entry(out) is None
    (out / "models" / "mine.txt").write_text("x")
    before = tree(tmp_path)
    code, _, err = run_cli(capsys, *args, "--force")
    assert code == 2 and "models/mine.txt" in one_line_error(err)
    assert tree(tmp_path) == before
    (out / "models" / "mine.txt").unlink()
    assert run_cli(capsys, *args, "--force")[0] == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in", "v"]


def test_validate_run_names_the_final_directory(tmp_path, task, capsys):
    out = tmp_path / "v"
    code, stdout, _ = run_cli(capsys, "run", task, "-o", out, "--no-record", "--frames", "2", "--no-physics")
    assert code == 0
    assert json.loads((out / "validation.json").read_text())["run"] == str(out)
    for m in (out / "models").iterdir():  # no path at all: a renamed or copied run stays true
        assert ".part" not in m.read_text() and str(tmp_path) not in m.read_text()
    assert ".part" not in stdout


# ----------------------------------------------------------------------------- concurrent writers
@pytest.mark.parametrize("renameat2", [True, False])
def test_two_writers_finishing_together_exactly_one_wins(tmp_path, monkeypatch, renameat2):
    if not renameat2:  # the fallback: the lock file alone
        monkeypatch.setattr(staging, "_renameat2_fn", None)
    for attempt in range(5):
        out = tmp_path / f"out{attempt}"
        barrier = threading.Barrier(2)
        results = []

        def writer(tag, out=out, barrier=barrier, results=results):
            try:
                with staging.staged_directory(out) as stage:
                    (stage / "who").write_text(tag)
                    barrier.wait()  # both are done with their work: now both rename at once
                results.append(("ok", tag))
            except InputError as exc:
                results.append(("refused", str(exc)))

        threads = [threading.Thread(target=writer, args=(t,)) for t in "AB"]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        kinds = sorted(r[0] for r in results)
        assert kinds == ["ok", "refused"], results
        winner = next(r[1] for r in results if r[0] == "ok")
        assert (out / "who").read_text() == winner
        loser = next(r[1] for r in results if r[0] == "refused")
        assert "another run" in loser or "exists" in loser or "meanwhile" in loser
        assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(f".out{attempt}")) == []


@pytest.mark.parametrize("renameat2", [True, False])
def test_a_directory_appearing_meanwhile_is_never_replaced(tmp_path, monkeypatch, renameat2):
    if not renameat2:
        monkeypatch.setattr(staging, "_renameat2_fn", None)
    out = tmp_path / "out"
    with pytest.raises(InputError, match="exists|meanwhile"):
        with staging.staged_directory(out) as stage:
            (stage / "x").write_text("new")
            out.mkdir()  # another program makes an (empty) directory: a plain rename would replace it
    assert out.is_dir() and list(out.iterdir()) == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_concurrent_solve_processes(tmp_path, task):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    for attempt in range(3):
        out = tmp_path / f"r{attempt}"
        # Both processes wait for the same start file, so their runs overlap as much as possible.
        go = tmp_path / f"go{attempt}"
        code = ("import os,sys,time\nwhile not os.path.exists(sys.argv[1]): time.sleep(0.001)\n"
                "from synth.__main__ import main\nsys.exit(main(sys.argv[2:]))")
        procs = [subprocess.Popen([sys.executable, "-c", code, str(go), "solve", str(task), "-o", str(out), "--quiet"],
                                  env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                 for _ in range(2)]
        time.sleep(1.5)  # both have imported everything and wait
        go.write_text("")
        res = [(p.wait(timeout=120), p.stderr.read()) for p in procs]
        codes = sorted(r[0] for r in res)
        assert codes == [0, 2], res
        err = next(e for c, e in res if c == 2)
        line = one_line_error(err)
        assert str(out) in line and ("exists" in line or "another run" in line or "meanwhile" in line)
        assert {p.name for p in out.iterdir()} == SOLVE_FILES
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []


def test_lock_of_a_live_run_refuses_and_a_dead_ones_is_taken_over(tmp_path):
    out = tmp_path / "out"
    lock = tmp_path / ".out.lock"
    lock.write_text(json.dumps(staging.process_marker()))  # this very process: alive
    with pytest.raises(InputError, match=rf"another run \(pid {os.getpid()}\) is writing"):
        with staging.staged_directory(out) as stage:
            (stage / "x").write_text("1")
    assert not out.exists() and lock.exists()
    lock.write_text(json.dumps({"tool": "binary-hands", "pid": dead_pid(), "start": None}))
    with staging.staged_directory(out) as stage:
        (stage / "x").write_text("1")
    assert (out / "x").read_text() == "1" and not lock.exists()


# ----------------------------------------------------------------------------- stale temporaries
def _temp(parent: Path, name: str, pid: int, marker: bool = True, suffix: str = "part") -> Path:
    d = parent / f".{name}.{pid}.abc123.{suffix}"
    (d / name).mkdir(parents=True)
    (d / name / "candidates.npz").write_bytes(b"0" * 1000)
    if marker:
        m = staging.process_marker() if pid == os.getpid() else {"tool": "binary-hands", "pid": pid, "start": None}
        (d / staging.STAGING_MARKER).write_text(json.dumps(m))
    return d


def test_stale_temporaries_of_dead_runs_are_removed_live_and_unmarked_kept(tmp_path, task, capsys):
    runs = tmp_path / "runs"
    runs.mkdir()
    gone = dead_pid()
    dead = _temp(runs, "old-run", gone)
    dead_old = _temp(runs, "other", gone, suffix="old")
    live = _temp(runs, "busy", os.getpid())
    unmarked = _temp(runs, "strange", gone, marker=False)
    wrong_pid = _temp(runs, "mismatch", os.getpid())  # marker of a live pid in a folder named for another
    wrong_pid.rename(runs / f".mismatch.{gone}.abc123.part")
    wrong_pid = runs / f".mismatch.{gone}.abc123.part"
    dead_lock, live_lock = runs / ".x.lock", runs / ".y.lock"
    dead_lock.write_text(json.dumps({"tool": "binary-hands", "pid": gone, "start": None}))
    live_lock.write_text(json.dumps(staging.process_marker()))
    assert run_cli(capsys, "solve", task, "-o", runs / "new", "--quiet")[0] == 0
    assert not dead.exists() and not dead_old.exists() and not dead_lock.exists()
    assert live.exists() and unmarked.exists() and wrong_pid.exists() and live_lock.exists()
    assert (live / "busy" / "candidates.npz").read_bytes() == b"0" * 1000


def test_a_replacement_killed_between_its_renames_is_put_back(tmp_path, task, capsys):
    runs = tmp_path / "runs"
    runs.mkdir()
    box = _temp(runs, "a", dead_pid())
    (box / "a").rename(box / "old")  # the old run directory, moved aside; its place is empty
    assert run_cli(capsys, "solve", task, "-o", runs / "b", "--quiet")[0] == 0
    assert (runs / "a" / "candidates.npz").read_bytes() == b"0" * 1000
    assert not box.exists()


def test_sweep_task_temporaries_are_removed_on_interrupt_and_when_stale(tmp_path, monkeypatch):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    gone = tmp_path / f"sweep-task-{dead_pid()}-abc"
    gone.mkdir()
    dead = {"tool": "binary-hands", "pid": int(gone.name.split("-")[2])}
    (gone / staging.STAGING_MARKER).write_text(json.dumps(dead))
    live = tmp_path / f"sweep-task-{os.getpid()}-def"
    live.mkdir()
    (live / staging.STAGING_MARKER).write_text(json.dumps(staging.process_marker()))
    job = sweep.Job(name="t", hash="0" * 64, topology="2", task={}, kind="file", source="t")

    def interrupted(*a):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        sweep.run_job(job, {}, None, None, interrupted)
    assert sorted(p.name for p in tmp_path.iterdir()) == [live.name]


# ----------------------------------------------------------------------------- write errors
def test_output_under_a_regular_file(tmp_path, task, capsys):
    before = tree(tmp_path)
    for out in (task / "run", task / "a" / "b"):
        code, _, err = run_cli(capsys, "solve", task, "-o", out, "--quiet")
        assert code == 2 and f"{task} is not a directory" in one_line_error(err)
        code, _, err = run_cli(capsys, "run", task, "-o", out, "--no-record")
        assert code == 2 and f"{task} is not a directory" in one_line_error(err)
    assert tree(tmp_path) == before


def _deny(monkeypatch, where: Path):
    """Make creating anything directly in ``where`` fail as a read-only or unwritable directory does.

    Needed because the tests may run as root, for whom permission bits deny nothing.
    """
    real_mkdtemp, real_mkstemp, real_mkdir = tempfile.mkdtemp, tempfile.mkstemp, os.mkdir

    def check(d):
        if d is not None and Path(d).resolve() == where.resolve():
            raise PermissionError(13, "Permission denied", str(d))

    def mkdtemp(*a, dir=None, **k):
        check(dir)
        return real_mkdtemp(*a, dir=dir, **k)

    def mkstemp(*a, dir=None, **k):
        check(dir)
        return real_mkstemp(*a, dir=dir, **k)

    def mkdir(path, *a, **k):
        check(Path(path).parent)
        return real_mkdir(path, *a, **k)

    monkeypatch.setattr(tempfile, "mkdtemp", mkdtemp)
    monkeypatch.setattr(tempfile, "mkstemp", mkstemp)
    monkeypatch.setattr(os, "mkdir", mkdir)


@pytest.mark.parametrize("out", ["ro/run", "ro/deeper/run"])
def test_unwritable_parent(tmp_path, task, capsys, monkeypatch, out):
    (tmp_path / "ro").mkdir()
    _deny(monkeypatch, tmp_path / "ro")
    before = tree(tmp_path)
    for cmd in ("solve", "run"):
        code, _, err = run_cli(capsys, cmd, task, "-o", tmp_path / out, *(["--quiet"] if cmd == "solve" else []))
        line = one_line_error(err)
        assert code == 2 and "Permission denied" in line and str(tmp_path / "ro") in line
    assert tree(tmp_path) == before


@pytest.mark.skipif(os.geteuid() == 0, reason="permission bits deny nothing to root")
def test_read_only_parent_for_real(tmp_path, task, capsys):
    (tmp_path / "ro").mkdir()
    (tmp_path / "ro").chmod(0o555)
    try:
        code, _, err = run_cli(capsys, "solve", task, "-o", tmp_path / "ro" / "run", "--quiet")
        assert code == 2 and "Permission denied" in one_line_error(err)
        assert list((tmp_path / "ro").iterdir()) == []
    finally:
        (tmp_path / "ro").chmod(0o755)


def test_read_only_run_directory_for_replay(tmp_path, solved, capsys, monkeypatch):
    _deny(monkeypatch, solved)
    before = tree(tmp_path)
    code, _, err = run_cli(capsys, "replay", solved, "--no-record")
    line = one_line_error(err)
    assert code == 2 and "Permission denied" in line and str(solved) in line
    assert tree(tmp_path) == before


# ----------------------------------------------------------------------------- Ctrl-C in validate run
def test_sigint_during_validate_run_keeps_nothing_and_a_rerun_succeeds(tmp_path, task):
    out = tmp_path / "runs" / "v"
    out.parent.mkdir()
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    # Thousands of frames make the MuJoCo replay last seconds after synth finished.
    cmd = [sys.executable, "-m", "validate", "run", str(task), "-o", str(out), "--no-record", "--frames", "3000",
           "--no-progress"]
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    staged = []
    while time.monotonic() < deadline and p.poll() is None:
        # synth finished: its summary is in the staging directory, and validation is not yet written
        staged = [d for d in (tmp_path / "runs").glob(".v.*.part") if (d / "v" / "candidates.json").exists()
                  and not (d / "v" / "validation.json").exists()]
        if staged:
            break
        time.sleep(0.01)
    assert staged and p.poll() is None, "the run ended before synth's output was seen"
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert err.strip().splitlines()[-1].startswith("interrupted: no partial output was kept")
    assert list((tmp_path / "runs").iterdir()) == []  # no run directory, no temporary folder, no lock
    code = subprocess.run(cmd[:-3] + ["--frames", "2", "--no-physics"], env=env, capture_output=True,
                          text=True).returncode
    assert code == 0 and (out / "validation.json").exists()


def test_npz_deflates_what_compresses_and_stores_the_rest(tmp_path):
    # numpy reads every member back exactly; random bytes are stored, zeros and small integers
    # deflated; the bytes depend on the arrays only (the
    # validation.npz digest in validation.json is of them): two writes are the same file.
    import zipfile

    import numpy as np

    from hands_kernel import zipwrite

    rng = np.random.default_rng(3)
    arrays = {"noise": rng.integers(0, 256, size=200_000, dtype=np.uint8), "zeros": np.zeros((50000, 3)),
              "c": np.arange(12, dtype=np.int32).reshape(3, 4), "s": np.array("text"), "e": np.empty((0, 2))}
    zipwrite.write_npz_deflated(tmp_path / "x.npz", arrays)
    zipwrite.write_npz_deflated(tmp_path / "y.npz", arrays)
    assert (tmp_path / "x.npz").read_bytes() == (tmp_path / "y.npz").read_bytes()
    with zipfile.ZipFile(tmp_path / "x.npz") as z:
        assert z.testzip() is None
        kind = {i.filename: i.compress_type for i in z.infolist()}
        assert kind["noise.npy"] == zipfile.ZIP_STORED and kind["zeros.npy"] == zipfile.ZIP_DEFLATED
        assert z.getinfo("zeros.npy").compress_size < z.getinfo("zeros.npy").file_size / 100
    with np.load(tmp_path / "x.npz") as z:
        for k, v in arrays.items():
            assert z[k].dtype == v.dtype and np.array_equal(z[k], v), k


def test_parallel_deflate_is_one_valid_stream_whatever_the_threads(tmp_path, monkeypatch):
    # Members of several chunks, of exactly one chunk, of none: zipfile checks every CRC,
    # zlib inflates each member as one stream, numpy reads the arrays back, Info-ZIP's unzip
    # (another implementation, where installed) tests the archive; one thread writes the same
    # bytes as many; beyond the zip64 limit zipfile writes the archive instead.
    import shutil
    import subprocess
    import zipfile
    import zlib

    import numpy as np

    from hands_kernel import zipwrite

    rng = np.random.default_rng(7)
    chunk = zipwrite.CHUNK
    # "residual": float32 round-off of a few dozen distinct values, whose repeats string matching finds.
    arrays = {"residual": (rng.integers(1, 40, 3 * chunk // 4 + 123) * 2.0 ** -52).astype(np.float32),
              "exact": np.zeros(chunk - 128, dtype=np.uint8), "steps": np.arange(chunk // 2, dtype=np.float64),
              "empty": np.empty((0, 3)), "noise": rng.integers(0, 256, size=3 * chunk, dtype=np.uint8),
              "lines": rng.normal(size=(chunk // 16, 6))}
    chosen = {}
    write = zipwrite.write_zip

    def spy(f, members):
        chosen.update({name: deflate for name, _, deflate in members})
        write(f, members)
    monkeypatch.setattr(zipwrite, "write_zip", spy)
    zipwrite.write_npz_deflated(tmp_path / "many.npz", arrays)
    # Random bytes are stored, everything else deflated (float64 noise too: by a few per cent).
    assert chosen["noise.npy"] is False and chosen["lines.npy"] is True and chosen["residual.npy"] is True
    monkeypatch.setattr(zipwrite, "cpu_count", lambda: 1)
    zipwrite.write_npz_deflated(tmp_path / "one.npz", arrays)
    assert (tmp_path / "many.npz").read_bytes() == (tmp_path / "one.npz").read_bytes()
    data = (tmp_path / "many.npz").read_bytes()
    with zipfile.ZipFile(tmp_path / "many.npz") as z:
        assert z.testzip() is None
        infos = {i.filename: i for i in z.infolist()}
        for i in infos.values():
            if i.compress_type == zipfile.ZIP_DEFLATED:
                start = i.header_offset + 30 + len(i.filename)
                body = zlib.decompressobj(-15)
                out = body.decompress(data[start:start + i.compress_size])
                assert body.eof and not body.unused_data and len(out) == i.file_size, i.filename
    assert infos["residual.npy"].file_size > 2 * chunk and infos["residual.npy"].compress_type == zipfile.ZIP_DEFLATED
    assert infos["noise.npy"].compress_type == zipfile.ZIP_STORED
    with np.load(tmp_path / "many.npz") as z:
        assert sorted(z.files) == sorted(arrays)
        for k, v in arrays.items():
            assert z[k].dtype == v.dtype and np.array_equal(z[k], v), k
    if shutil.which("unzip"):
        r = subprocess.run(["unzip", "-tq", str(tmp_path / "many.npz")], capture_output=True, text=True)
        assert r.returncode == 0, r.stdout + r.stderr
    monkeypatch.setattr(zipwrite, "_LIMIT", 1 << 20)
    zipwrite.write_npz_deflated(tmp_path / "zip64.npz", arrays)
    with np.load(tmp_path / "zip64.npz") as z:
        for k, v in arrays.items():
            assert np.array_equal(z[k], v), k


def test_json_files_read_back_as_written_and_keep_number_lists_on_one_line(tmp_path):
    # Oracle: the standard library's own encoder and decoder; only the whitespace is ours.
    import json
    import math

    obj = {"a": 1, "b": [1.5, -2e-15, 0.0], "c": [{"x": [1, 2]}, [3, [4]]], "d": {}, "e": [], "f": None,
           "g": {7: "seven", True: "t", None: "n", 1.5: "f"}, "h": ("p", "q"), "i": "s\u00e9\n"}
    fileio.write_json(tmp_path / "x.json", obj)
    text = (tmp_path / "x.json").read_text()
    assert json.loads(text) == json.loads(json.dumps(obj))
    assert '"b": [1.5, -2e-15, 0.0]' in text and '"h": ["p", "q"]' in text
    assert text.endswith("}\n") and text.count("\n") == len(text.splitlines())
    for bad in ({"x": [math.nan]}, {"x": math.inf}):
        with pytest.raises(ValueError):
            fileio.dumps_json(bad)


def test_read_npz_is_numpys_reading_and_refuses_corrupt_members(tmp_path):
    # Oracle: numpy.load (zipfile and zlib) on the same file; a flipped byte inside a deflated
    # member is refused (bad stream or CRC), never read as other numbers.
    import zipfile

    import numpy as np

    from hands_kernel import zipwrite

    rng = np.random.default_rng(11)
    arrays = {"r": (rng.integers(1, 40, 300_000) * 2.0 ** -52).astype(np.float32), "noise": rng.integers(
        0, 256, 200_000, dtype=np.uint8), "t": np.array("text"), "z": np.zeros((0, 3)), "n": np.array([np.nan, 1.0])}
    zipwrite.write_npz_deflated(tmp_path / "a.npz", arrays)
    got = zipwrite.read_npz(tmp_path / "a.npz")
    with np.load(tmp_path / "a.npz") as z:
        assert sorted(got) == sorted(z.files)
        for k in z.files:
            assert got[k].dtype == z[k].dtype and np.array_equal(got[k], z[k], equal_nan=z[k].dtype.kind == "f"), k
    assert list(zipwrite.read_npz(tmp_path / "a.npz", ["t"])) == ["t"]
    with pytest.raises(KeyError):
        zipwrite.read_npz(tmp_path / "a.npz", ["missing"])
    data = bytearray((tmp_path / "a.npz").read_bytes())
    with zipfile.ZipFile(tmp_path / "a.npz") as zf:
        info = zf.getinfo("r.npy")
    assert info.compress_type == zipfile.ZIP_DEFLATED
    data[info.header_offset + 30 + len("r.npy") + info.compress_size // 2] ^= 0x55
    with pytest.raises(zipfile.BadZipFile):
        zipwrite.read_npz(bytes(data))
