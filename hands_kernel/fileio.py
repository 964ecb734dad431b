"""Output files and the manifest, shared by every stage.

Reading: :func:`read_json` reads only a regular file of bounded size (a FIFO or a device is
refused before a byte is read) and refuses a key given twice in one object. Writing: every
file is written under a temporary name in its directory and renamed into place when complete
(``os.replace`` is atomic on POSIX); commands write through :class:`hands_kernel.outputs.Outputs`,
which stages all of a command's files and commits them together.

Each directory the tool writes holds a manifest, :data:`MANIFEST`, listing every file and folder
the tool wrote there with the SHA-256 of each file's bytes: ``--force`` replaces only what it
vouches for (:func:`foreign_entry`), a command overwrites only a file it lists unchanged
(:func:`tool_written`), and a command that reads a run checks a file against it. Run
directories themselves are staged and renamed into place by :mod:`hands_kernel.staging`.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import stat
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from hands_kernel.errors import InputError
from hands_kernel.identity import tool_version
from hands_kernel.limits import MAX_JSON_BYTES

__all__ = ["atomic_path", "dumps_json", "read_json", "read_bounded", "loads_json", "write_json", "write_text",
           "write_npz", "record_outputs", "record_everything", "foreign_entry", "tool_written", "read_manifest",
           "file_digest", "MANIFEST"]

#: The manifest every run directory holds: ``{"format", "tool", "version", "made_by_tool", "files":
#: [relative paths], "digests": {relative path: SHA-256 of the file's bytes}}``; ``made_by_tool``
#: is false for a folder of the user's that the tool wrote files into (its other files are the user's).
MANIFEST = ".binary-hands-run.json"
MANIFEST_FORMAT = "binary-hands-run/2"
#: Formats read: the first listed names only; the second adds each file's SHA-256 (``digests``).
MANIFEST_FORMATS = ("binary-hands-run/1", MANIFEST_FORMAT)


def read_bounded(path: str | Path, what: str, limit: int = MAX_JSON_BYTES,
                 error: type[Exception] = InputError) -> bytes:
    """The bytes of the regular file ``path`` of at most ``limit`` bytes; any problem is one
    ``error`` line naming the file and ``what`` it is.

    A FIFO, a device (``/dev/zero``), a socket or a directory is refused before a byte is read:
    the file is opened without blocking (a FIFO's open would wait for a writer) and its type
    checked on the open descriptor, so nothing swapped in between is read.
    """
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except FileNotFoundError:
        raise error(f"{path}: {what} not found") from None
    except OSError as exc:
        raise error(f"{path}: cannot read {what} ({exc.strerror or exc})") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise error(f"{path}: {what} is {_file_kind(st.st_mode)}, not a regular file")
        if st.st_size > limit:
            raise error(f"{path}: {what} is {st.st_size} bytes, more than the {limit} bytes accepted "
                        f"(docs/CONVENTIONS.md, limits)")
        chunks, size = [], 0
        while size <= limit:  # a file that grows while read stops at the limit too
            chunk = os.read(fd, min(1 << 20, limit + 1 - size))
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
        if size > limit:
            raise error(f"{path}: {what} is more than the {limit} bytes accepted (docs/CONVENTIONS.md, limits)")
        return b"".join(chunks)
    except OSError as exc:
        raise error(f"{path}: cannot read {what} ({exc.strerror or exc})") from None
    finally:
        os.close(fd)


def _file_kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


class _DuplicateKey(ValueError):
    pass


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict:
    out: dict = {}
    for k, v in pairs:
        if k in out:
            raise _DuplicateKey(k)
        out[k] = v
    return out


def loads_json(text: str | bytes, where: str, error: type[Exception] = InputError, what: str = "JSON") -> Any:
    """Parse JSON text strictly: a key given twice in one object is refused (JSON leaves it
    undefined, and Python's parser keeps the last one silently). ``where`` names the text in the
    one-line ``error``."""
    try:
        return json.loads(text, object_pairs_hook=_no_duplicates)
    except _DuplicateKey as exc:
        raise error(f"{where}: duplicate key {str(exc.args[0])[:40]!r} in a JSON object "
                    f"(each key may appear once)") from None
    except json.JSONDecodeError as exc:
        raise error(f"{where}: not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
    except RecursionError:
        # The decoder recurses once per nesting level; no file of ours nests beyond a handful.
        raise error(f"{where}: {what} is nested too deeply to be read") from None
    except UnicodeDecodeError:
        raise error(f"{where}: {what} is not UTF-8 text") from None
    except ValueError:
        # Python refuses integers of more than sys.get_int_max_str_digits() (4300) digits.
        raise error(f"{where}: {what} holds a number with too many digits") from None


def read_json(path: str | Path, what: str, error: type[Exception] = InputError, limit: int = MAX_JSON_BYTES) -> Any:
    """Parse the JSON file ``path`` (a regular file of at most ``limit`` bytes, strict: no
    duplicate keys); any problem is one ``error`` line naming the file and ``what`` it is."""
    data = read_bounded(path, what, limit, error)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{path}: cannot read {what} (UnicodeDecodeError: {exc})") from None
    return loads_json(text, str(path), error, what)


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
# Manifest
# --------------------------------------------------------------------------------------------


def _read_manifest(run_dir: Path) -> dict | None:
    """The manifest of ``run_dir`` with ``files`` (a list) and ``digests`` (path -> SHA-256 hex;
    empty for the first format, which listed names only); ``None`` if missing or unreadable."""
    try:
        m = loads_json(read_bounded(run_dir / MANIFEST, "manifest"), str(run_dir / MANIFEST))
    except InputError:
        return None
    if not isinstance(m, dict) or m.get("format") not in MANIFEST_FORMATS or not isinstance(m.get("files"), list):
        return None
    digests = m.get("digests", {})
    if not isinstance(digests, dict) or not all(isinstance(v, str) for v in digests.values()):
        return None
    m["digests"] = {str(k): v for k, v in digests.items()}
    # The first format was written only into directories the tool made.
    m["made_by_tool"] = bool(m.get("made_by_tool", True))
    return m


def read_manifest(run_dir: str | Path) -> dict | None:
    """``run_dir``'s manifest (``files``, ``digests``), or ``None`` where it has none this tool can read."""
    return _read_manifest(Path(run_dir))


def _write_manifest(run_dir: Path, files, digests: dict[str, str] | None = None, made: bool | None = None) -> None:
    """Write the manifest; ``made``: whether the tool made the directory, so that everything in it
    is its own (``None``: as the manifest there says; a new one: ``True``)."""
    files = sorted(set(files))
    kept = {k: v for k, v in sorted((digests or {}).items()) if k in files}
    if made is None:
        old = _read_manifest(run_dir)
        made = True if old is None else old["made_by_tool"]
    write_json(run_dir / MANIFEST, {"format": MANIFEST_FORMAT, "tool": "binary-hands", "version": tool_version(),
                                    "made_by_tool": made, "files": files, "digests": kept})


def file_digest(path: str | Path) -> str:
    """SHA-256 (hex) of the bytes of ``path``: the identity of a file the tool wrote (never of
    the numbers in it, which differ in their last bits between machines)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _with_parents(rel: str) -> set[str]:
    p = Path(rel)
    return {rel} | {q.as_posix() for q in p.parents if q != Path(".")}


def record_outputs(run_dir: str | Path, paths: Iterable[str | Path]) -> bool:
    """Add ``paths`` (absolute, or relative to ``run_dir``) and their digests to ``run_dir``'s manifest.

    Every folder between ``run_dir`` and a path is recorded too. Does nothing and returns
    ``False`` for a directory without a manifest (not made by this tool: claiming its files
    would let ``--force`` delete them). Raises ``ValueError`` for a path outside ``run_dir``.
    Commands write through :class:`hands_kernel.outputs.Outputs`, which records what it commits;
    this is for a directory the tool staged itself (:func:`staged_directory`).
    """
    run_dir = Path(run_dir)
    m = _read_manifest(run_dir)
    if m is None:
        return False
    files, digests = set(m["files"]), dict(m["digests"])
    base = Path(os.path.abspath(run_dir))
    for p in paths:
        p = Path(p)
        full = Path(os.path.abspath(p if p.is_absolute() else base / p))
        rel = full.relative_to(base)
        if rel == Path("."):
            continue
        files |= _with_parents(rel.as_posix())
        if full.is_file() and not full.is_symlink():
            digests[rel.as_posix()] = file_digest(full)
    if files != set(m["files"]) or digests != m["digests"]:
        _write_manifest(run_dir, files, digests)
    return True


def record_everything(run_dir: str | Path) -> None:
    """Make ``run_dir``'s manifest list every entry it holds, with the digest of every file: for
    a staging directory, private to this process, all of whose content the tool wrote."""
    run_dir = Path(run_dir)
    files, digests = set(), {}
    for top, dirs, names in os.walk(run_dir):
        rel_top = Path(top).relative_to(run_dir)
        for name in dirs + names:
            rel = (rel_top / name).as_posix()
            if rel == MANIFEST:
                continue
            files.add(rel)
            if name in names and not os.path.islink(os.path.join(top, name)):
                digests[rel] = file_digest(os.path.join(top, name))
    _write_manifest(run_dir, files, digests)


def tool_written(run_dir: str | Path, rel: str, manifest: dict | None = None) -> str | None:
    """Why ``run_dir/rel`` (an existing entry) is not a file this tool wrote and left unchanged;
    ``None`` when it is: listed in the manifest, a regular file, and (where the manifest has its
    digest) holding the bytes written."""
    run_dir = Path(run_dir)
    m = _read_manifest(run_dir) if manifest is None else manifest
    path = run_dir / rel
    if os.path.islink(path):
        return "is a symbolic link, which this tool never writes"
    if not path.is_file():
        return "is not a regular file"
    if m is None:
        return f"was not written by binary-hands ({run_dir / MANIFEST} does not exist)"
    if rel not in m["files"]:
        return f"was not written by binary-hands (not listed in {run_dir / MANIFEST})"
    want = m["digests"].get(rel)
    if want is not None and file_digest(path) != want:
        return f"changed since binary-hands wrote it (its SHA-256 differs from {run_dir / MANIFEST})"
    return None


def foreign_entry(run_dir: str | Path) -> str | None:
    """The first entry (relative path, sorted walk) of ``run_dir`` that is not this tool's
    unchanged output, with the reason; ``None`` if none.

    An entry is this tool's when its manifest lists it and, for a file whose digest it holds,
    the bytes are the ones written; a symbolic link never is. An empty directory has nothing to
    lose and holds no foreign entry. A directory without a readable manifest is foreign as a
    whole (its first entry is named).
    """
    run_dir = Path(run_dir)
    m = _read_manifest(run_dir)
    listed = set() if m is None else set(m["files"])
    if m is None and os.path.lexists(run_dir / MANIFEST):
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
            full = os.path.join(top, name)
            if os.path.islink(full):
                return f"{rel} (a symbolic link)"
            want = m["digests"].get(rel) if m is not None else None
            if want is not None and (not os.path.isfile(full) or file_digest(full) != want):
                return f"{rel} (changed since this tool wrote it)"
    return None
