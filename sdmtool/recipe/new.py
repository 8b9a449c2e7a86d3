"""A recipe written to fit a dataset (`sdmtool recipe new --dataset DIR --out FILE.toml`).

Everything comes from the dataset: the protocol from its kind, the layout from its fields (the
image size; N joints, with or without a tool pose), the runs from its labels (the first is the
learning run, the others are test runs), and the name from its folder. The three modes of the
paper (bitwise = nbc, sum-code, arithmetic) with 1 and 5 copies, as in Table IV.

The radius: navigation reads with the paper's dynamic radius (20 % above the noise level measured
on each test run's first frames). A manipulation closed loop presents learnt addresses one after
the other, so its radius is measured on the learning run, per mode in that mode's metric: half
the median distance between consecutive addresses (a cue reaches its own locations but, on the
median step, not the next one's), with the copies at half the radius from their datum, within its
reach (the proportions of recipes/table4.toml: radius 10, spread 5).
"""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path

import numpy as np

from sdmtool import __version__
from sdmtool.dataset import Dataset, load_dataset
from sdmtool.errors import UsageError

MODES = (("bitwise", "nbc"), ("sum-code", "sum-code"), ("arithmetic", "arithmetic"))
QUERIES = 30  # distance statistics over 30 queries, as in the paper
CALIBRATION_FRAMES = 5


def recipe_for_dataset(dataset_dir: str | Path, recipe_path: str | Path) -> str:
    """The text of a commented recipe for the dataset at `dataset_dir`, to be saved at
    `recipe_path` (its dataset path is written relative to that file)."""
    dataset = load_dataset(dataset_dir)
    recipe_path = Path(recipe_path)
    name = _name(Path(dataset_dir))
    labels = [s.label for s in dataset.sequences]
    learn, tests = labels[0], labels[1:] or labels[:1]
    frames = {s.label: len(s) for s in dataset.sequences}
    test_frames = sum(frames[t] for t in tests)
    relative = os.path.relpath(Path(dataset_dir).resolve(), recipe_path.resolve().parent)
    head = [
        f"# A recipe for the {dataset.kind} dataset {dataset_dir}, written by `sdmtool recipe new` (sdmtool {__version__}).",
        f"# Learning run {_q(learn)} ({frames[learn]} frames); test run(s) "
        + ", ".join(f"{_q(t)} ({frames[t]})" for t in tests) + "."
        + (" The dataset has one run only: it is replayed as its own test run." if len(labels) == 1 else ""),
        "#",
        f"#   sdmtool run {recipe_path} --dry-run     # the cases and their sizes",
        f"#   sdmtool run {recipe_path}               # results/{name}/<case>.json",
        f"#   sdmtool report results/{name}           # reports/{name}/",
        "#",
        "# The dataset path is relative to this file.",
        f"name = {_q(name)}",
    ]
    runs = ["[dataset]", f"path = {_q(relative)}", f"learn = {_q(learn)}", f"test = [{', '.join(map(_q, tests))}]", ""]
    queries = min(QUERIES, test_frames)
    if dataset.kind == "navigation":
        body = _navigation(dataset, tests, frames, queries)
        description = "Navigation replay, the three modes with 1 and 5 copies, dynamic radius"
    else:
        body = _manipulation(dataset, queries)
        description = "Manipulation closed loop, the three modes with 1 and 5 copies, radius measured from the learning run"
    return "\n".join([*head, f"description = {_q(description)}", "", *runs, *body]).rstrip() + "\n"


def _navigation(dataset: Dataset, tests: list[str], frames: dict[str, int], queries: int) -> list[str]:
    height, width = dataset.outline().fields["image"][1]
    calibration = min(CALIBRATION_FRAMES, *(frames[t] for t in tests))
    return [
        f"# Grey frames of {width} x {height} pixels (width x height) address the memory.",
        "[layout]",
        'preset = "navigation"',
        f"image_size = [{width}, {height}]",
        "",
        "# nbc is the paper's bitwise mode (natural binary + Hamming); sum-code + Hamming; arithmetic.",
        "[sweep]",
        f'"encoding.name" = [{", ".join(_q(code) for _, code in MODES)}]',
        '"memory.copies" = [1, 5]',
        "",
        "# The paper's dynamic radius: 20 % above the noise level, measured after learning as the mean",
        f"# distance of each test run's first {calibration} frames to their closest hard location.",
        "[memory]",
        'radius = "dynamic"',
        "radius_factor = 1.2",
        f"calibration_frames = {calibration}",
        "seed = 1",
        "",
        "[protocol]",
        'name = "navigation-replay"',
        f"queries = {queries}                 # distance statistics over this many test frames (the paper: 30)",
        "seed = 1",
    ]


def _manipulation(dataset: Dataset, queries: int) -> list[str]:
    outline = dataset.outline()
    joints = list(outline.joint_names)
    pose = "with the tool pose (x, y, z, roll, pitch, yaw)" if outline.has_pose else "no tool pose (joints only)"
    lines = [
        f"# {len(joints)} joint(s) ({', '.join(joints)}) -> the item fields j1..j{len(joints)}, degrees, {pose};",
        "# the preset follows the dataset's joints and pose.",
        "[layout]",
        'preset = "manipulation"',
        "",
        "[sweep]",
        '"memory.copies" = [1, 5]',
        "",
        "[memory]",
        "seed = 1",
        "",
        "[protocol]",
        'name = "manipulation-closed-loop"',
        f"queries = {queries}                 # distance statistics over this many closed-loop predictions (the paper: 30)",
        "seed = 1",
        "",
        "# One variant per mode, each with its radius measured on the learning run in its own metric",
        "# (bits for bitwise and sum-code, degrees of L1 distance for arithmetic): half the median",
        "# distance between consecutive addresses; the copies at half the radius from their datum.",
    ]
    for mode, code in MODES:
        step = median_step(dataset, code)
        radius = _round_radius(step / 2, code)
        spread = _round_radius(radius / 2, code)
        lines += [
            "",
            "[[variant]]",
            f"name = {_q(mode)}",
            f"encoding = {{ name = {_q(code)} }}",
            f"memory = {{ radius = {radius:g}, spread = {spread:g} }}   # median step {step:g}",
        ]
    return lines


def median_step(dataset: Dataset, encoding: str) -> float:
    """The median distance between consecutive addresses of the learning run, in the metric of
    `encoding`'s memory as the run builds it (Hamming bits, or L1 over the numbers for arithmetic;
    the item over the learnt ranges at the paper's unit, `trajectory_ranges`)."""
    from sdmtool.encoding import make_codec, manipulation_layout
    from sdmtool.encoding.layout import trajectory_ranges
    from sdmtool.recipe.case_layout import run_records

    outline = dataset.outline()
    records = run_records(dataset.sequences[0], 0, dataset.kind)
    layout = trajectory_ranges(manipulation_layout(len(outline.joint_names), pose=outline.has_pose), records)
    codec = make_codec(layout, encoding)
    items = codec.encode(records)
    addresses = items[:, codec.address_selection]
    if len(addresses) < 2:
        return 0.0
    if codec.storage_kind == "numbers":
        steps = np.abs(np.diff(addresses.astype(np.float64), axis=0)).sum(axis=1)
    else:
        steps = (addresses[1:] != addresses[:-1]).sum(axis=1)
    return float(np.median(steps))


def _round_radius(value: float, encoding: str) -> float:
    """Whole bits for the binary modes (at least 1); units (0.18 deg) to 0.1 for arithmetic (at least 0.1)."""
    if encoding == "arithmetic":
        return max(0.1, math.floor(value * 10) / 10)
    return float(max(1, math.floor(value)))


def _name(folder: Path) -> str:
    """A recipe name (letters, digits, '-' and '_') from the dataset folder's name."""
    name = re.sub(r"[^A-Za-z0-9_-]+", "-", folder.resolve().name).strip("-")
    return name or "dataset"


def _q(text: str) -> str:
    """A TOML basic string (JSON's escapes are TOML's)."""
    return json.dumps(text, ensure_ascii=False)


def write_recipe(dataset_dir: str | Path, out: str | Path, *, force: bool = False) -> Path:
    """Write the recipe for `dataset_dir` to `out` (refused if it exists, unless `force`)."""
    from sdmtool.atomic import atomic_write_bytes

    out = Path(out)
    if out.suffix != ".toml":
        raise UsageError(f"--out {out}: expected a .toml file name")
    if out.exists() and not force:
        raise UsageError(f"--out {out}: exists already; use --force to replace it")
    atomic_write_bytes(out, recipe_for_dataset(dataset_dir, out).encode())
    return out
