"""The results table ``sweep.jsonl``: one JSON line per task, appended by the client only.

Only the client appends, each line with one ``os.write`` of the full line on an
``O_APPEND`` descriptor followed by ``fsync``: a crash can leave at most one partial
trailing line, which :class:`ResultTable` drops (truncates) on load. Appending is O(1) per
result, where rewriting the table through temp+rename per batch would be O(n) and still
need batching to bound the loss. Results are keyed by task content hash: a hash already in
the table is never written again, so retried or duplicated work cannot duplicate a line.

The fields of a line are those of :func:`binary_hands.sweep.worker.run_job`; :func:`error_record`
is the line of a task that never produced one of its own.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from binary_hands.sweep.spec import Job
from hands_kernel.errors import InputError
from hands_kernel.fileio import loads_json

__all__ = ["ResultTable", "TABLE", "error_record", "finite", "comparable_record"]

TABLE = "sweep.jsonl"


class ResultTable:
    """``sweep.jsonl``: one JSON object per line, keyed by ``"hash"``; appended atomically per line."""

    def __init__(self, path):
        self.path = Path(path)
        self.records: dict[str, dict] = {}
        self.dropped_partial = False
        self._fd = None

    def load(self) -> dict[str, dict]:
        """Read every complete line; truncate a trailing partial line (an interrupted append)."""
        self.records = {}
        if not self.path.exists():
            return self.records
        data = self.path.read_bytes()
        good = 0
        pos = 0
        while pos < len(data):
            nl = data.find(b"\n", pos)
            if nl < 0:
                break
            try:
                rec = loads_json(data[pos:nl], str(self.path))
                h = rec["hash"]
            except (ValueError, KeyError, TypeError):
                # Only the last line can be cut short; a bad line in the middle is not ours.
                lineno = data.count(b"\n", 0, pos) + 1
                raise InputError(f"{self.path}: line {lineno} is not a sweep result") from None
            self.records.setdefault(h, rec)
            pos = good = nl + 1
        if good < len(data):
            self.dropped_partial = True
            with open(self.path, "r+b") as f:
                f.truncate(good)
                f.flush()
                os.fsync(f.fileno())
        return self.records

    def append(self, record: dict) -> bool:
        """Append ``record`` unless its hash is already in the table; ``True`` if written."""
        if record["hash"] in self.records:
            return False
        line = (json.dumps(finite(record), allow_nan=False, separators=(",", ":")) + "\n").encode()
        if self._fd is None:
            self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        view = memoryview(line)
        while view:  # regular files take the whole line in one write; loop only for safety
            n = os.write(self._fd, view)
            view = view[n:]
        os.fsync(self._fd)
        self.records[record["hash"]] = record
        return True

    def close(self):
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def finite(obj):
    """``obj`` as strict JSON: non-finite floats become null, NumPy scalars Python ones."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite(v) for v in obj]
    if isinstance(obj, np.generic):
        return finite(obj.item())
    return obj


def error_record(job: Job, message: str) -> dict:
    """The table line of ``job`` failed with ``message`` (status "error", every result field null)."""
    return {"name": job.name, "hash": job.hash, "topology": job.topology, "kind": job.kind,
            "source": job.source, "base_hash": job.base_hash, "index": job.index, "noise": job.noise,
            "status": "error", "verdict": None, "candidates": None, "candidates_total": None,
            "validated": None, "worst": None, "validation_digest": None, "best": None, "match": None,
            "seconds": None, "error": message, "run_dir": None, "worker": None}


def comparable_record(rec: dict) -> dict:
    """A table line without what legitimately differs between runs (timing, worker, run dir)."""
    return {k: v for k, v in rec.items() if k not in ("seconds", "worker", "run_dir")}
