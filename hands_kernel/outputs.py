"""One output rule for every command that writes: :class:`Outputs`, the files of one command.

A command that writes files (``models``, ``physics``, ``tolerance``, ``replay``, ``plot``,
``screenshot``, ``export``, ``paper --write-task``, and every stage of ``run``) opens an
:class:`Outputs` on the directory it writes into, writes each file to the path :meth:`Outputs.path`
gives (a private staging folder), and leaves the block: then, and only if the block succeeded,
every file is put in place together and the directory's manifest updated last. The rule it
keeps (docs/CONVENTIONS.md, Section 10):

- **No write through a link.** Every folder between the directory and a file, and the file
  itself, must be a real folder or file: a symbolic link (to anywhere) is refused, so nothing
  is written outside the directory the command was given.
- **No overwrite of a file the tool did not write.** An existing file is replaced only when the
  manifest lists it and its bytes are the ones the tool wrote (its SHA-256); a user's file, a
  file edited since, a folder or a link in its place is refused, and nothing is written.
- **Every file in the manifest**, with its digest: the directory's ``.binary-hands-run.json``
  (created where the directory has none; a directory below one that has one, such as
  ``RUN/plots``, is recorded in that one).
- **All or nothing.** Nothing touches the directory before the commit; the commit moves the
  staged files into place under the directory's lock with Ctrl-C held back, and puts every
  previous file back if any move or the manifest write fails. Files of a group the command
  owns (``owns``: its earlier outputs, such as the ``sim_*.xml`` of an earlier ``physics``)
  that it does not write again are removed in the same commit, so a directory never holds
  new outputs beside old ones of the same command.
- **One writer wins.** Each file's manifest entry is read when the command registers it and
  compared under the lock at the commit: a command that finds a file rewritten by another
  command meanwhile writes nothing.
- **Errors are one line** naming the final file (not the staging path): a full disk, a
  read-only folder, an error of an outside writer (the MCAP and rerun writers).
"""

from __future__ import annotations

import contextlib
import errno
import fnmatch
import json
import os
import shutil
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from hands_kernel.errors import InputError
from hands_kernel.fileio import MANIFEST, _write_manifest, dumps_json, file_digest, read_manifest, tool_written
from hands_kernel.forked import interrupts_held
from hands_kernel.staging import (
    STAGE_PREFIX,
    STAGING_MARKER,
    clean_stale_temporaries,
    display_path,
    process_marker,
    run_lock,
)

__all__ = ["Outputs", "governing_root", "outputs_of"]


def governing_root(folder: str | Path) -> Path:
    """The directory whose manifest governs files written into ``folder``: the nearest folder at
    or above it that holds a manifest (``RUN`` for ``RUN/plots``), else ``folder`` itself (it
    gets one). Lexical: a symbolic link on the way is not followed (and is refused when written
    through)."""
    folder = Path(os.path.abspath(folder))
    for p in (folder, *folder.parents):
        if os.path.lexists(p / MANIFEST):
            return p
    return folder


class Outputs:
    """The files one command writes below ``root``, committed together when the block succeeds.

    ``owns``: glob patterns (relative to ``root``) of the command's earlier outputs that this
    commit replaces as a group. ``replace``: an existing file of the tool may be replaced
    (``export`` without ``--force`` refuses). ``protect``: input files that are never written.
    ``shown``: how messages name ``root``.
    """

    def __init__(self, root: str | Path, *, owns: Iterable[str] = (), replace: bool = True,
                 protect: Iterable[str | Path] = (), shown: str | Path | None = None):
        self.root = Path(os.path.abspath(root))
        self.shown = display_path(shown if shown is not None else root)
        self.owns = tuple(owns)
        self.replace = replace
        self.protect = {Path(os.path.abspath(p)) for p in protect}
        self._entries: dict[str, Path] = {}  # relative path -> staged path
        self._seen: dict[str, str | None] = {}  # relative path -> its manifest digest when registered
        self._box: Path | None = None
        self._created: list[Path] = []
        self._made_root = False
        self.written: list[Path] = []

    # ------------------------------------------------------------------ the block
    @classmethod
    def into(cls, folder: str | Path, **kw: Any) -> Outputs:
        """Outputs for files in ``folder``, under its governing directory (:func:`governing_root`)."""
        return cls(governing_root(folder), **kw)

    def __enter__(self) -> Outputs:
        return self

    def __exit__(self, kind, exc, tb) -> None:
        if kind is None:
            self.commit()
        else:
            self.discard()

    # ------------------------------------------------------------------ registering files
    def __truediv__(self, name: str) -> Path:
        """``root / name``: a file of the directory (``out / "physics.json"``)."""
        return self.root / name

    def rel(self, dest: str | Path) -> str:
        """``dest`` (a path as ``open`` takes it: absolute, or relative to the current directory;
        ``out / name`` for a file of the directory) relative to ``root``; refused outside it."""
        full = Path(os.path.abspath(dest))
        try:
            rel = full.relative_to(self.root)
        except ValueError:
            raise InputError(f"{display_path(dest)}: outside {self.shown}, where this command writes") from None
        if rel == Path(".") or rel.as_posix() == MANIFEST or rel.parts[0].startswith(STAGE_PREFIX):
            raise InputError(f"{dest}: not a file this command may write")
        return rel.as_posix()

    def final(self, dest: str | Path) -> Path:
        """Where ``dest`` will be once committed."""
        return self.root / self.rel(dest)

    def display(self, dest: str | Path) -> str:
        """``dest`` as messages name it: under the directory's name as given (``runs/x/...``),
        and where it will be for a staged run (:func:`hands_kernel.staging.display_path`)."""
        return self._shown(self.rel(dest))

    def _shown(self, rel: str) -> str:
        shown = display_path(self.root / rel)
        return str(Path(self.shown) / rel) if shown == str(self.root / rel) else shown

    def path(self, dest: str | Path) -> Path:
        """Register output ``dest`` and return the staging path to write it to (its folder exists).

        Refused at once (before any work): a folder on the way or the file itself is a symbolic
        link, not a folder, or the file exists and is not this tool's unchanged output.
        """
        rel = self.rel(dest)
        if rel in self._entries:
            return self._entries[rel]
        self._check_dest(rel)
        m = read_manifest(self.root)
        self._seen[rel] = None if m is None else m["digests"].get(rel, "" if rel in m["files"] else None)
        box = self._staging()
        staged = box / "files" / rel
        try:
            staged.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise self._error(rel, exc) from None
        self._entries[rel] = staged
        return staged

    def check(self, dest: str | Path) -> None:
        """Refuse ``dest`` now, as :meth:`path` would, without creating anything (no staging
        folder, no directory): for a command that checks an output before its work and writes
        it after."""
        self._check_dest(self.rel(dest))

    def _check_dest(self, rel: str) -> None:
        final = self.root / rel
        if final in self.protect or any(p.exists() and final.exists() and os.path.samefile(p, final)
                                        for p in self.protect):
            raise InputError(f"{self._shown(rel)}: is an input of this command; it is never overwritten")
        p = self.root
        for part in Path(rel).parts[:-1]:
            p = p / part
            if os.path.islink(p):
                raise InputError(f"{self._shown(p.relative_to(self.root).as_posix())}: is a symbolic link; "
                                 f"binary-hands writes only into folders it can vouch for, never through a link "
                                 f"(nothing was written)")
            if os.path.lexists(p) and not p.is_dir():
                raise InputError(f"{self._shown(p.relative_to(self.root).as_posix())}: exists and is not a folder "
                                 f"(nothing was written)")
        if not os.path.lexists(final):
            return
        why = tool_written(self.root, rel)
        if why is not None:
            raise InputError(f"{self._shown(rel)}: exists and {why}; it is never overwritten (move it away; "
                             f"nothing was written)")
        if not self.replace:
            raise InputError(f"{self._shown(rel)}: exists (use --force to replace it)")

    def _staging(self) -> Path:
        if self._box is not None:
            return self._box
        missing = [p for p in (self.root, *self.root.parents) if not os.path.lexists(p)]
        for p in reversed(missing):
            if os.path.lexists(p.parent) and not p.parent.is_dir():
                raise InputError(f"{self.shown}: cannot create it: {p.parent} is not a folder")
        try:
            self.root.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"{self.shown}: cannot create the folder ({exc.strerror or exc})") from None
        self._created = list(reversed(missing))
        self._made_root = self.root in self._created
        if not self.root.is_dir():  # the directory itself may be a link the user gave (runs/latest)
            raise InputError(f"{self.shown}: is not a folder")
        clean_stale_temporaries(self.root)  # staging folders of commands that were killed
        try:
            box = Path(tempfile.mkdtemp(prefix=f"{STAGE_PREFIX}{os.getpid()}.", suffix=".part", dir=self.root))
        except OSError as exc:
            self._remove_created()
            raise InputError(f"{self.shown}: cannot write into it ({exc.strerror or exc})") from None
        self._box = box  # from here on, discard() removes it
        try:
            (box / STAGING_MARKER).write_text(json.dumps(process_marker()))
        except OSError as exc:
            self.discard()
            raise InputError(f"{self.shown}: cannot write into it ({exc.strerror or exc})") from None
        except BaseException:
            self.discard()
            raise
        return box

    # ------------------------------------------------------------------ writing
    @contextlib.contextmanager
    def writing(self, dest: str | Path) -> Iterator[Path]:
        """The staging path of ``dest`` for the block to write; any error of the block that is a
        file-system error (or an outside writer's failure to write) is one line naming ``dest``."""
        rel = self.rel(dest)
        staged = self.path(self.root / rel)
        try:
            yield staged
        except OSError as exc:
            raise self._error(rel, exc) from None

    def write_bytes(self, dest: str | Path, data: bytes) -> Path:
        with self.writing(dest) as p:
            p.write_bytes(data)
        return self.final(dest)

    def write_text(self, dest: str | Path, text: str) -> Path:
        return self.write_bytes(dest, text.encode("utf-8"))

    def write_json(self, dest: str | Path, obj: Any) -> Path:
        """``obj`` as :func:`hands_kernel.fileio.write_json` writes it."""
        return self.write_text(dest, dumps_json(obj) + "\n")

    def _error(self, rel: str, exc: OSError) -> InputError:
        return InputError(f"{self._shown(rel)}: cannot write it ({exc.strerror or exc}); nothing was written")

    # ------------------------------------------------------------------ commit
    def discard(self) -> None:
        """Drop every staged file: the directory is left as it was."""
        if self._box is not None:
            shutil.rmtree(self._box, ignore_errors=True)
            self._box = None
        self._remove_created()
        self._entries.clear()

    def _remove_created(self) -> None:
        for d in reversed(self._created):
            try:
                d.rmdir()
            except OSError:
                break
        self._created = []

    def commit(self) -> list[Path]:
        """Put every staged file in place and record them (see the module docstring); the final paths."""
        if not self._entries:
            self.discard()
            return []
        assert self._box is not None
        try:
            digests = {}
            for rel, staged in self._entries.items():
                if not staged.is_file():
                    raise InputError(f"{self._shown(rel)}: was not written (internal: no staged file)")
                # Staged files are written 0600 by some writers (mkstemp); give the umask's bits.
                umask = os.umask(0)
                os.umask(umask)
                os.chmod(staged, 0o666 & ~umask)
                digests[rel] = file_digest(staged)
            with run_lock(self.root, self.shown), interrupts_held():
                self._put_in_place(digests)
        except OSError as exc:
            self.discard()
            raise InputError(f"{self.shown}: cannot put the outputs in place ({exc.strerror or exc}); "
                             f"nothing was written") from None
        except BaseException:
            self.discard()
            raise
        self.written = [self.root / rel for rel in sorted(self._entries)]
        shutil.rmtree(self._box, ignore_errors=True)
        self._box, self._created = None, []
        return self.written

    def _put_in_place(self, digests: dict[str, str]) -> None:
        m = read_manifest(self.root)
        files: set[str] = set() if m is None else set(m["files"])
        known: dict[str, str] = {} if m is None else dict(m["digests"])
        for rel in self._entries:
            now = known.get(rel, "" if rel in files else None)
            if now != self._seen[rel]:
                raise InputError(f"{self._shown(rel)}: another command wrote it meanwhile; nothing was written")
            self._check_dest(rel)
        stale = []
        for rel in sorted(files):
            if rel in self._entries or not any(fnmatch.fnmatchcase(rel, pat) for pat in self.owns):
                continue
            full = self.root / rel
            if os.path.lexists(full) and not full.is_dir():
                why = tool_written(self.root, rel, m)
                if why is not None:
                    raise InputError(f"{self._shown(rel)}: an earlier output of this command {why}; it is not "
                                     f"removed (move it away; nothing was written)")
                stale.append(rel)
            elif not os.path.lexists(full):
                stale.append(rel)  # listed but gone: only its entry goes
        assert self._box is not None
        backup = self._box / "backup"
        backup.mkdir()
        done: list[tuple[str, Path | None]] = []  # (rel, backup of the previous file or None)
        removed: list[tuple[str, Path]] = []
        made: list[Path] = []
        try:
            for n, rel in enumerate(sorted(self._entries)):
                final = self.root / rel
                for d in reversed(Path(rel).parents[:-1]):  # folders on the way, outermost first
                    folder = self.root / d
                    if not os.path.lexists(folder):
                        folder.mkdir()
                        made.append(folder)
                prev = None
                if os.path.lexists(final):
                    prev = backup / f"{n}"
                    _keep_copy(final, prev)
                _move(self._entries[rel], final)
                done.append((rel, prev))
            for n, rel in enumerate(stale):
                full = self.root / rel
                if os.path.lexists(full):
                    kept = backup / f"stale{n}"
                    os.rename(full, kept)
                    removed.append((rel, kept))
            for rel in self._entries:
                files |= {rel} | {q.as_posix() for q in Path(rel).parents if q != Path(".")}
                known[rel] = digests[rel]
            for rel in stale:
                files.discard(rel)
                known.pop(rel, None)
            # Atomic: a temporary file renamed into place. A folder this command made holds only
            # the tool's files; one of the user's that had no manifest, the user's too.
            _write_manifest(self.root, files, known, made=None if m is not None else bool(self._made_root))
        except BaseException:
            for rel, kept in reversed(removed):
                with contextlib.suppress(OSError):
                    os.rename(kept, self.root / rel)
            for rel, prev in reversed(done):
                with contextlib.suppress(OSError):
                    if prev is not None:
                        os.replace(prev, self.root / rel)
                    else:
                        os.unlink(self.root / rel)
            for folder in reversed(made):
                with contextlib.suppress(OSError):
                    folder.rmdir()
            raise


def _keep_copy(src: Path, dst: Path) -> None:
    """A copy of ``src`` at ``dst`` to put back on failure: a hard link (instant) where the file
    system allows, else a byte copy."""
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def _move(src: Path, dst: Path) -> None:
    try:
        os.replace(src, dst)
    except OSError as exc:
        if exc.errno != errno.EXDEV:  # dst on another file system (a mount point inside the directory)
            raise
        tmp = dst.with_name(f".{dst.name}.{os.getpid()}.part")
        shutil.copy2(src, tmp)
        os.replace(tmp, dst)


@contextlib.contextmanager
def outputs_of(out: Outputs | None, root: str | Path, **kw: Any) -> Iterator[Outputs]:
    """``out`` itself when a caller passes its own (it commits), else an :class:`Outputs` on
    ``root`` committed when the block succeeds: how a library writer serves both a command of
    its own and a command that writes more files in the same commit."""
    if out is not None:
        yield out
        return
    with Outputs(root, **kw) as own:
        yield own
