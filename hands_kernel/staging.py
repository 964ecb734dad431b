"""Run directories made atomically, locks, and the temporaries of killed runs.

Run directories (:func:`staged_directory`) are built in a temporary sibling and renamed into
place at the end, with the manifest of everything written (:mod:`hands_kernel.fileio`).
``--force`` replaces a directory only when the manifest vouches for everything in it, never
one holding the input file or the current directory. The final rename is exclusive (Linux
``renameat2(RENAME_NOREPLACE)``, and a lock file beside the target held across check and
rename), so of two runs writing the same directory exactly one succeeds; a run that finds the
directory it was asked to replace already replaced by another run writes nothing, so of two
``--force`` runs too exactly one wins. Inside a run directory, :func:`run_lock` serialises the
commands that put files into it (:class:`hands_kernel.outputs.Outputs`). Temporary folders and
locks of runs that were killed are removed by the next run into the same parent, once their
creating process is provably gone.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import json
import os
import re
import shutil
import tempfile
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from hands_kernel.errors import InputError
from hands_kernel.fileio import _write_manifest, foreign_entry, record_everything

__all__ = ["staged_directory", "clean_stale_temporaries", "pid_alive", "process_marker", "marker_is_dead",
           "run_lock", "display_path", "STAGING_MARKER", "STAGE_PREFIX", "RUN_LOCK"]

#: Marker inside a temporary folder of this tool: the pid (and its start time) that owns it.
STAGING_MARKER = ".binary-hands-staging.json"
_TEMP_NAME = re.compile(r"^\.(?P<name>.+)\.(?P<pid>\d+)\.[^./]+\.(?:part|old)$")


# --------------------------------------------------------------------------------------------
# Processes: is the creator of a temporary folder or lock still running?
# --------------------------------------------------------------------------------------------
def _start_time(pid: int) -> str | None:
    """The kernel's start time of ``pid`` (``/proc/PID/stat`` field 22), ``None`` where unknown.

    A pid alone can be reused by an unrelated process after the owner died; pid plus start
    time cannot (within one boot).
    """
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rfind(")") + 2:].split()  # the command name may hold spaces and parentheses
    return fields[19] if len(fields) > 19 else None


def pid_alive(pid: int, start: str | None = None) -> bool:
    """Whether process ``pid`` runs (and, given ``start``, is the same process that had that start time)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        pass
    if start is not None:
        now = _start_time(pid)
        if now is not None and now != start:
            return False
    return True


def process_marker() -> dict:
    """What a temporary folder or lock records about its creator."""
    return {"tool": "binary-hands", "pid": os.getpid(), "start": _start_time(os.getpid())}


def marker_is_dead(path: str | Path) -> bool:
    """``True`` only if ``path`` is this tool's marker and the process it names is gone."""
    try:
        m = json.loads(Path(path).read_text())
        if m.get("tool") != "binary-hands":
            return False
        return not pid_alive(int(m["pid"]), m.get("start"))
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return False  # not provably ours: keep it


# --------------------------------------------------------------------------------------------
# Exclusive rename and the lock beside a target
# --------------------------------------------------------------------------------------------
_AT_FDCWD = -100
_RENAME_NOREPLACE = 1
_RENAME_EXCHANGE = 2
_renameat2_fn: Any
try:
    _renameat2_fn = ctypes.CDLL(None, use_errno=True).renameat2
    _renameat2_fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    _renameat2_fn.restype = ctypes.c_int
except (AttributeError, OSError):  # not glibc >= 2.28 / not Linux
    _renameat2_fn = None


def _renameat2(src, dst, flags: int) -> bool:
    """``renameat2(src, dst, flags)``: ``True`` if done, ``False`` where the system or file system lacks it."""
    if _renameat2_fn is None:
        return False
    if _renameat2_fn(_AT_FDCWD, os.fsencode(src), _AT_FDCWD, os.fsencode(dst), flags) == 0:
        return True
    e = ctypes.get_errno()
    if e in (errno.ENOSYS, errno.EINVAL, errno.EOPNOTSUPP):
        return False
    raise OSError(e, os.strerror(e), str(dst))


@contextlib.contextmanager
def _target_lock(target: Path, shown):
    """Hold ``.NAME.lock`` beside ``target`` (created exclusively) for the check-and-rename of a run directory."""
    with _lock(target.parent / f".{target.name}.lock",
               lambda holder: f"{shown}: another run{holder} is writing this directory right now; "
                              f"nothing was written (try again when it has finished)"):
        yield


#: The lock inside a run directory held while a command puts its outputs in place (and while
#: ``--force`` swaps the directory): those moments last milliseconds, so a second writer waits.
RUN_LOCK = ".binary-hands-run.lock"
#: Name prefix of a command's staging folder inside the directory it writes into
#: (:class:`hands_kernel.outputs.Outputs`).
STAGE_PREFIX = ".binary-hands-stage."
RUN_LOCK_WAIT_S = 10.0


@contextlib.contextmanager
def run_lock(run_dir: Path, shown) -> Iterator[None]:
    """Hold :data:`RUN_LOCK` inside ``run_dir``, waiting up to :data:`RUN_LOCK_WAIT_S` for another holder."""
    with _lock(Path(run_dir) / RUN_LOCK,
               lambda holder: f"{shown}: another command{holder} is writing into it; nothing was written "
                              f"(try again when it has finished)", wait_s=RUN_LOCK_WAIT_S):
        yield


@contextlib.contextmanager
def _lock(lock: Path, busy, wait_s: float = 0.0) -> Iterator[None]:
    """Create ``lock`` exclusively (taking over the lock of a process that is gone) for the block;
    :class:`InputError` ``busy(holder)`` when a live process holds it for longer than ``wait_s``."""
    deadline = time.monotonic() + wait_s
    took_over = False
    while True:
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            break
        except FileExistsError:
            if not took_over and marker_is_dead(lock):
                _remove_stale_lock(lock)
                took_over = True
                continue
            if time.monotonic() >= deadline:
                raise InputError(busy(_lock_holder(lock))) from None
            time.sleep(0.02)
    try:
        os.write(fd, json.dumps(process_marker()).encode())
    finally:
        os.close(fd)
    try:
        yield
    finally:
        lock.unlink(missing_ok=True)


def _lock_holder(lock: Path) -> str:
    try:
        return f" (pid {int(json.loads(lock.read_text())['pid'])})"
    except (OSError, ValueError, KeyError, TypeError):
        return ""


def _remove_stale_lock(lock: Path) -> None:
    # Two runs may find the same stale lock: each first moves it to a private name (only one
    # move of that file can succeed), then checks the moved file is still the dead one.
    private = lock.with_name(f"{lock.name}.{os.getpid()}.stale")
    try:
        os.rename(lock, private)
    except FileNotFoundError:
        return
    if marker_is_dead(private):
        private.unlink(missing_ok=True)
    else:  # a live lock was created in between: give it back
        try:
            os.link(private, lock)
        except FileExistsError:
            pass
        private.unlink(missing_ok=True)


# --------------------------------------------------------------------------------------------
# Stale temporary folders
# --------------------------------------------------------------------------------------------
def clean_stale_temporaries(parent: str | Path) -> list[Path]:
    """Remove ``parent/.NAME.PID.*.part`` / ``.old`` folders (and ``.NAME.lock`` files) of this tool whose
    process is gone; return the folders removed.

    A folder counts as ours only if it holds :data:`STAGING_MARKER` naming the pid of its
    name; a live process's folder (a concurrent run) is never touched. A folder left by a
    replacement killed between its two renames still holds the previous run directory
    (``old``): it is put back when its place is empty.
    """
    parent = Path(parent)
    removed: list[Path] = []
    try:
        entries = sorted(parent.iterdir())
    except OSError:
        return removed
    for d in entries:
        if d.name.startswith(".") and d.name.endswith(".lock") and d.is_file() and marker_is_dead(d):
            _remove_stale_lock(d)  # a lock of a killed run: nobody can hold it any more
            continue
        m = _TEMP_NAME.match(d.name)
        if not m or d.is_symlink() or not d.is_dir():
            continue
        marker = d / STAGING_MARKER
        try:
            if int(json.loads(marker.read_text())["pid"]) != int(m["pid"]):
                continue
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if not marker_is_dead(marker):
            continue
        old, target = d / "old", parent / m["name"]
        if old.is_dir() and not os.path.lexists(target):
            with contextlib.suppress(OSError):
                if not _renameat2(old, target, _RENAME_NOREPLACE):
                    os.rename(old, target)
        shutil.rmtree(d, ignore_errors=True)
        removed.append(d)
    return removed


# --------------------------------------------------------------------------------------------
# Run directories
# --------------------------------------------------------------------------------------------
def _check_target(path: Path, shown, force: bool, protect) -> None:
    """Refuse ``path`` unless it is absent, or (``force``) a directory of this tool's outputs only."""
    if not os.path.lexists(path):
        return
    if not force:
        raise InputError(f"{shown}: output directory exists (use --force to replace it)")
    if path.is_symlink():
        raise InputError(f"{shown}: is a symbolic link; --force replaces only a run directory this tool made")
    if not path.is_dir():
        raise InputError(f"{shown}: exists and is not a directory")
    real = path.resolve()
    for p, what in [(Path.cwd(), "the current directory")] + [(Path(p), f"the input file {p}") for p in protect]:
        rp = p.resolve()
        if rp == real or real in rp.parents:
            raise InputError(f"{shown}: not replaced: it holds {what}")
    clean_stale_temporaries(path)  # a killed command's staging folder inside is the tool's own
    bad = foreign_entry(path)
    if bad is not None and (bad == RUN_LOCK or bad.startswith(STAGE_PREFIX)):
        raise InputError(f"{shown}: not replaced: another command is writing into it right now")
    if bad is not None:
        raise InputError(f"{shown}: not replaced: it holds {bad}, which this tool did not write "
                         f"(--force replaces only this tool's own outputs)")


def _identity(path: Path) -> tuple[int, int, int] | None:
    """Which directory a name stands for, and since when (``None`` if absent): its device, inode
    and change time. The time tells a directory made meanwhile from the one seen even where the
    file system gives the new one the old one's freed inode; it also moves when entries are added
    or removed inside, which a --force run then refuses as well (another writer was at work)."""
    try:
        st = os.lstat(path)
    except (FileNotFoundError, NotADirectoryError):
        return None
    return st.st_dev, st.st_ino, st.st_ctime_ns


#: Staging directories being built (absolute path -> the name the user gave the final
#: directory): messages about a file in one name the file where it will be.
_STAGES: dict[str, str] = {}


def display_path(path: str | Path) -> str:
    """``path`` as a user should read it: a path inside a run directory being staged is named
    inside the directory it will become (``runs/x/recording.mcap``, not the temporary sibling)."""
    full = os.path.abspath(path)
    for stage, final in _STAGES.items():
        if full == stage or full.startswith(stage + os.sep):
            return str(Path(final) / os.path.relpath(full, stage)) if full != stage else final
    return str(path)


def _os_error(shown, exc: OSError, what: str) -> InputError:
    # The path the user asked for, not the tool's temporary sibling: that is the one they can act on.
    return InputError(f"{shown}: cannot {what} ({exc.strerror or exc})")


@contextlib.contextmanager
def staged_directory(path: str | Path, force: bool = False,
                     protect: Iterable[str | Path] = ()) -> Iterator[Path]:
    """Create run directory ``path`` atomically: build it under a temporary sibling and rename.

    Yields the directory to fill; it already holds the manifest (record what is written with
    :func:`record_outputs`) and has ``path``'s base name (so names derived from it are final).
    An existing ``path`` is refused unless ``force``, and then replaced only if it holds
    nothing but this tool's outputs and neither the current directory nor a file of
    ``protect`` (the inputs). Checked before the work and again, under a lock, at the rename;
    the rename never replaces a directory that appeared meanwhile. On any error, including
    Ctrl-C, ``path`` is left as it was and the temporary folder is removed.
    """
    shown = path
    path = Path(os.path.abspath(path))  # "." and ".." get a name; symbolic links stay unresolved
    _check_target(path, shown, force, protect)
    # The directory this run was asked to replace (None: none). Another run that replaced it
    # meanwhile has won: this one must not replace that run's result in turn.
    seen = _identity(path)
    for p in path.parents:
        if os.path.lexists(p):
            if not p.is_dir():
                raise InputError(f"{shown}: cannot create it: {p} is not a directory")
            break
    created = []  # parents this call made: removed again if the run fails
    for p in reversed([path.parent, *path.parent.parents]):
        if not os.path.lexists(p):
            created.append(p)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        _remove_empty(created)
        raise _os_error(shown, exc, "create the output directory's parent") from None
    clean_stale_temporaries(path.parent)
    try:
        box = Path(tempfile.mkdtemp(prefix=f".{path.name}.{os.getpid()}.", suffix=".part", dir=path.parent))
    except OSError as exc:
        _remove_empty(created)
        raise _os_error(shown, exc, "create the output directory") from None
    try:
        (box / STAGING_MARKER).write_text(json.dumps(process_marker()))
        stage = box / path.name
        stage.mkdir()
        _write_manifest(stage, [])
        _STAGES[str(stage)] = str(shown)
        yield stage
        try:
            record_everything(stage)  # every file the stages wrote, with its digest
        except OSError as exc:
            raise _os_error(shown, exc, "write the run directory's manifest") from None
        with _target_lock(path, shown):
            _check_target(path, shown, force, protect)
            now = _identity(path)
            if now is not None and now != seen:
                raise InputError(f"{shown}: another run {'created' if seen is None else 'replaced'} this "
                                 f"directory meanwhile; nothing was written (its result is kept)")
            try:
                if now is not None:
                    with run_lock(path, shown):  # no command of this tool is putting files into it
                        _swap(stage, path, box)
                elif not _renameat2(stage, path, _RENAME_NOREPLACE):
                    os.rename(stage, path)  # without renameat2 the lock alone keeps other runs of this tool out
            except OSError as exc:
                if exc.errno in (errno.EEXIST, errno.ENOTEMPTY):
                    raise InputError(f"{shown}: another program created this directory meanwhile; "
                                     f"nothing was written") from None
                raise _os_error(shown, exc, "rename the finished run directory into place") from None
    except BaseException:
        shutil.rmtree(box, ignore_errors=True)
        _remove_empty(created)
        raise
    finally:
        _STAGES.pop(str(box / path.name), None)
        shutil.rmtree(box, ignore_errors=True)


def _swap(stage: Path, path: Path, box: Path) -> None:
    """Put ``stage`` at ``path`` and the previous ``path`` into ``box`` (removed with it)."""
    if _renameat2(stage, path, _RENAME_EXCHANGE):
        return
    old = box / "old"  # a run killed between these renames leaves old here: the next run puts it back
    os.rename(path, old)
    try:
        os.rename(stage, path)
    except BaseException:
        os.rename(old, path)
        raise


def _remove_empty(dirs) -> None:
    for d in reversed(dirs):
        try:
            d.rmdir()
        except OSError:
            break
