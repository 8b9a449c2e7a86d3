"""datasets/NAME/ = manifest.json + arrays.npz, written into a temporary folder and renamed.

Loading checks the schema version, that every array listed is there with its dtype and shape,
and the content hash, so a dataset is either whole and ours or refused with one clear line.
"""

from __future__ import annotations

import json
import os
import shutil
import zipfile
from pathlib import Path

import numpy as np

from sdmtool.atomic import signals_held
from sdmtool.dataset.model import (
    KINDS,
    UNITS,
    Dataset,
    Sequence,
    check_alike,
    check_fields,
    content_sha256,
)
from sdmtool.errors import DatasetError

SCHEMA = "sdmtool.dataset"
SCHEMA_VERSION = 1
MANIFEST = "manifest.json"
ARRAYS = "arrays.npz"


def _key(index: int, name: str) -> str:
    return f"s{index:03d}.{name}"


def check_output_free(out: Path, force: bool) -> None:
    """Refuse an output folder that exists (unless forced) or cannot be created; checked before any work."""
    if out.exists() and not force:
        raise DatasetError(f"{out}: output folder exists already; expected a new name, or pass --force to replace it")
    if out.exists() and not (out / MANIFEST).is_file():
        raise DatasetError(f"{out}: exists and is not a dataset folder (no {MANIFEST}); refusing to replace it")
    parent = next(p for p in Path(os.path.abspath(out)).parents if p.exists())
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        why = "is not a folder" if not parent.is_dir() else "is not writable"
        raise DatasetError(f"{out}: cannot write there ({parent} {why}); expected a path in a writable folder")


def _write_file(path: Path, write) -> None:  # noqa: ANN001 - write(file) fills the open file
    """Write a new file and flush it to disk, so a full disk says so before the folder swap."""
    with open(path, "xb") as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())


def save_dataset(dataset: Dataset, out: Path | str, *, force: bool = False) -> Path:
    """Write the dataset to `out`; returns the folder. Nothing is left behind if writing fails."""
    out = Path(out)
    check_output_free(out, force)
    manifest = dict(dataset.manifest)
    manifest.update(
        schema=SCHEMA,
        schema_version=SCHEMA_VERSION,
        kind=dataset.kind,
        content_sha256=dataset.sha256,
        units={k: v for k, v in UNITS.items() if any(k in s.fields for s in dataset.sequences)},
        fields=sorted({name for s in dataset.sequences for name in s.fields}),
    )
    if dataset.kind == "manipulation":  # the names of the joints columns, in order (j1..jN when nobody named them)
        manifest["joint_names"] = list(dataset.outline().joint_names)
    previous = {s.get("label"): s for s in manifest.get("sequences", [])}
    manifest["sequences"] = [
        {
            **previous.get(seq.label, {}),
            "label": seq.label,
            "frames": len(seq),
            "fields": {n: {"dtype": a.dtype.str, "shape": list(a.shape)} for n, a in seq.fields.items()},
        }
        for seq in dataset.sequences
    ]
    tmp = out.parent / f".{out.name}.tmp-{os.getpid()}"
    old = out.parent / f".{out.name}.old-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp.mkdir()
        arrays = {_key(k, n): a for k, s in enumerate(dataset.sequences) for n, a in s.fields.items()}
        _write_file(tmp / ARRAYS, lambda f: np.savez(f, **arrays))
        _write_file(tmp / MANIFEST, lambda f: f.write((json.dumps(manifest, indent=2, default=str) + "\n").encode()))
        with signals_held():  # the swap and the removal of the old copy are never cut short
            if out.exists():
                out.rename(old)
            tmp.rename(out)
            shutil.rmtree(old, ignore_errors=True)
    except BaseException as err:
        with signals_held():
            shutil.rmtree(tmp, ignore_errors=True)
            if old.exists() and not out.exists():
                old.rename(out)
        if isinstance(err, OSError):
            raise DatasetError(f"{out}: cannot write there ({err.strerror or err})") from None
        raise
    dataset.manifest, dataset.path = manifest, out
    return out


def read_manifest(path: Path | str) -> dict:
    """The manifest of a dataset folder, schema checked."""
    path = Path(path)
    file = path / MANIFEST
    if not file.is_file():
        raise DatasetError(f"{path}: not a dataset folder (no {MANIFEST}); expected the output of `sdmtool ingest`")
    try:
        manifest = json.loads(file.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise DatasetError(f"{file}: unreadable ({err}); expected JSON written by `sdmtool ingest`") from None
    if not isinstance(manifest, dict) or manifest.get("schema") != SCHEMA:
        raise DatasetError(f"{file}: field schema is not {SCHEMA!r}; expected a manifest written by `sdmtool ingest`")
    if manifest.get("schema_version") != SCHEMA_VERSION:
        raise DatasetError(
            f"{file}: field schema_version is {manifest.get('schema_version')!r}; expected {SCHEMA_VERSION} (re-ingest the recordings)"
        )
    if manifest.get("kind") not in KINDS:
        raise DatasetError(f"{file}: field kind is {manifest.get('kind')!r}; expected one of {', '.join(KINDS)}")
    _check_manifest_shape(file, manifest)
    return manifest


def _check_manifest_shape(file: Path, manifest: dict) -> None:
    """The fields that loading and `sdmtool info` read must have the types save_dataset writes."""
    sequences = manifest.get("sequences", [])
    if not isinstance(sequences, list):
        raise DatasetError(f"{file}: field sequences is {type(sequences).__name__}; expected a list of sequence entries")
    for k, entry in enumerate(sequences):
        where = f"{file}: field sequences[{k}]"
        if not isinstance(entry, dict):
            raise DatasetError(f"{where} is {type(entry).__name__}; expected an object with label and fields")
        if not isinstance(entry.get("label"), str):
            raise DatasetError(f"{where}.label is {entry.get('label')!r}; expected a string")
        fields = entry.get("fields", {})
        if not isinstance(fields, dict) or not all(isinstance(spec, dict) for spec in fields.values()):
            raise DatasetError(f"{where}.fields is not an object of name -> {{dtype, shape}}; expected what `sdmtool ingest` writes")
    names = manifest.get("joint_names")
    if names is not None and not (isinstance(names, list) and all(isinstance(n, str) and n for n in names)):
        raise DatasetError(f"{file}: field joint_names is {names!r}; expected a list of joint names")
    sources = manifest.get("sources", [])
    if not isinstance(sources, list):
        raise DatasetError(f"{file}: field sources is {type(sources).__name__}; expected a list of source entries")
    for k, src in enumerate(sources):
        if not isinstance(src, dict) or not {"path", "bytes", "sha256"} <= src.keys():
            raise DatasetError(f"{file}: field sources[{k}] lacks path, bytes or sha256; expected what `sdmtool ingest` writes")


def _check_array(file: Path, key: str, arr: np.ndarray, spec: dict) -> None:
    """An array must have a frame axis and the dtype and shape its manifest entry lists."""
    if arr.ndim == 0:
        raise DatasetError(f"{file}: array {key!r} is 0-dimensional; expected a leading frame axis")
    if "dtype" in spec and arr.dtype.str != spec["dtype"]:
        raise DatasetError(f"{file}: array {key!r} has dtype {arr.dtype.str}; the manifest lists {spec['dtype']!r}")
    if "shape" in spec and list(arr.shape) != spec["shape"]:
        raise DatasetError(f"{file}: array {key!r} has shape {list(arr.shape)}; the manifest lists {spec['shape']!r}")


def load_dataset(path: Path | str) -> Dataset:
    """Load and verify a dataset folder written by `save_dataset`."""
    path = Path(path)
    manifest = read_manifest(path)
    kind = manifest["kind"]
    try:
        with np.load(path / ARRAYS, allow_pickle=False) as npz:
            stored = {k: npz[k] for k in npz.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as err:
        raise DatasetError(f"{path / ARRAYS}: unreadable ({err}); expected the arrays written by `sdmtool ingest`") from None
    sequences = []
    for k, entry in enumerate(manifest.get("sequences", [])):
        fields = {}
        for name, spec in entry.get("fields", {}).items():
            if _key(k, name) not in stored:
                raise DatasetError(f"{path / ARRAYS}: array {_key(k, name)!r} is missing; expected every field in {MANIFEST}")
            _check_array(path / ARRAYS, _key(k, name), stored[_key(k, name)], spec)
            fields[name] = stored[_key(k, name)]
        if len({len(a) for a in fields.values()}) > 1:
            raise DatasetError(f"{path / ARRAYS}: fields of sequence {entry['label']!r} differ in length; expected one frame axis")
        seq = Sequence(entry["label"], fields)
        if problems := check_fields(kind, seq):
            raise DatasetError(f"{path}: {problems[0]}")
        sequences.append(seq)
    if problems := check_alike(kind, sequences):
        raise DatasetError(f"{path}: {problems[0]}")
    names = manifest.get("joint_names")
    if names is not None and sequences and "joints" in sequences[0].fields and len(names) != sequences[0].fields["joints"].shape[1]:
        raise DatasetError(
            f"{path / MANIFEST}: field joint_names lists {len(names)} joints; the arrays hold {sequences[0].fields['joints'].shape[1]}"
        )
    dataset = Dataset(kind, sequences, manifest, path)
    if (have := content_sha256(kind, sequences)) != manifest.get("content_sha256"):
        raise DatasetError(
            f"{path}: content hash {have[:12]}... does not match field content_sha256 "
            f"{str(manifest.get('content_sha256'))[:12]}... of {MANIFEST}; expected unmodified arrays (re-ingest)"
        )
    return dataset
