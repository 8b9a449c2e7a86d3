"""Turn a resolved case into its parts: the records of a run, a memory (its layout and codec are
built in recipe/case_layout.py, below the recipe layer).

Here and there recipe settings meet the encoding and memory APIs, so the protocols stay about the
protocol.
"""

from __future__ import annotations

import numpy as np

from sdmtool.dataset import Dataset
from sdmtool.dataset.runs import run_index
from sdmtool.encoding import Codec
from sdmtool.errors import DatasetError
from sdmtool.experiments import progress
from sdmtool.memory import SDM
from sdmtool.memory.sharded import ShardedSDM, shard_client
from sdmtool.recipe.case_layout import build_codec, run_records
from sdmtool.recipe.model import Case


def case_codec(case: Case, dataset: Dataset) -> Codec:
    """The codec a case runs with: the manipulation preset's over its learning run's ranges (as
    `run_manipulation` builds it), any other as `build_codec` gives it."""
    if case.layout is None or case.layout.preset != "manipulation" or dataset.kind != "manipulation":
        return build_codec(case)
    learn = run_index(dataset, case.dataset.learn, "dataset.learn")
    return build_codec(case, run_records(dataset.sequences[learn], learn, dataset.kind))


def pick_runs(dataset: Dataset, case: Case) -> tuple[int, list[int]]:
    """Indices of the learning run and the test runs named by the recipe (labels or indices)."""
    assert case.dataset is not None
    learn = run_index(dataset, case.dataset.learn, "dataset.learn")
    if case.dataset.test == "rest":
        tests = [i for i in range(len(dataset.sequences)) if i != learn]
    else:
        tests = [run_index(dataset, ref, "dataset.test") for ref in case.dataset.test]
    if not tests:
        raise DatasetError("dataset.test: no test runs; the dataset has only the learning run")
    return learn, tests


def build_memory(case: Case, codec: Codec, radius: float, learn_radius: float | None) -> SDM | ShardedSDM:
    """An empty memory for the case: reading radius `radius`, learning radius `learn_radius`
    (None: the reading radius), and the case's copies, placement, spread and seed; split over
    `memory.shards` shards (on the cluster's workers when the case runs on one) when above 1."""
    m = case.memory
    options = {}
    if case.storage == "numbers":
        options["alpha"] = m.alpha
        options["number_dtype"] = np.dtype(codec.number_dtype).name
        if np.dtype(codec.number_dtype) == np.float64:
            # Float locations are drawn from (uniform) or spread within (reallocation) the address
            # fields' declared ranges; bytes are 0..255 anyway.
            # (in the numbers' unit: a field with a resolution is counted in it)
            fields = [(codec.layout.field(name), codec.codes[name].unit) for name in codec.layout.address_fields]
            options["value_range"] = (min(f.low / u for f, u in fields), max(f.high / u for f, u in fields))
    if m.spread is not None:
        options["spread"] = m.spread
    if m.shards > 1:
        options.update(shards=m.shards, client=shard_client())
    return (ShardedSDM if m.shards > 1 else SDM)(
        storage=case.storage,
        item_width=codec.width,
        address_selection=codec.address_selection,
        radius=float(radius),
        learn_radius=learn_radius,
        copies=m.copies,
        placement=m.placement,
        n_locations=m.n_locations,
        seed=m.seed,
        activation=m.activation,
        activation_k=m.activation_k,
        **options,
    )


def noise_level(memory: SDM, calibration: np.ndarray) -> float:
    """Mean distance from the calibration frames to their closest hard location (the memory's
    own metric, over every location it has)."""
    return float(memory.distances_many(calibration).min(axis=1).mean())


# memory.calibration = "causal": the noise is this quantile of the closest distances read so far.
# Not the mean: along a drive the closest distance varies 1 to 6 x the start views' (the robot
# drifts between and beside the learnt views), so a radius of 1.2 x the mean misses 17 to 33 % of
# the reads; not the maximum: 1.2 x the largest nbc distance reaches past the mean distance to all
# locations and activates most of the memory (docs/memory.md, "The radius between views").
CAUSAL_QUANTILE = 0.9


class RunningNoise:
    """memory.calibration = "causal": the closest distances of every frame a case's memory has read
    so far (each drive's calibration views, then each grab, over the case's drives in order), and the
    radius they give: radius_factor x their CAUSAL_QUANTILE, re-set after each read, so a read's
    radius comes from earlier frames only."""

    def __init__(self, factor: float) -> None:
        self.factor = factor
        self.closest: list[float] = []

    @property
    def noise(self) -> float:
        return float(np.quantile(self.closest, CAUSAL_QUANTILE))

    def add(self, memory: SDM | ShardedSDM, closest: np.ndarray | float) -> None:
        """Take the closest distances of frames just read and re-set the memory's radius."""
        self.closest.extend(np.atleast_1d(np.asarray(closest, dtype=np.float64)).tolist())
        memory.radius = self.factor * self.noise


class CaseMemory:
    """The memory a case reads: learnt once, then read by every test run with that run's own radius.

    Reading radius: fixed, or dynamic: `radius_factor` x the noise, the mean distance from the run's
    first `calibration_frames` frames to their closest hard location, measured after learning
    against the hard locations that exist (`memory.calibration = "start"`, the paper's rule); or,
    with "causal", a quantile of the closest distances of every frame read so far (`RunningNoise`).
    Learning radius: `memory.learn_radius` (0 by default, each datum gets `copies` locations of its
    own). Only `learn_radius = "read"` with a dynamic radius ties learning to a test run: the
    memory is then learnt again for each run, with the radius measured before learning (against
    the uniform hard locations, or, with reallocation, against the data's own addresses, where the
    locations will be put).
    """

    def __init__(self, case: Case, codec: Codec, data: np.ndarray, cues: np.ndarray | None = None) -> None:
        self.case, self.codec, self.data = case, codec, data
        self.cues = data if cues is None else cues
        m = case.memory
        self.per_run = m.learn_radius == "read" and m.radius == "dynamic"
        self._learnt: SDM | None = None
        # The causal calibration's reads so far (None: the radius is fixed, or set from each run's
        # first frames as the paper did). The recipe check keeps it to drives without
        # learn_radius "read", which learn once.
        self.running = RunningNoise(m.radius_factor) if m.calibration == "causal" and m.radius == "dynamic" else None
        if not self.per_run:
            fixed = 0.0 if m.radius == "dynamic" else float(m.radius)
            learn = None if m.learn_radius == "read" else float(m.learn_radius)
            self._learnt = self._learn(fixed, learn)

    def _learn(self, radius: float, learn_radius: float | None) -> SDM:
        memory = build_memory(self.case, self.codec, radius, learn_radius)
        # A chunk at a time (write_many writes one item after another: the chunks change nothing),
        # so the run's bar can say how far learning is.
        for block in progress.chunks("learn", len(self.data)):
            memory.write_many(self.data[block], cues=None if self.cues is None else self.cues[block])
        return memory

    def for_run(self, test: np.ndarray) -> tuple[SDM, float, float | None]:
        """(memory, reading radius, noise level or None) for one test run's items.

        With `memory.calibration = "causal"` (drives only) the calibration frames join the
        case's running distribution (`self.running`), which gives the radius; each later read
        adds its own closest distance (`MemoryReader.read` in drive.py)."""
        m = self.case.memory
        calibration = test[: m.calibration_frames]
        if self._learnt is not None:
            if m.radius != "dynamic":
                return self._learnt, float(m.radius), None
            if self.running is not None:
                self.running.add(self._learnt, self._learnt.distances_many(calibration).min(axis=1))
                return self._learnt, self._learnt.radius, self.running.noise
            noise = noise_level(self._learnt, calibration)
            self._learnt.radius = m.radius_factor * noise
            return self._learnt, self._learnt.radius, noise
        # learn_radius "read" with a dynamic radius: the radius must exist before learning.
        if m.placement == "reallocation":
            # One location at each datum's address: where reallocation will put the locations.
            exact = self.case.model_copy(update={"memory": m.model_copy(update={"copies": 1, "spread": 0.0})})
            probe = build_memory(exact, self.codec, 0.0, 0.0)
            probe.write_many(self.cues)
        else:  # the uniform locations exist before anything is written
            probe = build_memory(self.case, self.codec, 0.0, 0.0)
        noise = noise_level(probe, calibration)
        radius = m.radius_factor * noise
        return self._learn(radius, None), radius, noise


def vector_bits(codec: Codec) -> int:
    """Item size in bits as Table IV counts it: in arithmetic mode, the fields' own bytes."""
    if codec.storage_kind == "bits":
        return int(codec.width)
    return int(codec.layout.nbytes * 8)


def queries_note(requested: int, available: int, what: str) -> list[str]:
    """A line for the report and the terminal when a recipe asks for more queries than exist."""
    if requested <= available:
        return []
    return [f"protocol.queries asks for {requested} queries but there are only {available} {what}: "
            f"the distance statistics are over {available}"]
