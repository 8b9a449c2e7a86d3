"""A resolved case's item layout and codec, and the item fields a dataset's runs give: where the
recipe's layout settings meet the encoding API (below the recipe, the recipe check and the
experiments, which all use them)."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from functools import partial
from typing import TYPE_CHECKING

import numpy as np

from sdmtool.dataset.preprocess import patch_normalised_grey as patched_grey
from sdmtool.encoding.codec import Codec, make_codec
from sdmtool.encoding.layout import (
    ORIENTATION_FIELDS,
    POSITION_FIELDS,
    Layout,
    layout_from_spec,
    manipulation_layout,
    navigation_layout,
    trajectory_ranges,
    with_overrides,
)
from sdmtool.errors import DatasetError

if TYPE_CHECKING:  # only for the hints
    from sdmtool.dataset.model import DatasetOutline, Sequence
    from sdmtool.recipe.model import Case

POSE_FIELDS = (*POSITION_FIELDS, *ORIENTATION_FIELDS)
_PA10_JOINTS = 6  # the manipulation preset before its dataset is known (a recipe checked without it)


def build_layout(case: Case, learnt: Mapping[str, np.ndarray] | None = None) -> Layout:
    """The case's item layout. The manipulation preset follows the dataset's joints and pose, which the
    recipe check fills into `layout.joints` and `layout.pose`; given the learning run's records
    (`learnt`), its ranges are the learnt values' (`trajectory_ranges`: the paper's sum-code size);
    `layout.override` changes ranges and resolutions after that."""
    spec = case.layout
    assert spec is not None
    if spec.preset == "navigation":
        width, height = spec.image_size
        layout = navigation_layout(width=width, height=height)
    elif spec.preset == "manipulation":
        joints = len(spec.joints) if spec.joints is not None else _PA10_JOINTS
        layout = manipulation_layout(joints, pose=spec.pose is not False)
        if learnt is not None:
            layout = trajectory_ranges(layout, learnt)
    else:
        layout = layout_from_spec([f.model_dump() for f in spec.fields or []])
    if spec.override:
        aliases = dict(zip(spec.joints or (), joint_field_names(len(spec.joints or ())), strict=True))
        layout = with_overrides(layout, {key: o.model_dump() for key, o in spec.override.items()}, aliases)
    return layout


def build_codec(case: Case, learnt: Mapping[str, np.ndarray] | None = None) -> Codec:
    """The case's codec; `learnt`: the learning run's records, for the manipulation preset's ranges."""
    assert case.encoding is not None
    patch = case.layout.patch_normalise if case.layout is not None else 0
    transform = partial(patched_grey, patch=patch) if patch else None
    return make_codec(build_layout(case, learnt), case.encoding.name, image_transform=transform, **case.encoding.options)


def joint_field_names(n: int) -> list[str]:
    """The item fields of n joints: j1..jN (paper eq. 4), whatever the joints are called."""
    return [f"j{k}" for k in range(1, n + 1)]


def joint_fields(names: Iterable[str]) -> list[str]:
    """The joint fields (j1, j2, ...) among field names, in their order."""
    return [n for n in names if n[:1] == "j" and n[1:].isdigit() and n[1:2] != "0"]


def record_fields(outline: DatasetOutline) -> dict[str, tuple[str, tuple[int, ...]]]:
    """The fields `run_records` gives for a dataset, with dtype and shape per item (read from its outline)."""
    if outline.kind == "navigation":
        image = outline.fields.get("image", ("uint8", ()))[1]
        return {"image": ("uint8", image), "seq_id": ("uint32", ()), "i": ("uint32", ()), "timestamp": ("uint32", ()), "motion": ("uint8", ())}
    joints = outline.fields.get("joints", ("float64", (0,)))[1]
    names = [*joint_field_names(joints[0] if joints else 0), *(POSE_FIELDS if outline.has_pose else ())]
    return {**{n: ("float64", ()) for n in names}, "seq_id": ("int32", ()), "i": ("int32", ())}


# Recorded times go into the navigation item as 4-byte Unix seconds, as in the paper's eq. 3.
_NS_PER_S = 1_000_000_000


def run_records(sequence: Sequence, seq_id: int, kind: str) -> dict[str, np.ndarray]:
    """The layout's field values for every frame of one run (seq_id and i numbered here)."""
    f = sequence.fields
    n = len(f["log_time_ns"])
    index = np.arange(n)
    if kind == "navigation":
        return {
            "image": f["image"],
            "seq_id": np.full(n, seq_id, dtype=np.uint32),
            "i": index.astype(np.uint32),
            "timestamp": (f["stamp_ns"] // _NS_PER_S).astype(np.uint32),
            "motion": f["motion"].astype(np.uint8),
        }
    if kind == "manipulation":
        joints = f["joints"]
        records = {name: joints[:, k].astype(np.float64) for k, name in enumerate(joint_field_names(joints.shape[1]))}
        if "pose" in f:  # a joints-only dataset has none
            records.update({name: f["pose"][:, k].astype(np.float64) for k, name in enumerate(POSE_FIELDS)})
        records["seq_id"] = np.full(n, seq_id, dtype=np.int32)
        records["i"] = index.astype(np.int32)
        return records
    raise DatasetError(f"dataset kind {kind!r} has no item layout; expected navigation or manipulation")
