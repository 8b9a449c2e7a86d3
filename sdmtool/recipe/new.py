"""A recipe written to fit a dataset (`sdmtool recipe new --dataset DIR --out FILE.toml`).

Everything comes from the dataset: the protocol from its kind, the layout from its fields (the
image size; N joints, with or without a tool pose), the runs from its labels (the first is the
learning run and the others are test runs, unless `--learn` / `--test` choose them; the recipe's
comments and the command's output say which is which), and the name from its folder. The three
modes of the paper (bitwise = nbc, sum-code, arithmetic) with 1 and 5 copies, as in Table IV.
`report.paper = false`: a user's route is not the paper's, so its report shows its own figures.

Navigation answers with the closest location's index (`protocol.predict = "closest"`), chosen for
the answer: measured on a simulated route with ground truth (recall@1 within 0.1 m / 30 deg), the
paper's summed read gave 0.358 / 0.591 / 0.724 (nbc / sum-code / arithmetic) against the closest
location's 0.97 / 0.99 / 0.99, and on third-party routes every read summing more than one location
localised worse than the closest one alone. The paper's dynamic radius stays (20 % above the noise
measured on each test run's first frames) but then only sets which locations are activated and
counted. Where the runs have a ground truth (a pose field, or a benchmark ingest's truth field)
the recipe scores against it (`[truth]`, poses within twice the learning run's median frame
spacing), beside the plain baselines and the memory's own sequence read; without one its comments
say how to add one. The frames are the dataset's (`layout.image_size` must be their size;
equalisation is done at ingest, no recipe key does it); the recipe measures how distinct the
learning run's views are by SAD (how often a frame's nearest other frame is its neighbour, and
how near the neighbour is against the rest), as stored, patch-normalised and (where the stored
frames are not equalised) equalised, chooses `layout.patch_normalise` by it where the recipe
model has that key, and says in its comments whether a new ingest would help. Where the runs have
poses, the truth decides instead: SAD nearest neighbour's recall@1 on up to 100 test frames, as
stored against patch-normalised (a test run under another light can need what the learning run's
views alone do not show).

A manipulation closed loop presents learnt addresses one after the other, so its radius is
measured on the learning run, per mode in that mode's metric: half the median distance between
consecutive addresses (a cue reaches its own locations but, on the median step, not the next
one's), with the copies at half the radius from their datum, rounded down so that they always lie
inside it (radius 1 bit: spread 0, the copies on their datum's address; a spread of 1 would put
them at the radius itself, where the next datum's cue reaches as far). Its read-out is chosen by
measuring, with the radius, where the caller gives a way to run a loop (`sdmtool recipe new`
does): each mode's closed loops are run from every test run's start with 1 and 5 copies, under
the paper's summed read at half, a third and a quarter of the step, then under the closest
location's, until one reaches the end from every start (`ARM_CHOICES`); the recipe's comments
give the counts.
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from sdmtool import __version__
from sdmtool.dataset import Dataset, load_dataset
from sdmtool.dataset.truth import truth_from_poses
from sdmtool.errors import UsageError

if TYPE_CHECKING:
    from sdmtool.recipe.model import Case

MODES = (("bitwise", "nbc"), ("sum-code", "sum-code"), ("arithmetic", "arithmetic"))
QUERIES = 30  # distance statistics over 30 queries, as in the paper
CALIBRATION_FRAMES = 5
BASELINES = ("sad", "patch-sad", "seqslam-10", "code-nn")
SEQUENCE_FRAMES = 10  # the memory's own sequence read, as measured (recall@1 0.994 to 1.0 at k = 10)
TRUTH_SPACINGS = 2.0  # truth.metres = this x the learning run's median spacing between frames
TRUTH_DEGREES = 30.0  # the heading tolerance the read-out was measured with
DISTINCT_QUERIES = 64  # learning frames sampled for the distinctness of the views
DISTINCT_WORK = 500_000_000  # pixel differences per measure at most, unless 16 frames need more
DISTINCT_MARGIN = 0.02  # a difference of the figures below this is no difference
PATCH = 8  # patch normalisation's patch side, SeqSLAM's (and the patch-SAD baseline's)
RECALL_QUERIES = 100  # test frames the truth-measured frame choice scores


@dataclass(frozen=True)
class NewRecipe:
    """The recipe's text, the runs it chose, and the lines the command prints about its choices."""

    text: str
    learn: str
    tests: tuple[str, ...]
    notes: tuple[str, ...]


@dataclass(frozen=True)
class Distinctness:
    """How distinct a run's views are by SAD: the share of sampled frames whose nearest other frame
    is an adjacent one, and the median ratio of the adjacent frame's distance to the median distance
    to every other frame (lower: neighbours alike, far views apart)."""

    frames: int
    adjacent_nearest: float
    adjacent_ratio: float

    def better_than(self, other: Distinctness) -> bool:
        """More often the neighbour is the nearest view, or as often and relatively nearer."""
        if abs(self.adjacent_nearest - other.adjacent_nearest) > DISTINCT_MARGIN:
            return self.adjacent_nearest > other.adjacent_nearest
        return self.adjacent_ratio < other.adjacent_ratio - DISTINCT_MARGIN

    def describe(self) -> str:
        return f"nearest is adjacent for {100 * self.adjacent_nearest:.0f} %, adjacent / median SAD {self.adjacent_ratio:.2f}"


def recipe_for_dataset(dataset_dir: str | Path, recipe_path: str | Path, *, learn: str | None = None,
                       tests: list[str] | tuple[str, ...] | None = None) -> str:
    """The text of a commented recipe for the dataset at `dataset_dir`, to be saved at
    `recipe_path` (its dataset path is written relative to that file)."""
    return new_recipe(dataset_dir, recipe_path, learn=learn, tests=tests).text


# A closed loop run for recipe new's measurements: (loops that reached the end, loops) of a case.
LoopRunner = Callable[["Case", Dataset], tuple[int, int]]


def new_recipe(dataset_dir: str | Path, recipe_path: str | Path, *, learn: str | None = None,
               tests: list[str] | tuple[str, ...] | None = None, loops: LoopRunner | None = None) -> NewRecipe:
    """The recipe for `dataset_dir` with its learning run `learn` and test runs `tests` (labels;
    None: the first run learns, every other run is a test run). `loops` runs a manipulation case's
    closed loops (the experiments layer's, passed in by the caller): with it, each arm mode's
    read-out is chosen by how many loops reach the end; without it, the summed read is written."""
    dataset = load_dataset(dataset_dir)
    recipe_path = Path(recipe_path)
    name = _name(Path(dataset_dir))
    learn, tests, run_lines = choose_runs(dataset, learn, tests)
    frames = {s.label: len(s) for s in dataset.sequences}
    test_frames = sum(frames[t] for t in tests)
    relative = os.path.relpath(Path(dataset_dir).resolve(), recipe_path.resolve().parent)
    head = [
        f"# A recipe for the {dataset.kind} dataset {dataset_dir}, written by `sdmtool recipe new` (sdmtool {__version__}).",
        *(f"# {line}" for line in run_lines),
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
        body, notes = _navigation(dataset, learn, tests, frames, queries)
        description = "Navigation replay, the three modes with 1 and 5 copies, answered by the closest location"
    else:
        steps = arm_steps(dataset, learn)
        body, notes = _manipulation(dataset, learn, queries, steps), []
        description = "Manipulation closed loop, the three modes with 1 and 5 copies, radius measured from the learning run"

    def recipe_text(body: list[str]) -> str:
        return "\n".join([*head, f"description = {_q(description)}", "", *runs, *body]).rstrip() + "\n"

    text = recipe_text(body)
    if dataset.kind == "manipulation" and loops is not None:
        # The rule's recipe gives the cases to measure; the recipe is then written with the choices.
        choices, chosen = _measure_arm(text, recipe_path, dataset, steps, loops)
        text = recipe_text(_manipulation(dataset, learn, queries, steps, choices))
        notes = [chosen]
    return NewRecipe(text, learn, tuple(tests), (*run_lines, *notes))


def choose_runs(dataset: Dataset, learn: str | None, tests: list[str] | tuple[str, ...] | None) -> tuple[str, list[str], list[str]]:
    """The learning run, the test runs and the lines that say which is which (for the recipe's
    comments and the terminal). A label the dataset does not have is a UsageError naming the
    labels it has."""
    labels = [s.label for s in dataset.sequences]
    frames = {s.label: len(s) for s in dataset.sequences}
    have = ", ".join(map(_q, labels))
    for option, label in [("--learn", learn)] * (learn is not None) + [("--test", t) for t in tests or ()]:
        if label not in labels:
            raise UsageError(f"{option} {_q(label)}: the dataset has no run of that label; its runs are {have}")
    twice = sorted({t for t in tests or () if list(tests or ()).count(t) > 1})
    if twice:
        raise UsageError(f"--test {', '.join(map(_q, twice))}: named more than once; expected each test run once")
    chosen = learn or labels[0]
    if tests:
        picked = list(tests)
    else:
        picked = [label for label in labels if label != chosen] or [chosen]
    how = "chosen with --learn" if learn else "the dataset's first run; choose another with --learn LABEL"
    lines = [f"Learning run {_q(chosen)} ({frames[chosen]} frames): {how}."]
    listed = ", ".join(f"{_q(t)} ({frames[t]} frames)" for t in picked)
    if tests:
        lines.append(f"Test run(s) {listed}: chosen with --test.")
    elif picked == [chosen]:
        lines.append(f"Test run {listed}: the dataset has one run only, so it is replayed as its own test run.")
    elif len(picked) == 1:
        lines.append(f"Test run {listed}: the dataset's other run.")
    else:
        lines.append(f"Test runs {listed}: every run but the learning run is a test run ({len(picked)} here);"
                     " to replay only some, name them with --test LABEL, once per run.")
    if chosen in picked and picked != [chosen]:
        lines.append(f"The learning run {_q(chosen)} is also replayed as a test run (its own frames: a check, not a place-recognition test).")
    return chosen, picked, lines


def _navigation(dataset: Dataset, learn: str, tests: list[str], frames: dict[str, int], queries: int) -> tuple[list[str], list[str]]:
    height, width = dataset.outline().fields["image"][1]
    calibration = min(CALIBRATION_FRAMES, *(frames[t] for t in tests))
    truth_lines, truth_keys, truth_note = _truth(dataset, learn, tests)
    tolerance = _pose_tolerance(truth_keys)
    frame_lines, frame_keys, frame_note = _frame_comments(dataset, learn, width, height, tests, tolerance)
    scored = bool(truth_keys)
    sequence = max(1, min(SEQUENCE_FRAMES, *(frames[t] for t in tests)))
    protocol = [
        "[protocol]",
        'name = "navigation-replay"',
        "# The answer is the learnt index of the closest hard location, chosen for the answer: on a",
        "# simulated route with ground truth (recall@1 within 0.1 m / 30 deg) the paper's summed read",
        "# gave 0.358 (bitwise), 0.591 (sum-code), 0.724 (arithmetic), the closest location alone 0.97,",
        "# 0.99, 0.99; on third-party routes every read summing more than one location localised worse",
        "# than the closest location. The paper's summed read is predict = \"read\".",
        'predict = "closest"',
        f"queries = {queries}                 # distance statistics over this many test frames (the paper: 30)",
        "seed = 1",
    ]
    if scored:
        protocol += [
            "# Beside the memory, on the same frames and the same truth: nearest neighbour by SAD, by",
            "# patch-normalised SAD, SeqSLAM (ds = 10) and exact nearest neighbour on the memory's codes;",
            f"# and the memory's own sequence read over the last {sequence} frames (measured: recall@1 0.994 to 1.0",
            "# at 10 frames on the simulated route).",
            f"baselines = [{', '.join(map(_q, BASELINES))}]",
            f"sequence = [{sequence}]",
            *_velocity_lines(dataset, learn, tests),
        ]
    body = [
        *frame_lines,
        "[layout]",
        'preset = "navigation"',
        f"image_size = [{width}, {height}]",
        *frame_keys,
        "",
        "# nbc is the paper's bitwise mode (natural binary + Hamming); sum-code + Hamming; arithmetic.",
        "[sweep]",
        f'"encoding.name" = [{", ".join(_q(code) for _, code in MODES)}]',
        '"memory.copies" = [1, 5]',
        "",
        "# The paper's dynamic radius: 20 % above the noise level, measured after learning as the mean",
        f"# distance of each test run's first {calibration} frames to their closest hard location. With",
        "# predict = \"closest\" it only sets which locations a read activates and counts (the activation",
        "# figures and the fallbacks), never the answer.",
        "[memory]",
        'radius = "dynamic"',
        "radius_factor = 1.2",
        f"calibration_frames = {calibration}",
        "seed = 1",
        "",
        *protocol,
        "",
        *truth_lines,
        *truth_keys,
        "",
        *_report_lines(),
    ]
    read = 'Read-out: protocol.predict = "closest" (the closest location\'s index; the paper\'s summed read is "read").'
    return body, [read, truth_note, frame_note]


def _report_lines() -> list[str]:
    return [
        "# A route of your own is not the paper's: its report shows its own figures, no Table IV comparison.",
        "[report]",
        "paper = false",
    ]


def _truth(dataset: Dataset, learn: str, tests: list[str]) -> tuple[list[str], list[str], str]:
    """The [truth] table's comment, its lines (empty without a truth) and the terminal line."""
    runs = {s.label: s for s in dataset.sequences}
    references = {e.get("label"): (e.get("truth") or {}).get("reference")
                  for e in dataset.manifest.get("sequences", []) if isinstance(e, dict)}
    if all("truth" in runs[t].fields and references.get(t) in (learn, None) for t in tests):
        comment = [
            f"# Ground truth: the test run's own truth field (a benchmark ingest), learnt indices of {_q(learn)}.",
            "# Recall@1/5/10, the precision-recall curve and its AUC for every read and baseline.",
        ]
        return comment, ["[truth]", 'source = "dataset"'], f"Truth: the test run's truth field (benchmark ingest); scored beside the baselines {', '.join(BASELINES)}."
    spacing = _median_spacing(runs[learn]) if all("pose" in runs[r].fields for r in (learn, *tests)) else None
    if spacing:
        metres = _ceil_significant(TRUTH_SPACINGS * spacing)
        turn = _median_turn(runs[learn])
        degrees = min(180.0, max(TRUTH_DEGREES, _ceil_significant(TRUTH_SPACINGS * turn))) if turn else TRUTH_DEGREES
        comment = [
            "# Ground truth from the runs' poses: a test frame's true places are the learnt frames within",
            f"# {metres:g} m and {degrees:g} deg of its pose. {metres:g} m = {TRUTH_SPACINGS:g} x the learning run's median spacing",
            f"# between frames ({spacing:.3g} m, rounded up): the learnt views within about two frames of it.",
            f"# {degrees:g} deg: the tolerance the read-out was measured with ({TRUTH_SPACINGS:g} x the median turn per frame if larger).",
            "# Recall@1/5/10, the precision-recall curve and its AUC for every read and baseline.",
        ]
        keys = ["[truth]", 'source = "poses"', f"metres = {metres:g}", f"degrees = {degrees:g}"]
        note = (f"Truth: poses, within {metres:g} m ({TRUTH_SPACINGS:g} x the learning run's median spacing {spacing:.3g} m) and "
                f"{degrees:g} deg; scored beside the baselines {', '.join(BASELINES)} and the sequence read.")
        return comment, keys, note
    labels_first = dataset.sequences[0].label  # a truth field without a note indexes the first run
    if all("pose" in runs[r].fields for r in (learn, *tests)):
        why = "the learning run's poses do not move"
    elif holders := [s.label for s in dataset.sequences if "truth" in s.fields]:
        indexed = sorted({references.get(h) or labels_first for h in holders})
        why = (f"the truth field of run(s) {', '.join(map(_q, holders))} indexes run {', '.join(map(_q, indexed))}; "
               f"to score it, choose --learn {indexed[0]} --test {holders[0]}")
    else:
        why = "the runs have no pose field and no truth field"
    comment = [
        f"# No ground truth: {why}.",
        "# Recall cannot be scored, and the figures (distances, step backs) say how the memory behaves,",
        "# not whether it knows where it is: a constant answer has no step backs. To score it, add a",
        "# [truth] table and the baselines; e.g. when both traversals were recorded at the same places,",
        "# frame for frame (test frame i = learnt frame i):",
        "#   [truth]",
        '#   source = "alignment"',
        "#   frames = 2                # a match within 2 learnt frames counts as right",
        f"#   and under [protocol]: baselines = [{', '.join(map(_q, BASELINES))}], sequence = [{SEQUENCE_FRAMES}]",
        '# or source = "file" with a ground-truth file, or ingest again with a pose topic (--pose-topic)',
        "# and write the recipe again (docs/recipes.md, [truth]).",
    ]
    return comment, [], f'Truth: none ({why}): recall cannot be scored; the recipe\'s comments say how to add a [truth] (e.g. source = "alignment").'


def _pose_tolerance(truth_keys: list[str]) -> tuple[float, float] | None:
    """(metres, degrees) of a poses [truth] the recipe writes; None for any other truth or none."""
    if 'source = "poses"' not in truth_keys:
        return None
    values = dict(line.split(" = ") for line in truth_keys if line.startswith(("metres", "degrees")))
    return float(values["metres"]), float(values["degrees"])


def nearest_neighbour_recalls(dataset: Dataset, learn: str, tests: list[str], tolerance: tuple[float, float],
                              transforms: Sequence[Callable[[np.ndarray], np.ndarray] | None],
                              queries: int = RECALL_QUERIES) -> tuple[list[float], int]:
    """recall@1 of SAD nearest neighbour under each of `transforms` (a map of (n, H, W) frames
    before matching; None: as stored), on the same up to `queries` test frames spread over the
    test runs, right when the learnt frame found lies within `tolerance` (metres, degrees) of the
    test frame's pose: the SAD and patch-SAD baselines' own figure, on a sample; and the frames
    scored. Only frames with a true place count (a run of another route has none), as in the scoring."""
    runs = {s.label: s for s in dataset.sequences}
    learnt = runs[learn]
    ref_pose = np.asarray(learnt.fields["pose"], dtype=np.float64)
    pooled = []  # (run, frame, its true places)
    for t in tests:
        pose = np.asarray(runs[t].fields["pose"], dtype=np.float64)
        truth = truth_from_poses(pose[:, :2], pose[:, 5], ref_pose[:, :2], ref_pose[:, 5],
                                 metres=tolerance[0], degrees=tolerance[1])
        pooled += [(t, k, places) for k, places in enumerate(truth) if len(places)]
    if not pooled:
        return [0.0] * len(transforms), 0
    picked = [pooled[i] for i in np.unique(np.linspace(0, len(pooled) - 1, min(queries, len(pooled))).round().astype(int))]
    recalls = []
    for transform in transforms:
        ref = np.ascontiguousarray(learnt.fields["image"])
        ref = (transform(ref) if transform else ref).reshape(len(ref), -1).astype(np.int32)
        hits = 0
        for t, k, places in picked:
            frame = runs[t].fields["image"][k : k + 1]
            cue = (transform(frame) if transform else frame).reshape(1, -1).astype(np.int32)
            hits += int(np.abs(ref - cue).sum(axis=1).argmin()) in places
        recalls.append(hits / len(picked))
    return recalls, len(picked)


def speed_ratios(dataset: Dataset, learn: str, tests: list[str]) -> dict[str, float]:
    """Each test run's median frame spacing over the learning run's (from the poses): learnt
    frames per test frame, the speed the sequence methods must follow. Runs without moving poses
    are left out."""
    runs = {s.label: s for s in dataset.sequences}
    if "pose" not in runs[learn].fields or not (base := _median_spacing(runs[learn])):
        return {}
    out = {}
    for t in tests:
        if "pose" in runs[t].fields and (spacing := _median_spacing(runs[t])):
            out[t] = spacing / base
    return out


def sequence_velocity_range(ratios: list[float]) -> tuple[float, float]:
    """SeqSLAM's [0.8, 1.2] learnt frames per test frame, widened (to 0.1, outward) until it
    reaches at least MARGIN beyond the slowest and the fastest measured ratio, so that a test run
    driven at another speed is followed by the sequence read and by SeqSLAM alike."""
    margin = 0.15  # the hypotheses either side of the run's speed: its speed changes along the run
    slowest = min([0.8, *(np.floor((r - margin) * 10 + 1e-6) / 10 for r in ratios)])
    fastest = max([1.2, *(np.ceil((r + margin) * 10 - 1e-6) / 10 for r in ratios)])
    return round(max(0.1, float(slowest)), 1), round(min(5.0, float(fastest)), 1)


def _velocity_lines(dataset: Dataset, learn: str, tests: list[str]) -> list[str]:
    ratios = speed_ratios(dataset, learn, tests)
    slowest, fastest = sequence_velocity_range(list(ratios.values()))
    if (slowest, fastest) == (0.8, 1.2):
        return []
    measured = ", ".join(f"{t} {r:.2f}" for t, r in ratios.items())
    return [f"# The test runs' speed against the learning run's (median frame spacing from the poses): {measured};",
            "# the sequence methods try learnt frames per test frame from at least 0.15 below to 0.15 above it.",
            f"velocities = [{slowest:g}, {fastest:g}]"]


def _median_spacing(run) -> float | None:
    """The median distance (m, x and y) between consecutive frames that moved; None if none did."""
    xy = np.asarray(run.fields["pose"], dtype=np.float64)[:, :2]
    steps = np.hypot(*np.diff(xy, axis=0).T) if len(xy) > 1 else np.empty(0)
    steps = steps[np.isfinite(steps) & (steps > 0)]
    return float(np.median(steps)) if len(steps) else None


def _median_turn(run) -> float:
    """The median heading change (degrees) between consecutive frames, wrapped to [0, 180]."""
    yaw = np.asarray(run.fields["pose"], dtype=np.float64)[:, 5]
    turns = np.abs((np.diff(yaw) + 180.0) % 360.0 - 180.0)
    turns = turns[np.isfinite(turns)]
    return float(np.median(turns)) if len(turns) else 0.0


def _ceil_significant(value: float, digits: int = 2) -> float:
    """`value` rounded up to `digits` significant digits (0.0914 -> 0.092)."""
    exponent = math.floor(math.log10(value)) - (digits - 1)
    return round(math.ceil(value / 10.0**exponent - 1e-9) * 10.0**exponent, max(0, -exponent))


def _frame_comments(dataset: Dataset, learn: str, width: int, height: int, tests: list[str] | None = None,
                    tolerance: tuple[float, float] | None = None) -> tuple[list[str], list[str], str]:
    """What ingest did to the frames and how distinct the learning run's views are: as stored,
    patch-normalised (where the recipe model has `layout.patch_normalise`, the one preprocessing
    the recipe can choose) and equalised (where the stored frames are not equalised already); the
    comments, the layout keys chosen, and the terminal line. Size and equalisation are fixed at
    ingest (layout.image_size must be the dataset's; no recipe key equalises): a better choice
    there is a new ingest, said with its option."""
    from sdmtool.dataset import preprocess
    from sdmtool.recipe.model import LayoutSpec

    run = next(s for s in dataset.sequences if s.label == learn)
    index = [s.label for s in dataset.sequences].index(learn)
    entries = dataset.manifest.get("sequences", [])
    facts = (entries[index].get("frame_preprocessing") if index < len(entries) and isinstance(entries[index], dict) else None) or {}
    equalised = (dataset.manifest.get("preprocessing") or {}).get("equalise", facts.get("equalised"))
    lines = [f"# Grey frames of {width} x {height} pixels (width x height) address the memory, as the dataset holds them."]
    if facts.get("from"):
        w0, h0 = facts["from"]
        lines.append(f"# Ingest made them from the camera's {w0}x{h0} ({facts.get('from_aspect')}) frames: aspect {facts.get('aspect')}.")
        if facts.get("aspect") == "changed":
            lines.append(f"# To keep the camera's aspect, ingest again with --size {width}x{max(1, round(width * h0 / w0))}.")
    images = np.ascontiguousarray(run.fields["image"])
    stored = view_distinctness(images)
    if stored is None:
        lines.append("# Too few learning frames (under 3) to measure how distinct the views are.")
        return lines, [], "Frames: as stored (too few learning frames to measure how distinct the views are)."
    lines += [f"# How distinct the learning run's views are by SAD, over {stored.frames} of its frames: the share whose",
              "# nearest other frame is an adjacent one (higher is better), and the median ratio of the adjacent",
              "# frame's distance to the median distance (lower is better):",
              f"#   as stored: {stored.describe()};"]
    said = [f"as stored: {stored.describe()}"]
    keys: list[str] = []
    patched = None
    # The model's key, where there is one: a recipe of this version then validates either way.
    if "patch_normalise" in LayoutSpec.model_fields and hasattr(preprocess, "patch_normalised_grey"):
        patched = view_distinctness(preprocess.patch_normalised_grey(images, patch=PATCH))
        assert patched is not None
        lines.append(f"#   patch-normalised ({PATCH}x{PATCH} patches, layout.patch_normalise = {PATCH}): {patched.describe()};")
        said.append(f"patch-normalised: {patched.describe()}")
    chosen = patched is not None and patched.better_than(stored)
    measured = ""
    if patched is not None and tolerance is not None and tests:
        # Ground truth decides where there is one: a test run under another light may need
        # patch normalisation that the learning run's views alone do not show.
        (plain, normed), n = nearest_neighbour_recalls(
            dataset, learn, tests, tolerance, [None, lambda f: preprocess.patch_normalised_grey(f, patch=PATCH)])
        if n:  # no test frame with a true place: the views' distinctness decides
            chosen = normed > plain + DISTINCT_MARGIN
            measured = (f"measured on {n} test frames against the poses: SAD nearest neighbour recall@1 {plain:.2f} as stored, "
                        f"{normed:.2f} patch-normalised")
            lines.append(f"# By ground truth, which decides here: {measured}.")
            said.append(measured)
    if equalised:
        lines += ["#   equalised: the frames were equalised at ingest; unequalised ones are not in the dataset",
                  "#   (to compare, ingest again with --no-equalise and write the recipe again: it measures both)."]
        equalise = "the frames are equalised at ingest"
    else:
        flat = view_distinctness(preprocess.equalise_frames(images))
        assert flat is not None
        lines.append(f"#   equalised per frame (cv2.equalizeHist): {flat.describe()}.")
        said.append(f"equalised: {flat.describe()}")
        state = "the frames are not equalised" if equalised is False else "the manifest does not say whether the frames are equalised"
        if chosen:
            equalise = f"{state} (patch normalisation takes out the light's level and contrast already)"
        elif flat.better_than(stored):
            equalise = f"{state}, and equalised views are more distinct: ingest again without --no-equalise"
        else:
            equalise = f"{state}, and equalising would not make the views more distinct"
    if patched is not None:
        if measured:
            verdict = "more often right by the truth" if chosen else "not more often right by the truth"
        else:
            verdict = "more distinct than as stored" if chosen else "not more distinct than as stored"
        lines.append(f"# Choice: patch_normalise = {PATCH if chosen else 0} (patch-normalised views {verdict}); {equalise}.")
        keys = [f"patch_normalise = {PATCH if chosen else 0}"]
        what = f"layout.patch_normalise = {PATCH if chosen else 0}"
    else:
        lines.append(f"# Choice: the frames as stored; {equalise}.")
        what = "as stored"
    return lines, keys, f"Frames: {width}x{height}, {what} ({'; '.join(said)}); {equalise}."


def view_distinctness(images: np.ndarray, queries: int = DISTINCT_QUERIES) -> Distinctness | None:
    """How distinct a run's views are (Distinctness), by the sum of absolute grey differences from
    up to `queries` frames spread over the run to every other frame; None under 3 frames."""
    n = len(images)
    if n < 3:
        return None
    flat = np.ascontiguousarray(images, dtype=np.uint8).reshape(n, -1)
    # A long run samples fewer frames (at least 16): about a second of work on 2 cores, not minutes.
    queries = max(min(16, queries), min(queries, DISTINCT_WORK // (n * flat.shape[1])))
    picks = np.unique(np.linspace(0, n - 1, min(n, queries)).round().astype(np.int64))
    block = max(1, 8_000_000 // max(1, flat.shape[1]))  # uint8 blocks of about 8 MB
    adjacent_nearest, ratios = 0, []
    for i in picks:
        cue = flat[i]
        # |a - b| in uint8 as max - min: no widening copy (4x faster than int16 here)
        d = np.concatenate([(np.maximum(flat[k:k + block], cue) - np.minimum(flat[k:k + block], cue)).sum(axis=1, dtype=np.uint32)
                            for k in range(0, n, block)])
        others = np.delete(d, i)
        neighbour = min(int(d[j]) for j in (i - 1, i + 1) if 0 <= j < n)
        adjacent_nearest += neighbour <= others.min()  # a tie with a far frame counts for the neighbour
        median = float(np.median(others))
        ratios.append(neighbour / median if median > 0 else 1.0)
    return Distinctness(len(picks), float(adjacent_nearest / len(picks)), float(np.median(ratios)))


# What recipe new chose for an arm mode: the radius as a share of the median step, the read-out,
# and what it measured on the way there ((share, read-out) -> (loops reaching the end, loops)).
ArmChoice = tuple[float, str, dict[tuple[float, str], tuple[int, int]]]


def arm_steps(dataset: Dataset, learn: str) -> dict[str, float]:
    """Each mode's median step between consecutive addresses of the learning run (`median_step`)."""
    index = [s.label for s in dataset.sequences].index(learn)
    return {code: median_step(dataset, code, index) for _, code in MODES}


def _manipulation(dataset: Dataset, learn: str, queries: int, steps: dict[str, float],
                  choices: dict[str, ArmChoice] | None = None) -> list[str]:
    """The manipulation recipe's body: each mode's radius half its median step (`steps`), the
    summed read; or, with `choices` (measured, `_measure_arm`), the chosen share and read-out with
    the counts that chose them."""
    measured = choices is not None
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
        *_report_lines(),
        "",
        "# One variant per mode, each with its radius measured on the learning run in its own metric",
        "# (bits for bitwise and sum-code, degrees of L1 distance for arithmetic): half the median",
        "# distance between consecutive addresses" + (", or a third or a quarter of it where closed" if measured else ";"),
        *(["# loops from the test runs' starts reach the end more often so (each variant says how often);"]
          if measured else []),
        "# the copies at half the radius from their datum, rounded down, so always inside the radius,",
        "# never at it.",
    ]
    for mode, code in MODES:
        step = steps[code]
        share, predict, counts = (choices or {}).get(mode, (0.5, "read", {}))
        radius = _round_radius(step * share, code)
        spread = _round_spread(radius, code)
        lines += ["", "[[variant]]", f"name = {_q(mode)}", f"encoding = {{ name = {_q(code)} }}"]
        if counts:
            tried = "; ".join(f"radius {_SHARE_NAMES[sh]} the step ({_round_radius(step * sh, code):g}), "
                              f"{_READ_OUT_NAMES[pr]}: {d} of {n}" for (sh, pr), (d, n) in counts.items())
            lines += ["# Measured by closed loops from every test run's start, 1 and 5 copies, loops reaching the end:",
                      f"# {tried}."]
        if spread == 0:
            unit = "unit" if code == "arithmetic" else "bit"
            lines.append(f"# Radius {radius:g} {unit}: half of it rounds down to spread 0, the copies on their datum's address"
                         " (a spread of 1 would put them at the radius itself).")
        if code != "arithmetic" and step < 2:
            lines.append(f"# The median step ({step:g} bits) is under 2: radius 1 reaches the next datum's address too, so reads"
                         " may blend neighbours and the loop stall; radius = 0 (exact matches; the start falls back to the"
                         " nearest location) avoids that.")
        share_note = f", radius {_SHARE_NAMES[share]} of it" if measured else ""
        lines.append(f"memory = {{ radius = {radius:g}, spread = {spread:g} }}   # median step {step:g}{share_note}")
        if predict == "closest":
            lines.append('protocol = { predict = "closest" }')
    return lines


# The arm's (radius as a share of the median step, read-out) tried by recipe new, in the order of
# preference: the measured rule (half the step) with the paper's summed read first; a smaller
# radius before the closest location's read-out. Measured on the 7-joint Panda's noisy run: half
# the step stalls sum-code and arithmetic (1 of 3 loops) under the summed read, a quarter or a
# third reaches the end from every start in every mode.
ARM_CHOICES = ((0.5, "read"), (1 / 3, "read"), (0.25, "read"), (0.5, "closest"), (1 / 3, "closest"), (0.25, "closest"))
_SHARE_NAMES = {0.5: "half", 1 / 3: "a third", 0.25: "a quarter"}
_READ_OUT_NAMES = {"read": "summed read", "closest": "closest location"}


def choose_arm_setting(counts: dict[tuple[float, str], tuple[int, int]]) -> tuple[float, str]:
    """The first of ARM_CHOICES (that was measured) whose loops reach the end most often;
    `counts`: (share, read-out) -> (loops that reached the end, loops)."""
    tried = [c for c in ARM_CHOICES if c in counts]
    best = max(counts[c][0] for c in tried)
    return next(c for c in tried if counts[c][0] == best)


def _measure_arm(text: str, recipe_path: Path, dataset: Dataset, steps: dict[str, float],
                 loops: LoopRunner) -> tuple[dict[str, ArmChoice], str]:
    """Each mode's radius and read-out, tried in ARM_CHOICES' order on the cases of the rule's
    recipe `text` until one reaches the end from every start with 1 and 5 copies; and the line
    the command prints about them."""
    import tomllib

    from sdmtool.recipe.load import recipe_from_dict

    cases = recipe_from_dict(tomllib.loads(text), path=recipe_path).cases
    choices: dict[str, ArmChoice] = {}
    said = []
    for mode, code in MODES:
        counts: dict[tuple[float, str], tuple[int, int]] = {}
        for share, predict in ARM_CHOICES:
            radius = _round_radius(steps[code] * share, code)
            reached, total = 0, 0
            for case in (c for c in cases if c.name.startswith(f"{mode}_")):
                memory = case.memory.model_copy(update={"radius": radius, "spread": _round_spread(radius, code)})
                protocol = case.protocol.model_copy(update={"predict": predict})
                done, n = loops(case.model_copy(update={"memory": memory, "protocol": protocol}), dataset)
                reached, total = reached + done, total + n
            counts[(share, predict)] = (reached, total)
            if reached == total:
                break
        share, predict = choose_arm_setting(counts)
        choices[mode] = (share, predict, counts)
        reached, total = counts[(share, predict)]
        said.append(f"{mode} radius {_round_radius(steps[code] * share, code):g}, {_READ_OUT_NAMES[predict]} "
                    f"({reached} of {total} loops reach the end)")
    return choices, "Arm radius and read-out per mode, measured by closed loops from the test runs' starts: " + "; ".join(said) + "."


def median_step(dataset: Dataset, encoding: str, learn: int = 0) -> float:
    """The median distance between consecutive addresses of the learning run (`learn`, an index),
    in the metric of `encoding`'s memory as the run builds it (Hamming bits, or L1 over the numbers
    for arithmetic; the item over the learnt ranges at the paper's unit, `trajectory_ranges`)."""
    from sdmtool.encoding import make_codec, manipulation_layout
    from sdmtool.encoding.layout import trajectory_ranges
    from sdmtool.recipe.case_layout import run_records

    outline = dataset.outline()
    records = run_records(dataset.sequences[learn], learn, dataset.kind)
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


def _round_spread(radius: float, encoding: str) -> float:
    """Half the radius rounded down (whole bits; 0.1 units for arithmetic): always below the radius,
    so a datum's copies lie inside its reach (radius 1 bit -> 0, radius 0.1 unit -> 0)."""
    if encoding == "arithmetic":
        return math.floor(round(radius * 10) / 2) / 10
    return float(math.floor(radius / 2))


def _name(folder: Path) -> str:
    """A recipe name (letters, digits, '-' and '_') from the dataset folder's name."""
    name = re.sub(r"[^A-Za-z0-9_-]+", "-", folder.resolve().name).strip("-")
    return name or "dataset"


def _q(text: str) -> str:
    """A TOML basic string (JSON's escapes are TOML's)."""
    return json.dumps(text, ensure_ascii=False)


def write_recipe(dataset_dir: str | Path, out: str | Path, *, force: bool = False, learn: str | None = None,
                 tests: list[str] | tuple[str, ...] | None = None,
                 loops: LoopRunner | None = None) -> tuple[Path, NewRecipe]:
    """Write the recipe for `dataset_dir` to `out` (refused if it exists, unless `force`);
    `loops`: as for :func:`new_recipe`."""
    from sdmtool.atomic import atomic_write_bytes

    out = Path(out)
    if out.suffix != ".toml":
        raise UsageError(f"--out {out}: expected a .toml file name")
    if out.exists() and not force:
        raise UsageError(f"--out {out}: exists already; use --force to replace it")
    recipe = new_recipe(dataset_dir, out, learn=learn, tests=tests, loops=loops)
    atomic_write_bytes(out, recipe.text.encode())
    return out, recipe
