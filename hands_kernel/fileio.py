"""Atomic output files and run directories, shared by every stage.

Every output is written under a temporary name in the same directory and renamed into place
when complete (``os.replace`` is atomic on POSIX), so an interrupted stage never leaves a
partial or corrupted file behind.

Run directories (:func:`staged_directory`) are built in a temporary sibling and renamed into
place at the end. Each holds a manifest, :data:`MANIFEST`, listing every file and folder the
tool wrote there (stages that add files later call :func:`record_outputs`); ``--force``
replaces a directory only when the manifest vouches for everything in it, never one holding
the input file or the current directory. The final rename is exclusive (Linux
``renameat2(RENAME_NOREPLACE)``, and a lock file beside the target held across check and
rename), so of two runs writing the same directory exactly one succeeds. Temporary folders of
runs that were killed are removed by the next run into the same parent, once their creating
process is provably gone.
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
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from hands_kernel.errors import InputError

__all__ = ["atomic_path", "dumps_json", "read_json", "write_json", "write_text", "write_npz",
           "staged_directory", "record_outputs", "foreign_entry", "clean_stale_temporaries", "pid_alive",
           "process_marker", "marker_is_dead", "MANIFEST", "STAGING_MARKER"]

#: The manifest every run directory holds: ``{"format", "tool", "version", "files": [relative paths]}``.
MANIFEST = ".binary-hands-run.json"
MANIFEST_FORMAT = "binary-hands-run/1"
#: Marker inside a temporary folder of this tool: the pid (and its start time) that owns it.
STAGING_MARKER = ".binary-hands-staging.json"
_TEMP_NAME = re.compile(r"^\.(?P<name>.+)\.(?P<pid>\d+)\.[^./]+\.(?:part|old)$")


def read_json(path: str | Path, what: str, error: type[Exception] = InputError) -> Any:
    """Parse the JSON file ``path``; any problem is one ``error`` line naming the file and ``what`` it is."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise error(f"{path}: {what} not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f"{path}: cannot read {what} ({exc.__class__.__name__}: {exc})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise error(f"{path}: not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
    except RecursionError:
        # The decoder recurses once per nesting level; no file of ours nests beyond a handful.
        raise error(f"{path}: {what} is nested too deeply to be read") from None
    except ValueError:
        # Python refuses integers of more than sys.get_int_max_str_digits() (4300) digits.
        raise error(f"{path}: {what} holds a number with too many digits") from None


@contextlib.contextmanager
def atomic_path(path: str | Path, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` if the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix or ".part",
                                    dir=path.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        # mkstemp creates the file 0600; give the result the permissions the umask asks for.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text(path: str | Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_json(path: str | Path, obj: Any) -> None:
    """``obj`` as JSON, indented by two spaces, a list of numbers or strings on one line (a
    fingertip's three errors, a pose): what people read, in fewer lines than one number each."""
    write_text(path, dumps_json(obj) + "\n")


def dumps_json(obj: Any, indent: str = "") -> str:
    """:func:`write_json`'s text of ``obj`` (NaN and infinity refused, as ``allow_nan=False``)."""
    inner = indent + "  "
    if isinstance(obj, dict) and obj:
        # Keys as json.dumps makes them: a number, true, false or null as its JSON text.
        items = (f"{inner}{json.dumps(k if isinstance(k, str) else json.dumps(k))}: {dumps_json(v, inner)}"
                 for k, v in obj.items())
        return "{\n" + ",\n".join(items) + f"\n{indent}}}"
    if isinstance(obj, (list, tuple)) and obj and any(isinstance(v, (dict, list, tuple)) for v in obj):
        return "[\n" + ",\n".join(f"{inner}{dumps_json(v, inner)}" for v in obj) + f"\n{indent}]"
    return json.dumps(obj, allow_nan=False)


def write_npz(path: str | Path, **arrays: Any) -> None:
    # Any, not ArrayLike: numpy's stub would match the unpacked arrays to savez's allow_pickle.
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez(tmp, **arrays)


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
# Manifest
# --------------------------------------------------------------------------------------------
def _tool_version() -> str:
    try:
        from importlib.metadata import version

        return version("binary-hands")
    except Exception:  # running from a checkout that was never installed
        return "unknown"


def _read_manifest(run_dir: Path) -> dict | None:
    try:
        m = json.loads((run_dir / MANIFEST).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(m, dict) or m.get("format") != MANIFEST_FORMAT or not isinstance(m.get("files"), list):
        return None
    return m


def _write_manifest(run_dir: Path, files) -> None:
    write_json(run_dir / MANIFEST, {"format": MANIFEST_FORMAT, "tool": "binary-hands", "version": _tool_version(),
                                    "files": sorted(set(files))})


def record_outputs(run_dir: str | Path, paths: Iterable[str | Path]) -> bool:
    """Add ``paths`` (absolute, or relative to ``run_dir``) to ``run_dir``'s manifest, atomically.

    Every folder between ``run_dir`` and a path is recorded too. Does nothing and returns
    ``False`` for a directory without a manifest (not made by this tool: claiming its files
    would let ``--force`` delete them). Raises ``ValueError`` for a path outside ``run_dir``.
    """
    run_dir = Path(run_dir)
    m = _read_manifest(run_dir)
    if m is None:
        return False
    files = set(m["files"])
    base = Path(os.path.abspath(run_dir))
    for p in paths:
        p = Path(p)
        rel = Path(os.path.abspath(p if p.is_absolute() else base / p)).relative_to(base)
        if rel == Path("."):
            continue
        files.add(rel.as_posix())
        files.update(q.as_posix() for q in rel.parents if q != Path("."))
    if files != set(m["files"]):
        _write_manifest(run_dir, files)
    return True


def foreign_entry(run_dir: str | Path) -> str | None:
    """The first entry (relative path, sorted walk) of ``run_dir`` its manifest does not list; ``None`` if none.

    An empty directory has nothing to lose and holds no foreign entry. A directory without a
    readable manifest is foreign as a whole (its first entry is named).
    """
    run_dir = Path(run_dir)
    m = _read_manifest(run_dir)
    listed = set() if m is None else set(m["files"])
    if m is None and (run_dir / MANIFEST).exists():
        return f"{MANIFEST} (not a manifest this tool can read)"
    for top, dirs, files in os.walk(run_dir):  # symbolic links are entries, never followed
        dirs.sort()
        rel_top = Path(top).relative_to(run_dir)
        for name in sorted(files + dirs):
            rel = (rel_top / name).as_posix()
            if rel == MANIFEST and m is not None:
                continue
            if rel not in listed:
                return rel
    return None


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
    lock = target.parent / f".{target.name}.lock"
    for attempt in range(2):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            break
        except FileExistsError:
            if attempt or not marker_is_dead(lock):
                holder = _lock_holder(lock)
                raise InputError(f"{shown}: another run{holder} is writing this directory right now; "
                                 f"nothing was written (try again when it has finished)") from None
            _remove_stale_lock(lock)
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
    bad = foreign_entry(path)
    if bad is not None:
        raise InputError(f"{shown}: not replaced: it holds {bad}, which this tool did not write "
                         f"(--force replaces only this tool's own outputs)")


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
        yield stage
        with _target_lock(path, shown):
            _check_target(path, shown, force, protect)
            try:
                if os.path.lexists(path):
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
