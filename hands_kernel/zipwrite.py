"""The ``.npz`` files a run writes: zip archives whose members are deflated on every CPU.

Python's :mod:`zipfile` deflates one member after another with zlib on one CPU; a run's
residual arrays (tens of MB of float32 round-off, which deflates only about 2x) made that the
largest single cost of writing an ``s = 4`` run (1 CPU-s at zlib's fastest level). Here the
deflate streams come from ISA-L (``isal``, Intel's deflate library: at its level 3 the same
size as zlib's level 1, measured on a run's arrays, seven times faster), and each member is cut
into chunks of :data:`CHUNK` bytes deflated by their own compressors in a thread pool; every
chunk but a member's last ends with a sync flush (an empty stored block, on a byte boundary,
not final), so their concatenation is one valid deflate stream, the way ``pigz`` writes gzip
files. The archive is a plain zip (APPNOTE 6.3: local headers, central directory, end record)
that :mod:`zipfile` and ``numpy.load`` read (zlib inflates it); its bytes depend only on the
members, not on the number of threads.

Archives that would need zip64 fields (a member or the archive beyond 4 GiB, or more than
65,535 members) are written by :mod:`zipfile` itself, one member after another.
"""

from __future__ import annotations

import io
import struct
import zipfile
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import BinaryIO

import numpy as np
from isal import isal_zlib

from hands_kernel.fileio import atomic_path
from hands_kernel.forked import cpu_count

__all__ = ["CHUNK", "LEVEL", "STORE_RATIO", "read_npz", "write_npz_deflated", "write_zip"]

#: Bytes of a member deflated as one piece: large enough that a fresh compressor's lost
#: history costs nothing measurable, small enough to share a 10 MB array among the CPUs.
CHUNK = 1 << 20
#: ISA-L's deflate level (0-3): 3, its best, is zlib level 1's size on a run's arrays.
LEVEL = 3
_LIMIT = 0xFFFFFFFF  # beyond: zip64 fields (left to zipfile)
_DOS_DATE = (0 << 9) | (1 << 5) | 1  # 1980-01-01, the zip epoch: the bytes do not depend on the clock
_DOS_TIME = 0
_VERSION = 20  # 2.0: deflate


def _deflate(data, last: bool = True) -> bytes:
    co = isal_zlib.compressobj(LEVEL, isal_zlib.DEFLATED, -15)  # raw deflate, as zip stores it
    return co.compress(data) + co.flush(isal_zlib.Z_FINISH if last else isal_zlib.Z_SYNC_FLUSH)


def write_zip(f: BinaryIO, members: Sequence[tuple[str, bytes | memoryview, bool]]) -> None:
    """Write the zip archive of ``members`` ``(name, data, deflate)`` to the binary file ``f``
    (``deflate`` false: stored as it is)."""
    raw = [(name, memoryview(data).cast("B"), deflate) for name, data, deflate in members]
    total = sum(len(d) for _, d, _ in raw)
    # A deflated chunk can exceed its input by a few bytes per 16 KiB; 1 % covers it widely.
    if len(raw) >= 0xFFFF or total + total // 100 + 200 * len(raw) + (1 << 16) >= _LIMIT:
        _write_with_zipfile(f, raw)
        return
    with ThreadPoolExecutor(max_workers=cpu_count()) as pool:
        pending = []
        for name, data, deflate in raw:
            crc_f = pool.submit(isal_zlib.crc32, data)
            chunks = None
            if deflate:
                starts = range(0, max(len(data), 1), CHUNK)
                chunks = [pool.submit(_deflate, data[s:s + CHUNK], s + CHUNK >= len(data)) for s in starts]
            pending.append((name, data, crc_f, chunks))
        central = []
        offset = 0
        for name, data, crc_f, chunks in pending:
            body = [data] if chunks is None else [c.result() for c in chunks]
            size = sum(len(b) for b in body)
            crc = crc_f.result() & 0xFFFFFFFF
            method = zipfile.ZIP_STORED if chunks is None else zipfile.ZIP_DEFLATED
            fname = name.encode("utf-8")
            flags = 0x800 if not fname.isascii() else 0  # bit 11: the name is UTF-8
            head = struct.pack("<4s5H3L2H", b"PK\x03\x04", _VERSION, flags, method, _DOS_TIME, _DOS_DATE,
                               crc, size, len(data), len(fname), 0)
            f.write(head)
            f.write(fname)
            for b in body:
                f.write(b)
            central.append(struct.pack("<4s6H3L5H2L", b"PK\x01\x02", _VERSION, _VERSION, flags, method,
                                       _DOS_TIME, _DOS_DATE, crc, size, len(data), len(fname), 0, 0, 0, 0, 0,
                                       offset) + fname)
            offset += len(head) + len(fname) + size
    directory = b"".join(central)
    f.write(directory)
    f.write(struct.pack("<4s4H2LH", b"PK\x05\x06", 0, 0, len(central), len(central), len(directory), offset, 0))


def _write_with_zipfile(f: BinaryIO, raw) -> None:
    # zipfile deflates with zlib (level 1: ISA-L's level 3 size), one member after another.
    with zipfile.ZipFile(f, "w", allowZip64=True) as zf:
        for name, data, deflate in raw:
            info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
            zf.writestr(info, data, compress_type=zipfile.ZIP_DEFLATED if deflate else zipfile.ZIP_STORED,
                        compresslevel=1)


#: A member whose sample deflates to more than this fraction of its size is stored as it is
#: (random bytes); everything a run writes deflates by more than 1 % (even the float64 lines of
#: the stage tables by ~3 %, which keeps an s = 4 run directory within 50 MB).
STORE_RATIO = 0.99
_SAMPLE = 1 << 16


def write_npz_deflated(path: str | Path, arrays: dict) -> None:
    """``arrays`` as a ``.npz`` (a zip numpy reads), atomically: each member deflated on every
    CPU (:func:`write_zip`), or stored where a sample of it shows that deflating would not pay
    (:data:`STORE_RATIO`)."""
    members: list[tuple[str, memoryview, bool]] = []
    for name, a in arrays.items():
        buf = io.BytesIO()
        np.lib.format.write_array(buf, np.asanyarray(a), allow_pickle=False)
        raw = buf.getbuffer()
        sample = bytes(raw[len(raw) // 2:len(raw) // 2 + _SAMPLE])
        stored = len(sample) == _SAMPLE and len(_deflate(sample)) > STORE_RATIO * len(sample)
        members.append((f"{name}.npy", raw, not stored))
    with atomic_path(path, suffix=".npz") as tmp, open(tmp, "wb") as f:
        write_zip(f, members)


def read_npz(source, names=None) -> dict:
    """The arrays of a ``.npz`` (a path, or its bytes), as ``numpy.load`` reads them (pickles
    refused), members ``names`` only if given; deflated members inflated by ISA-L (several times
    zlib's speed), others as zipfile reads them. Errors are numpy's and zipfile's (``ValueError``,
    ``zipfile.BadZipFile``, ``EOFError``, ``KeyError`` for a missing name)."""
    data = source if isinstance(source, (bytes, bytearray, memoryview)) else Path(source).read_bytes()
    out = {}
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        infos = {i.filename[:-4]: i for i in zf.infolist() if i.filename.endswith(".npy")}
        for name in (infos if names is None else names):
            info = infos[name]
            if info.compress_type == zipfile.ZIP_DEFLATED and not info.flag_bits & 0x1:  # not encrypted
                body = _member_bytes(data, info)
                try:
                    raw = isal_zlib.decompress(body, -15, info.file_size or 1)
                except Exception as exc:  # isal_zlib.error (untyped in its stubs): corrupt data only
                    raise zipfile.BadZipFile(f"member {info.filename!r}: {exc}") from None
                if len(raw) != info.file_size or (isal_zlib.crc32(raw) & 0xFFFFFFFF) != info.CRC:
                    raise zipfile.BadZipFile(f"bad CRC or size in member {info.filename!r}")
            else:
                raw = zf.read(info)
            out[name] = np.lib.format.read_array(io.BytesIO(raw), allow_pickle=False)
    return out


def _member_bytes(data, info: zipfile.ZipInfo) -> memoryview:
    """The compressed bytes of member ``info``: after its local header (whose name and extra
    field lengths may differ from the central directory's)."""
    off = info.header_offset
    head = bytes(data[off:off + 30])
    if len(head) < 30 or head[:4] != b"PK\x03\x04":
        raise zipfile.BadZipFile(f"bad local header of member {info.filename!r}")
    name_len, extra_len = struct.unpack("<2H", head[26:30])
    start = off + 30 + name_len + extra_len
    return memoryview(data)[start:start + info.compress_size]
