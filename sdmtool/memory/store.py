"""One memory in one file: magic, format version, a JSON header, raw arrays, a SHA-256 checksum.

Layout (all integers little-endian)::

    b"SDMTOOL-MEMORY\\n\\0"  (16 bytes)   magic: refuses foreign files
    uint32 format version
    uint64 header length, header (UTF-8 JSON: parameters, state, array descriptors)
    arrays, back to back, C order, at the offsets the header gives
    32 bytes SHA-256 of everything before it: refuses corrupt or truncated files

The file is written under a temporary name and renamed, so a crash never leaves half a file.
"""

from __future__ import annotations

import hashlib
import json
import os
import struct
from pathlib import Path

import numpy as np

from sdmtool.atomic import atomic_open
from sdmtool.errors import MemoryFileError

MAGIC = b"SDMTOOL-MEMORY\n\0"
FORMAT_VERSION = 2  # 2: learn_radius, and spread as a distance (docs/memory.md)
_DIGEST = 32


def save_arrays(path: str | os.PathLike, header: dict, arrays: dict[str, np.ndarray]) -> None:
    """Write ``header`` (JSON-able) and ``arrays`` to ``path`` atomically."""
    path = Path(path)
    described = []
    offset = 0
    for name, array in arrays.items():
        described.append({"name": name, "dtype": array.dtype.str, "shape": list(array.shape),
                          "offset": offset, "nbytes": int(array.nbytes)})
        offset += int(array.nbytes)
    head = json.dumps({"header": header, "arrays": described}).encode()
    digest = hashlib.sha256()
    with atomic_open(path) as f:
        for chunk in (MAGIC, struct.pack("<IQ", FORMAT_VERSION, len(head)), head):
            f.write(chunk)
            digest.update(chunk)
        for array in arrays.values():
            data = memoryview(np.ascontiguousarray(array)).cast("B")
            f.write(data)
            digest.update(data)
        f.write(digest.digest())


def load_arrays(path: str | os.PathLike) -> tuple[dict, dict[str, np.ndarray]]:
    """Read what :func:`save_arrays` wrote; raise MemoryFileError for anything else."""
    path = Path(path)
    try:
        blob = path.read_bytes()
    except OSError as exc:
        raise MemoryFileError(f"memory file {path}: cannot be read ({exc.strerror}).") from exc
    if not blob.startswith(MAGIC):
        raise MemoryFileError(f"memory file {path}: not an sdmtool memory (bad magic bytes).")
    fixed = len(MAGIC) + 12
    if len(blob) < fixed + _DIGEST:
        raise MemoryFileError(f"memory file {path}: truncated (only {len(blob)} bytes).")
    version, head_len = struct.unpack_from("<IQ", blob, len(MAGIC))
    if version != FORMAT_VERSION:
        raise MemoryFileError(f"memory file {path}: format version {version}, expected "
                              f"{FORMAT_VERSION}.")
    body, stored = blob[:-_DIGEST], blob[-_DIGEST:]
    if hashlib.sha256(body).digest() != stored:
        raise MemoryFileError(f"memory file {path}: checksum mismatch (corrupt or truncated).")
    try:
        meta = json.loads(blob[fixed: fixed + head_len])
        start = fixed + head_len
        arrays = {}
        for item in meta["arrays"]:
            lo = start + item["offset"]
            raw = body[lo: lo + item["nbytes"]]
            arrays[item["name"]] = np.frombuffer(raw, dtype=np.dtype(item["dtype"])).reshape(
                item["shape"]).copy()
        return meta["header"], arrays
    except (ValueError, KeyError, TypeError) as exc:
        raise MemoryFileError(f"memory file {path}: unreadable header ({exc}).") from exc
