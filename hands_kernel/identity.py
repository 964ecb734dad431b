"""What identifies a file the tool wrote: the tool's version, and a design's fingerprint.

A design fingerprint is the SHA-256 of one candidate's design as stored (its axes ``(J, 6)`` and
angles ``(M, J)`` as float64 little-endian bytes in C order, with their shapes), the topology
notation, the task hash and the tool version. It identifies the *stored* numbers: a model file,
an ``embodiment.json`` entry or a recording carries the fingerprint of the candidate of
``candidates.npz`` it was made from, so a reader can tell that they belong together. It is never
an identity of a computed result across machines (another machine computes other last bits, and
so another fingerprint, for the same design; docs/CONVENTIONS.md, Section 1).
"""

from __future__ import annotations

import hashlib

import numpy as np
import numpy.typing as npt

__all__ = ["FALLBACK_VERSION", "tool_version", "design_fingerprint"]

#: Version recorded when the package is not installed (run from a source checkout); keep it in
#: step with pyproject.toml.
FALLBACK_VERSION = "0.2.0"


def tool_version() -> str:
    """The installed ``binary-hands`` version, else :data:`FALLBACK_VERSION`."""
    from importlib import metadata

    try:
        return metadata.version("binary-hands")
    except metadata.PackageNotFoundError:
        return FALLBACK_VERSION


def design_fingerprint(axes: npt.ArrayLike, angles: npt.ArrayLike, topology: str, task_hash: str,
                       version: str | None = None) -> str:
    """SHA-256 (hex) of one candidate's design as stored: axes ``(J, 6)``, angles ``(M, J)``.

    Text fields are length-prefixed so that no two field tuples hash alike; any bit of any number
    changes the digest.
    """
    h = hashlib.sha256(b"binary-hands design fingerprint v1\0")
    for arr in (axes, angles):
        a = np.ascontiguousarray(np.asarray(arr, dtype="<f8"))
        h.update(repr(a.shape).encode() + b"\0")
        h.update(a.tobytes(order="C"))
    for text in (topology, task_hash, tool_version() if version is None else version):
        b = str(text).encode()
        h.update(len(b).to_bytes(8, "little") + b)
    return h.hexdigest()
