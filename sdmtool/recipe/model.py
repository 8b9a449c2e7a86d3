"""Recipes: one TOML file declares an experiment; it is validated whole before anything runs.

A recipe has the tables `dataset`, `layout`, `encoding`, `memory`, `protocol` and `report`, plus
two ways of making several cases out of one file:

- `[[variant]]`: a list of partial recipes (each with a `name`), deep-merged over the base; used
  where several keys change together (a domain changes dataset, layout, protocol and radius).
- `[sweep]`: lists over dotted keys (`"memory.copies" = [1, 5]`), expanded as a grid.

Cases = variants x grid. Every problem in every case is reported at once, each with its dotted
path, what was expected and what was found; unknown keys get a "did you mean". Cases whose
dataset is there are also checked against it (`recipe/check.py`: protocol against the dataset's
kind, run labels, layout against its fields), and the manipulation preset takes its joints and
pose from it.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from sdmtool.errors import UsageError
from sdmtool.memory.activation import karlsson_problem
from sdmtool.paper.reference import DEFAULT_K

ENCODING_NAMES = ("nbc", "gray", "optimised", "sum-code", "arithmetic")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class DatasetSpec(_Strict):
    path: str = Field(description="dataset folder written by `sdmtool ingest`, relative to the recipe file")
    learn: int | str = Field(0, description="index or label of the learning run")
    test: list[int | str] | Literal["rest"] = Field("rest", description="runs replayed against the memory")


class FieldSpec(_Strict):
    name: str
    dtype: Literal["uint8", "int8", "uint16", "int16", "uint32", "int32", "float32", "float64", "char"]
    shape: list[int] = Field(default_factory=list)
    range: tuple[float, float] | None = None
    resolution: float | None = Field(None, gt=0)
    role: Literal["address", "data", "both"] = "data"


class OverrideSpec(_Strict):
    range: tuple[float, float] | None = None
    resolution: float | None = Field(None, gt=0)


class LayoutSpec(_Strict):
    preset: Literal["navigation", "manipulation"] | None = None
    image_size: tuple[int, int] = Field((80, 64), description="width x height of the navigation image")
    patch_normalise: int = Field(
        0, ge=0, le=64,
        description="navigation: the image addresses the memory patch-normalised (each patch x patch block to zero mean and unit "
        "variance, as SeqSLAM's frames, then 128 + 40 grey levels per sd): light's level and contrast taken out (0: the frames as stored)",
    )
    fields: list[FieldSpec] | None = None
    joints: list[str] | None = Field(
        None, description="manipulation preset: the dataset's joint names, in item order (fields j1..jN); filled in from the dataset"
    )
    pose: bool | None = Field(None, description="manipulation preset: items carry the tool pose (default: when the dataset has one)")
    override: dict[str, OverrideSpec] = Field(
        default_factory=dict, description="range and resolution per quantity (joints, position, orientation), field or joint name"
    )

    @model_validator(mode="after")
    def _preset_or_fields(self) -> LayoutSpec:
        if (self.preset is None) == (self.fields is None):
            raise ValueError("give exactly one of 'preset' or 'fields'")
        if self.patch_normalise and self.preset != "navigation":
            raise ValueError("'patch_normalise' applies to the navigation preset only")
        if self.preset != "manipulation" and (self.joints is not None or self.pose is not None):
            raise ValueError("'joints' and 'pose' apply to the manipulation preset only")
        if self.joints is not None and (not self.joints or len(set(self.joints)) != len(self.joints)):
            raise ValueError(f"'joints' must name distinct joints, got {self.joints!r}")
        return self


class EncodingSpec(_Strict):
    name: Literal["nbc", "gray", "optimised", "sum-code", "arithmetic"]
    options: dict[str, Any] = Field(default_factory=dict, description="passed to the codec")


class MemorySpec(_Strict):
    storage: Literal["auto", "bits", "counters", "numbers"] = Field(
        "auto", description="auto: numbers for arithmetic, single bits otherwise"
    )
    placement: Literal["reallocation", "uniform"] = "reallocation"
    copies: int = Field(1, ge=1, le=1000)
    radius: float | Literal["dynamic"] = Field("dynamic", description="reading radius: a number, or dynamic = radius_factor x the noise measured after learning on each test run's first calibration_frames frames (memory.calibration = \"start\") or on every frame read so far (\"causal\")")
    learn_radius: float | Literal["read"] = Field(0.0, description="writing: an existing location within this distance holds the datum (0: each datum gets `copies` locations of its own; \"read\": the reading radius, Ratitch and Precup's sharing)")
    radius_factor: float = Field(1.2, gt=0)
    calibration_frames: int = Field(5, ge=1)
    calibration: Literal["start", "causal"] = Field("start", description="the dynamic radius: how the noise is measured. start: the paper's rule, the mean distance of each test run's first calibration_frames frames to their closest hard location; frames that coincide with learnt views make it the sensor's noise alone, and in the paper testbed 89 to 95 % of the autonomous grabs then fall back to the nearest location. causal (navigation-autonomous and navigation-closed-loop): the 90th percentile of the closest distances of every frame the case's drives have read so far (their calibration views, then each grab), the radius re-set after each read, so frames between and beside the learnt views count; in the paper testbed's autonomous runs 0 to 3.7 % fallbacks, at most half the memory activated per drive (docs/memory.md, \"The radius between views\")")
    alpha: float = Field(0.5, ge=0.0, le=1.0)
    n_locations: int | None = Field(None, ge=1)
    spread: float | None = Field(None, ge=0, description="distance of reallocated copies from their datum's address, in the memory's metric (default: 1 % of the largest possible address distance)")
    seed: int = 0
    activation: Literal["hamming", "selected-coordinates", "hyperplane", "karlsson"] = Field("hamming", description="which locations a cue fires: Kanerva's Hamming ball, Jaeckel's selected coordinates, Jaeckel's hyperplane design, Karlsson's masks with every value (docs/memory.md, \"The SDM family\"); radii are then in the design's own distance")
    activation_k: int | None = Field(None, ge=1, description="Jaeckel's and Karlsson's designs: selected coordinates per location or mask (default 10 for selected-coordinates and karlsson, 3 for hyperplane)")
    shards: int = Field(1, ge=1, le=4096, description="split the hard locations over this many shards (sdmtool.memory.sharded): Dask actors on the cluster's workers under --scheduler, else in the case's process; the same results as 1 (docs/cluster.md, \"One memory on many workers\")")

    @model_validator(mode="after")
    def _uniform_needs_size(self) -> MemorySpec:
        if self.placement == "uniform" and self.n_locations is None:
            raise ValueError("uniform placement needs 'n_locations'")
        if not isinstance(self.radius, str) and not (math.isfinite(self.radius) and self.radius >= 0):
            raise ValueError("radius must be a finite number >= 0 or \"dynamic\"")
        if not isinstance(self.learn_radius, str) and not (math.isfinite(self.learn_radius) and self.learn_radius >= 0):
            raise ValueError("learn_radius must be a finite number >= 0 or \"read\"")
        if self.activation == "hamming" and self.activation_k is not None:
            raise ValueError("activation_k applies to activation \"selected-coordinates\", \"hyperplane\" or \"karlsson\" only, got activation \"hamming\"")
        k = self.activation_k or DEFAULT_K.get(self.activation)
        if self.activation == "karlsson":  # the layout its masks fix: the memory's own check
            problem = karlsson_problem(k, self.placement, self.n_locations, subject='activation "karlsson"')
            if problem:
                raise ValueError(problem)
        if k is not None and self.spread is not None and self.spread > k:
            raise ValueError(f"spread counts mismatched selected coordinates with activation {self.activation!r}: expected at most activation_k = {k}, got {self.spread!r}")
        if self.shards > 1 and self.activation != "hamming":
            raise ValueError(f"shards: a sharded memory supports activation \"hamming\" only, got activation {self.activation!r}")
        return self


class TheorySpec(_Strict):
    """The theory checks at scale (experiments/theory.py, docs/memory.md "The SDM family")."""

    checks: list[Literal["activation", "designs", "recall-noise", "capacity", "partial-cue", "sequence"]] = Field(
        default_factory=lambda: ["activation"], description="which checks run: Kanerva's binomial (activation), each design's formula (designs), recall against cue noise and against stored items, the paper's 20 %-of-bits claim, the k-fold sequence read's accuracy against its noise model (sequence)")
    width: int = Field(1000, ge=16, description="address (and item) bits of the designs, recall and partial-cue checks (Kanerva's and Jaeckel's 1000)")
    n_locations: int = Field(10_000, ge=100, description="hard locations of the designs and recall checks")
    queries: int = Field(100, ge=1, description="random cues per design curve point")
    selected_k: list[int] = Field(default_factory=lambda: [6, 8, 10], description="designs: selected coordinates per location (radius 0 and 1)")
    hyperplane_k: list[int] = Field(default_factory=lambda: [2, 3], description="designs: hyperplane coordinates per location (radius 0 and 1)")
    hyperplane_ones: int = Field(100, ge=1, description="designs: ones in each hyperplane cue (Jaeckel's sparse addresses: 100 of 1000)")
    radius: int = Field(451, ge=0, description="recall and capacity: the Hamming radius (451 of 1000: about 0.1 % of the locations, Kanerva's choice)")
    noise_bits: list[int] = Field(default_factory=lambda: [0, 50, 100, 150, 200, 250, 300], description="recall-noise: bits flipped in the cue")
    items: int = Field(100, ge=1, description="recall-noise: random items stored")
    stored_items: list[int] = Field(default_factory=lambda: [10, 50, 100, 200, 400], description="capacity: items stored")
    capacity_noise_bits: int = Field(100, ge=0, description="capacity: bits flipped in the cue")
    known_share: float = Field(0.2, gt=0, le=1, description="partial-cue: share of the cue's bits taken from the stored item (the rest at random)")
    partial_locations: list[int] = Field(default_factory=lambda: [10_000, 40_000], description="partial-cue: memory sizes")
    partial_radii: list[int] = Field(default_factory=lambda: [451, 470, 480], description="partial-cue: Hamming radii")
    partial_items: list[int] = Field(default_factory=lambda: [1, 10, 100], description="partial-cue: items stored")
    partial_trials: int = Field(50, ge=1, description="partial-cue: cues per point")
    iterations: int = Field(10, ge=1, description="partial-cue: reads fed back before judging (Kanerva's iterated reading)")
    sequence_lengths: list[int] = Field(default_factory=lambda: list(range(1, 31)), min_length=1, description="sequence: the lengths k of the k-fold read (velocity 1) checked against the theory")
    sequence_places: int = Field(300, ge=2, description="sequence: random places on the route, one frame each")
    sequence_width: int = Field(256, ge=16, description="sequence: address bits of each place")
    sequence_radius: int = Field(108, ge=0, description="sequence: the Hamming radius of the read (radius activation)")
    sequence_cue_bits: int = Field(110, ge=0, description="sequence: bits flipped in every test frame (chosen so that one frame alone is right about 6 % of the time)")
    sequence_copies: int = Field(3, ge=1, le=1000, description="sequence: reallocated copies per place")
    sequence_spread: int = Field(6, ge=0, description="sequence: bits between each copy and its place's address")
    sequence_runs: int = Field(40, ge=1, description="sequence: replays of the route, each with fresh cue noise; each replay's k-frame reads end every k places (they share no frame: independent reads)")

    @model_validator(mode="after")
    def _sequence_fits(self) -> TheorySpec:
        if any(k < 1 for k in self.sequence_lengths) or max(self.sequence_lengths) > self.sequence_places:
            raise ValueError(f"sequence_lengths: expected lengths from 1 to sequence_places = {self.sequence_places}, got {self.sequence_lengths}")
        if self.sequence_cue_bits > self.sequence_width or self.sequence_spread > self.sequence_width:
            raise ValueError(f"sequence_cue_bits and sequence_spread: expected at most sequence_width = {self.sequence_width} bits, got {self.sequence_cue_bits} and {self.sequence_spread}")
        return self


class StartSet(_Strict):
    """A set of drive starts: offsets from the learning run's first pose, in that pose's frame, each
    drawn uniformly within +- the given size (all zero: the route's own start)."""

    name: str = Field("start", pattern=r"^[A-Za-z0-9_]+$", description="names the set's drives (<name>-<k>)")
    lateral_m: float = Field(0.0, ge=0, le=0.5, description="largest sideways offset (m), + = left of the route")
    along_m: float = Field(0.0, ge=0, le=0.5, description="largest offset along the start heading (m), + = ahead")
    heading_deg: float = Field(0.0, ge=0, le=45.0, description="largest heading offset (degrees), + = turned left")
    drives: int = Field(1, ge=1, le=100, description="drives from this set, each with its own seed: its offsets and its sensor and actuator noise (from protocol.seed)")


# Keys only the closed-loop drive reads (docs/simulation.md, "The closed-loop drive").
DRIVE_KEYS = ("start_sets", "motion", "label_step_m", "label_turn_deg", "step_noise",
              "turn_noise_deg", "shift_threshold_px", "max_corrections", "goal_radius_m", "robot_radius_m",
              "sensor_noise_dn", "world_seed", "testbed")
# The protocols that drive the simulated robot (and so read DRIVE_KEYS): the drive report's and
# Table IV's autonomous runs (docs/simulation.md).
DRIVE_PROTOCOLS = ("navigation-closed-loop", "navigation-autonomous")


class ProtocolSpec(_Strict):
    name: Literal["navigation-replay", "manipulation-closed-loop", "navigation-closed-loop", "navigation-autonomous", "theory-activation"]
    queries: int = Field(30, ge=1)
    seed: int = 0
    predict: Literal["read", "closest"] = Field("read", description="read-out the index from the summed read, or from the closest location")
    max_steps: int | None = Field(None, ge=1, description="closed loop: steps (drive: moves) before giving up (default: 2 x trajectory)")
    starts: list[int | str] = Field(default_factory=list, description="closed loop: runs whose every frame is a start position")
    unknown: list[int | str] = Field(default_factory=list, description="navigation: runs not in memory (another path), for distance checks")
    dimensions: list[int] = Field(default_factory=lambda: [256, 1000], description="theory: address widths")
    radii: list[int] = Field(default_factory=list, description="theory: radii (default: a few around D/2)")
    n_locations: int = Field(2000, ge=10, description="theory: uniform hard locations")
    start_sets: list[StartSet] = Field(default_factory=lambda: [StartSet()], min_length=1, description="drive: sets of start poses around the learning run's first pose ({} = the route's own start)")
    motion: Literal["pose-change", "label"] = Field("pose-change", description="drive: what a recalled item makes the robot do: the learnt pose change from its view to the next (looked up by the recalled index), or its motion label with a fixed step")
    label_step_m: float = Field(0.046, gt=0, le=0.5, description="drive, motion = label: distance of one F or B step (m; default: the learnt route's view spacing)")
    label_turn_deg: float = Field(5.28, ge=0, le=90, description="drive, motion = label: heading change of one L or R step (degrees; default: the learnt arc's turn per view)")
    step_noise: float = Field(0.02, ge=0, le=0.5, description="drive: actuator noise, standard deviation of each move's length as a fraction of it")
    turn_noise_deg: float = Field(0.3, ge=0, le=10, description="drive: actuator noise, standard deviation of the heading error each move or turn adds (degrees)")
    shift_threshold_px: int = Field(5, ge=0, le=40, description="drive: turn on the spot while the view is shifted sideways by at least this many pixels against the recalled image (the paper's 5; 0: never)")
    max_corrections: int = Field(3, ge=0, le=20, description="drive: turns on the spot at most before each move")
    goal_radius_m: float = Field(0.10, gt=0, le=1.0, description="drive: the goal is reached when the loop stops at the route's last view within this distance of it (m)")
    robot_radius_m: float = Field(0.06, gt=0, le=0.2, description="drive: the robot's footprint radius (m); closer to a wall or an object is a collision")
    sensor_noise_dn: float = Field(1.0, ge=0, le=50, description="drive: camera noise, standard deviation in grey levels (default: the recordings' calibrated 1.0)")
    world_seed: int = Field(0, ge=0, description="drive: seed of the simulated arena the dataset was recorded in (`sdmtool simulate navigation --seed`)")
    testbed: Literal["arena", "paper"] = Field("arena", description="drive: the simulated testbed the dataset was recorded in (`sdmtool simulate navigation --testbed`)")
    theory: TheorySpec = Field(default_factory=TheorySpec, description="theory-activation: the checks at scale")
    sequence: list[int] = Field(default_factory=list, description="navigation replay with a [truth]: lengths k of the memory's own sequence read (e.g. [10, 30]): each frame's k nearest locations vote for the places they hold, and the votes of the last k frames are summed along the velocities of `velocities` (Kanerva's k-fold memory; docs/localisation.md, \"The sequence read\")")
    velocities: list[float] = Field(default_factory=lambda: [0.8, 1.2], min_length=2, max_length=2, description="navigation replay with sequence or SeqSLAM baselines: [slowest, fastest] learnt frames per test frame the sequence methods try (SeqSLAM's 0.8 to 1.2 by default; the memory's sequence read in steps of 0.1, SeqSLAM in whole moves over its ds frames); widen it when the test run was driven at another speed (`recipe new` measures it from the poses)")
    baselines: list[Literal["sad", "patch-sad", "seqslam-10", "seqslam-30", "code-nn"]] = Field(default_factory=list, description="navigation replay with a [truth]: the plain baselines scored on the same frames: nearest neighbour by SAD, by patch-normalised SAD, SeqSLAM (ds = 10, 30), and exact nearest neighbour on the memory's own codes")
    arm_baselines: list[Literal["dmp", "promp", "gmr"]] = Field(default_factory=list, description="manipulation closed loop: movement baselines fitted on the learnt joint trajectory and rolled out from the loops' starts (each test run's first frame, every start): DMP and ProMP (movement-primitives), Gaussian Mixture Regression (gmr); scored with the SDM's loops by reaching the end, DTW, discrete Fréchet and final error in joint degrees (docs/trajectories.md)")
    end_tolerance_deg: float = Field(1.0, gt=0, le=90, description="manipulation closed loop with arm_baselines: a trajectory reaches the end when its last point lies within this many degrees (Euclidean over the joints) of the last learnt joint state")


class TruthSpec(_Strict):
    """Navigation ground truth: which learnt frames show the place of each test frame
    (docs/localisation.md)."""

    source: Literal["poses", "alignment", "file", "dataset"] = Field(description="poses: the learnt frames within `metres` and `degrees` of the test frame's pose (the dataset's pose field); alignment: test frame i is learnt frame i (traversals recorded at the same places); file: a place-recognition ground-truth file (.npy rows of (query, [references]), a boolean matrix, or a CSV `query,references`); dataset: the test run's own truth field (a benchmark ingest)")
    metres: float = Field(0.2, gt=0, description="poses: largest distance between a test frame's pose and a true learnt frame's (m)")
    degrees: float = Field(30.0, gt=0, le=180, description="poses: largest heading difference (degrees)")
    file: str | None = Field(None, description="file: the ground-truth file, relative to the dataset folder (or absolute)")
    frames: int = Field(0, ge=0, description="tolerance K: a match within K learnt frames of a true place counts as right (said in every table)")

    @model_validator(mode="after")
    def _file_needs(self) -> TruthSpec:
        if (self.source == "file") != (self.file is not None):
            raise ValueError("truth.file: expected a file exactly when truth.source = \"file\"")
        return self


class ReportSpec(_Strict):
    table: str = Field("table4", pattern=r"^[A-Za-z0-9_-]+$", description="file stem of the recipe's main table in the report (e.g. robustness)")
    plots: bool = Field(True, description="draw the figures (a report draws them when any of its recipes asks)")
    paper: bool = Field(True, description="compare the cases with the paper's Table IV (its findings and the agreement figure); false for a recipe of your own route, whose report then shows its own figures only (`recipe new` writes false)")
    group_by: str | None = Field(None, description="a study: report the recipe's cases in groups by this case key (e.g. memory.spread), each with its own rows, findings and agreement, labelled '<recipe>, <key> <value>'")


# The keys of each table added since results were first hashed (`Case.digest` leaves each out at
# its default, so a case that does not use it keeps its hash and its results).
_ADDED_SINCE_FIRST_HASH: dict[str, tuple[type[_Strict], tuple[str, ...]]] = {
    "memory": (MemorySpec, ("calibration",)),
    "layout": (LayoutSpec, ("patch_normalise",)),
    "protocol": (ProtocolSpec, ("baselines", "sequence", "arm_baselines", "end_tolerance_deg", "velocities")),
    "protocol.theory": (TheorySpec, tuple(k for k in TheorySpec.model_fields if k.startswith("sequence_"))),
}


class Case(_Strict):
    """One fully resolved experiment: what a worker runs and what a result records."""

    recipe: str
    name: str
    dataset: DatasetSpec | None = None
    layout: LayoutSpec | None = None
    encoding: EncodingSpec | None = None
    memory: MemorySpec = MemorySpec()
    protocol: ProtocolSpec
    report: ReportSpec = ReportSpec()
    truth: TruthSpec | None = Field(None, description="navigation replay: the ground truth its reads are scored against")

    @model_validator(mode="after")
    def _protocol_needs(self) -> Case:
        slowest, fastest = self.protocol.velocities
        if not 0 < slowest <= fastest <= 5:
            raise ValueError(f"protocol.velocities: expected [slowest, fastest] with 0 < slowest <= fastest <= 5 learnt frames per test frame, got {self.protocol.velocities}")
        if any(k < 1 or k > 1000 for k in self.protocol.sequence):
            raise ValueError(f"protocol.sequence: expected lengths from 1 to 1000 frames, got {self.protocol.sequence}")
        if self.protocol.name != "navigation-replay" and (self.truth is not None or self.protocol.baselines or self.protocol.sequence):
            raise ValueError(f"truth, protocol.baselines and protocol.sequence: only protocol \"navigation-replay\" scores places against a ground truth, got protocol {self.protocol.name!r}")
        if (self.protocol.baselines or self.protocol.sequence) and self.truth is None:
            raise ValueError("protocol.baselines and protocol.sequence are scored against a ground truth: expected a [truth] table")
        arm = self.protocol.arm_baselines
        if (arm or self.protocol.end_tolerance_deg != 1.0) and self.protocol.name != "manipulation-closed-loop":
            raise ValueError(f"protocol.arm_baselines and protocol.end_tolerance_deg: only protocol \"manipulation-closed-loop\" rolls out an arm's trajectory, got protocol {self.protocol.name!r}")
        if len(set(arm)) != len(arm):
            raise ValueError(f"protocol.arm_baselines: expected each of \"dmp\", \"promp\", \"gmr\" at most once, got {arm}")
        if self.protocol.name != "theory-activation":
            missing = [k for k in ("dataset", "layout", "encoding") if getattr(self, k) is None]
            if missing:
                raise ValueError(f"protocol {self.protocol.name!r} needs the table(s) {', '.join(missing)}")
        names = [s.name for s in self.protocol.start_sets]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise ValueError(f"protocol.start_sets: each set needs its own name, got {', '.join(map(repr, twice))} more than once")
        # Set away from its default, not merely present: a worker validates the fully dumped case.
        defaults = {k: ProtocolSpec.model_fields[k].get_default(call_default_factory=True) for k in DRIVE_KEYS}
        stray = [f"protocol.{k}" for k in DRIVE_KEYS if getattr(self.protocol, k) != defaults[k]]
        if stray and self.protocol.name not in DRIVE_PROTOCOLS:
            raise ValueError(f"{', '.join(stray)}: only protocols \"navigation-closed-loop\" and \"navigation-autonomous\" read {'these keys' if len(stray) > 1 else 'this key'}, got protocol {self.protocol.name!r}")
        if self.report.group_by is not None and not isinstance(dotted_value(self.model_dump(mode="json"), self.report.group_by), str | int | float | bool):
            raise ValueError(f"report.group_by: {self.report.group_by!r} names no single value of the case: expected a key such as \"memory.spread\" or \"encoding.name\"")
        if self.protocol.name == "theory-activation" and self.memory.shards > 1:
            # The theory checks build their own small random memories, never the case's.
            raise ValueError(f"memory.shards: protocol \"theory-activation\" builds its own memories and does not shard them, got shards = {self.memory.shards}: expected 1")
        if self.encoding is not None and self.encoding.name == "arithmetic" and self.memory.activation != "hamming":
            raise ValueError(f"memory.activation: {self.memory.activation!r} matches address bits, but encoding \"arithmetic\" stores numbers, which have no bits to match: expected \"hamming\"")
        if self.encoding is not None and self.memory.storage != "auto":
            numbers = self.encoding.name == "arithmetic"
            if numbers != (self.memory.storage == "numbers"):
                want = "numbers" if numbers else "bits or counters"
                raise ValueError(f"memory.storage {self.memory.storage!r} does not fit encoding {self.encoding.name!r}: expected {want} (or \"auto\")")
        return self

    @model_validator(mode="after")
    def _calibration_fits(self) -> Case:
        # The causal radius moves from read to read: only the drive loop reads one frame at a time
        # and re-sets it (experiments/drive.py); a replay or closed loop reads a run with one radius.
        m = self.memory
        if m.calibration == "causal":
            if m.radius != "dynamic":
                raise ValueError(f"memory.calibration: \"causal\" measures the noise of a dynamic radius, got radius = {m.radius!r}: expected radius = \"dynamic\" (or calibration = \"start\")")
            if self.protocol.name not in DRIVE_PROTOCOLS:
                raise ValueError(f"memory.calibration: \"causal\" re-sets the radius after each read of a drive; protocol {self.protocol.name!r} reads a run with one radius: expected protocol \"navigation-autonomous\" or \"navigation-closed-loop\" (or calibration = \"start\")")
            if m.learn_radius == "read":
                raise ValueError("memory.calibration: \"causal\" re-sets the reading radius after learning; learn_radius = \"read\" learns with the reading radius: expected a number for learn_radius (or calibration = \"start\")")
        return self

    @property
    def storage(self) -> str:
        if self.memory.storage != "auto":
            return self.memory.storage
        return "numbers" if self.encoding is not None and self.encoding.name == "arithmetic" else "bits"

    def canonical(self) -> dict[str, Any]:
        return self.model_dump(mode="json")

    def digest(self) -> str:
        canonical = self.canonical()
        canonical["memory"].pop("shards")  # sharding never changes a result: same case, same hash
        canonical["report"].pop("group_by")  # nor does how a report groups the cases
        canonical["report"].pop("paper")  # or whether it sets them beside the paper
        # Keys added since results were first hashed, at their defaults: the same case, the same hash.
        if canonical["truth"] is None:
            canonical.pop("truth")
        for where, (spec, keys) in _ADDED_SINCE_FIRST_HASH.items():
            table = dotted_value(canonical, where)
            for key in keys if table is not None else ():
                if table[key] == spec.model_fields[key].get_default(call_default_factory=True):
                    table.pop(key)
        text = json.dumps(canonical, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()


def dotted_value(doc: dict[str, Any], dotted: str) -> Any:
    """The value at a dotted key (`memory.spread`) of a case's tables (a dumped Case or a result
    record's "case"), None where the key leads nowhere."""
    value: Any = doc
    for part in dotted.split("."):
        if not isinstance(value, dict) or part not in value:
            return None
        value = value[part]
    return value


@dataclass
class Recipe:
    """A validated recipe file: its cases, already expanded, plus what the report wants."""

    path: Path
    name: str
    description: str
    cases: list[Case]
    base_dir: Path
    raw: dict[str, Any] = field(repr=False, default_factory=dict)

    def dataset_path(self, case: Case) -> Path:
        assert case.dataset is not None
        return (self.base_dir / case.dataset.path).resolve()

    def selected(self, patterns: list[str]) -> Recipe:
        """The recipe with only the cases whose names match one of the shell-style `patterns`
        (`nav*`, `*5copies*`); each case stays exactly as in the full recipe, so its result is the
        same. A pattern that matches nothing is a usage error naming the cases there are."""
        if not patterns:
            return self
        unmatched = [p for p in patterns if not any(fnmatch.fnmatchcase(c.name, p) for c in self.cases)]
        if unmatched:
            raise UsageError(f"--case {unmatched[0]!r}: no case of recipe {self.name} matches it; "
                             f"its cases: {', '.join(c.name for c in self.cases)} (sdmtool run {self.path} --list)")
        cases = [c for c in self.cases if any(fnmatch.fnmatchcase(c.name, p) for p in patterns)]
        return dataclasses.replace(self, cases=cases)
