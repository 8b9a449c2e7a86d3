"""The dataset seam: `Dataset` (kind, sequences, manifest) and `Sequence` (label, fields).

Field names, shapes and dtypes are fixed by docs/ARCHITECTURE.md; the experiments code against them.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

KINDS = ("navigation", "manipulation")
MAX_JOINTS = 32  # joints per arm a manipulation dataset may hold (1 to 32)

# Fields every sequence of a kind must carry: name -> (dtype, shape after the frame axis, None
# for "any shape"; a None inside the shape is "any length" on that axis). Extra fields are allowed
# (e.g. `seq_id`, `i`); the optional ones below are checked when present.
REQUIRED_FIELDS: dict[str, dict[str, tuple[str, tuple[int | None, ...] | None]]] = {
    "navigation": {
        "image": ("uint8", None),
        "log_time_ns": ("int64", ()),
        "stamp_ns": ("int64", ()),
        "motion": ("uint8", ()),
    },
    "manipulation": {
        "joints": ("float64", (None,)),  # 1 to MAX_JOINTS columns, in the order of `joint_names`
        "log_time_ns": ("int64", ()),
        "stamp_ns": ("int64", ()),
    },
}
OPTIONAL_FIELDS: dict[str, dict[str, tuple[str, tuple[int | None, ...] | None]]] = {
    "navigation": {"pose": ("float64", (6,))},
    "manipulation": {"pose": ("float64", (6,))},  # the tool pose; absent in a joints-only dataset
}
# The fields an item is built from: every sequence of a dataset must have the same ones, alike in shape.
ITEM_FIELDS = {"navigation": ("image",), "manipulation": ("joints", "pose")}

UNITS = {
    "image": "grey level 0..255",
    "log_time_ns": "ns since the Unix epoch (recorder clock)",
    "stamp_ns": "ns since the Unix epoch (message header stamp; log time where the message has no header)",
    "motion": "ASCII code: F forward, L left, R right, B back, S stop, U unknown",
    "joints": "degrees",
    "pose": "x, y, z metres; roll, pitch, yaw degrees (ZYX, as ROS tf)",
    "seq_id": "index of the sequence in the dataset",
    "i": "index of the frame in its sequence",
}


@dataclass
class Sequence:
    """One run: a label and named arrays that share a leading frame axis."""

    label: str
    fields: dict[str, np.ndarray]

    def __len__(self) -> int:
        return len(next(iter(self.fields.values()))) if self.fields else 0


@dataclass
class Dataset:
    """Sequences of one kind, in input order (the first is the learning run by default)."""

    kind: str
    sequences: list[Sequence]
    manifest: dict = field(default_factory=dict)
    path: Path | None = None

    @property
    def sha256(self) -> str:
        """Stable hash of the content: kind, labels, field names, dtypes, shapes and bytes."""
        return content_sha256(self.kind, self.sequences)

    @property
    def n_frames(self) -> int:
        return sum(len(s) for s in self.sequences)

    def outline(self) -> DatasetOutline:
        """What the dataset holds, from its arrays (the first sequence stands for all: ingest makes them alike)."""
        first = self.sequences[0].fields if self.sequences else {}
        fields = {name: (a.dtype.name, tuple(int(n) for n in a.shape[1:])) for name, a in first.items()}
        return DatasetOutline(self.kind, tuple(s.label for s in self.sequences), fields,
                              _joint_names(self.manifest, fields), str(self.path) if self.path else None)


@dataclass(frozen=True)
class DatasetOutline:
    """What a dataset holds without its arrays: kind, run labels, fields (dtype and shape after the
    frame axis) and joint names. Made from a Dataset or from its manifest alone (cheap: the recipe
    checks read only manifests)."""

    kind: str
    labels: tuple[str, ...]
    fields: dict[str, tuple[str, tuple[int, ...]]]
    joint_names: tuple[str, ...]  # empty for navigation
    path: str | None = None

    @property
    def has_pose(self) -> bool:
        return "pose" in self.fields

    @classmethod
    def from_manifest(cls, manifest: dict, path: str | None = None) -> DatasetOutline:
        sequences = manifest.get("sequences") or [{}]
        fields = {
            name: (np.dtype(spec["dtype"]).name, tuple(int(n) for n in spec["shape"][1:]))
            for name, spec in sequences[0].get("fields", {}).items()
        }
        labels = tuple(s["label"] for s in manifest.get("sequences", []))
        return cls(manifest["kind"], labels, fields, _joint_names(manifest, fields), path)


def _joint_names(manifest: dict, fields: dict[str, tuple[str, tuple[int, ...]]]) -> tuple[str, ...]:
    """The joint names a manifest records (ingest writes them; older manifests per sequence), else j1..jN."""
    if "joints" not in fields:
        return ()
    n = fields["joints"][1][0] if fields["joints"][1] else 0
    names = manifest.get("joint_names")
    if names is None:
        names = next((s.get("joint_names") for s in manifest.get("sequences", []) if isinstance(s, dict) and s.get("joint_names")), None)
    if isinstance(names, list) and len(names) == n and all(isinstance(x, str) for x in names):
        return tuple(names)
    return default_joint_names(n)


def default_joint_names(n: int) -> tuple[str, ...]:
    """Names for joints nobody named: j1..jN, as the paper's eq. 4."""
    return tuple(f"j{k}" for k in range(1, n + 1))


def content_sha256(kind: str, sequences: list[Sequence]) -> str:
    """sha256 over the arrays in a fixed order, independent of how (or whether) they were saved."""
    digest = hashlib.sha256(kind.encode() + b"\0")
    for seq in sequences:
        digest.update(seq.label.encode() + b"\0")
        for name in sorted(seq.fields):
            arr = np.ascontiguousarray(seq.fields[name])
            digest.update(f"{name}|{arr.dtype.str}|{arr.shape}".encode() + b"\0")
            digest.update(arr.tobytes())
    return digest.hexdigest()


def check_fields(kind: str, seq: Sequence) -> list[str]:
    """Problems of a sequence against the seam (empty when it conforms)."""
    problems = []
    n = len(seq)
    wanted = {**REQUIRED_FIELDS[kind], **{k: v for k, v in OPTIONAL_FIELDS[kind].items() if k in seq.fields}}
    for name, (dtype, tail) in wanted.items():
        arr = seq.fields.get(name)
        if arr is None:
            problems.append(f"sequence {seq.label!r} lacks field {name!r}")
            continue
        if arr.dtype != np.dtype(dtype) or len(arr) != n or not _shape_fits(arr.shape[1:], tail):
            axes = "".join(f", {'N' if t is None else t}" for t in (tail or ()))
            problems.append(f"sequence {seq.label!r} field {name!r} is {arr.dtype}{arr.shape}; expected {dtype} (n{axes})")
    joints = seq.fields.get("joints")
    if kind == "manipulation" and not problems and not 1 <= joints.shape[1] <= MAX_JOINTS:
        problems.append(f"sequence {seq.label!r} field 'joints' has {joints.shape[1]} joints; expected 1 to {MAX_JOINTS}")
    return problems


def check_alike(kind: str, sequences: list[Sequence]) -> list[str]:
    """Problems of sequences whose item fields differ from the first's (one item layout serves them all)."""
    if not sequences:
        return []
    first = _seam_shapes(kind, sequences[0])
    return [
        f"sequence {seq.label!r} has fields {_show(shapes)}; expected those of {sequences[0].label!r}: {_show(first)}"
        for seq in sequences[1:]
        if (shapes := _seam_shapes(kind, seq)) != first
    ]


def _seam_shapes(kind: str, seq: Sequence) -> dict[str, tuple[int, ...]]:
    return {name: a.shape[1:] for name, a in seq.fields.items() if name in ITEM_FIELDS[kind]}


def _show(shapes: dict[str, tuple[int, ...]]) -> str:
    return ", ".join(f"{name}{list(shape)}" for name, shape in sorted(shapes.items()))


def _shape_fits(shape: tuple[int, ...], tail: tuple[int | None, ...] | None) -> bool:
    if tail is None:
        return True
    return len(shape) == len(tail) and all(t is None or s == t for s, t in zip(shape, tail, strict=True))
