"""`SDM.read_many(read_out=False)`: the navigation replay's `predict = "closest"` reads without the
summed read-out of the activated locations; everything else a Recall holds is the full read's; and
`read_many(distances=...)` reads from distances the caller scanned already, as a read that scans them."""

import numpy as np
import pytest

from sdmtool.memory import SDM, MemoryParameterError


@pytest.mark.parametrize("storage", ["bits", "counters", "numbers"])
@pytest.mark.parametrize("k", [None, 7])
def test_a_read_without_its_read_out_keeps_the_closest_and_the_counts(storage: str, k: int | None) -> None:
    rng = np.random.default_rng(3)
    width = 40
    if storage == "numbers":
        items = rng.integers(0, 256, (60, width)).astype(np.uint8)
        extra = {"number_dtype": np.uint8, "spread": 4.0}
    else:
        items = rng.integers(0, 2, (60, width), dtype=np.uint8)
        extra = {}
    mem = SDM(storage=storage, item_width=width, address_selection=np.arange(32), radius=0,
              copies=3 if k is None else 1, placement="reallocation", seed=1, k=k, **extra)
    mem.write_many(items)
    cues = items.copy()
    cues[:, :32] = items[::-1, :32]  # other addresses: reads that blend many locations
    mem.radius = float(np.quantile(mem.distances_many(cues), 0.3))  # about 30 % activated
    full = mem.read_many(cues)
    fast = mem.read_many(cues, read_out=False)
    assert len(full) == len(fast) == len(cues)
    blended = 0
    for a, b in zip(full, fast, strict=True):
        np.testing.assert_array_equal(a.closest, b.closest)
        np.testing.assert_array_equal(b.data, b.closest)  # no read-out: the closest stands in
        np.testing.assert_array_equal(a.indices, b.indices)
        np.testing.assert_array_equal(a.distances, b.distances)
        assert (a.closest_index, a.closest_distance, a.n_activated, a.fallback) == (
            b.closest_index, b.closest_distance, b.n_activated, b.fallback)
        blended += not np.array_equal(a.data, a.closest)
    assert blended > 0  # the full read-outs did blend: the test tells the two apart


@pytest.mark.parametrize("storage", ["bits", "numbers"])
def test_a_read_given_the_distances_is_the_read_that_scans_them(storage: str) -> None:
    # The replay scans every frame once: distances_many for its scoring, then the read from them.
    rng = np.random.default_rng(5)
    width = 24
    if storage == "numbers":
        items, extra = rng.integers(0, 256, (150, width)).astype(np.uint8), {"number_dtype": np.uint8, "spread": 4.0}
    else:
        items, extra = rng.integers(0, 2, (150, width), dtype=np.uint8), {}
    mem = SDM(storage=storage, item_width=width, address_selection=np.arange(20), radius=0, copies=2,
              placement="reallocation", seed=2, **extra)
    mem.write_many(items)
    cues = items[rng.permutation(150)]  # more than one scan batch
    mem.radius = float(np.quantile(mem.distances_many(cues), 0.2))
    for read_out in (True, False):
        scanned = mem.read_many(cues, read_out=read_out)
        given = mem.read_many(cues, read_out=read_out, distances=mem.distances_many(cues))
        for a, b in zip(scanned, given, strict=True):
            for field in ("data", "closest", "indices", "distances"):
                np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
            assert (a.closest_index, a.closest_distance, a.n_activated, a.fallback) == (
                b.closest_index, b.closest_distance, b.n_activated, b.fallback)
    with pytest.raises(MemoryParameterError, match="distances must be"):
        mem.read_many(cues, distances=mem.distances_many(cues[:3]))
