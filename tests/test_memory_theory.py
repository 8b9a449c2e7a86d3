"""The memory against theory: activation fractions, recall from noisy cues, reallocation."""

import math

import numpy as np
import pytest

from sdmtool.memory import SDM


def binomial_cdf(n: int, k: int) -> float:
    """P(Binomial(n, 1/2) <= k), exactly."""
    return sum(math.comb(n, i) for i in range(k + 1)) / 2**n


@pytest.mark.parametrize("width, radius", [(64, 26), (256, 120), (1000, 480), (1000, 463)])
def test_uniform_activation_fraction_matches_binomial_cdf(width, radius):
    n_locations, n_cues = 20_000, 8
    mem = SDM(storage="bits", item_width=width, radius=radius, n_locations=n_locations,
              seed=width + radius)
    cues = np.random.default_rng(radius).integers(0, 2, (n_cues, width), dtype=np.uint8)
    d = mem.distances_many(cues)
    observed = np.mean(d <= radius)
    p = binomial_cdf(width, radius)
    # Given a cue, each location's distance is an independent Binomial(width, 1/2).
    standard_error = math.sqrt(p * (1 - p) / (n_locations * n_cues))
    assert abs(observed - p) <= 3 * standard_error


def test_pattern_read_back_exactly_from_cue_with_ten_percent_noise():
    # Kanerva's D = 1000 scaled to 20,000 locations: radius 463 activates about 1 %.
    width, n_patterns = 1000, 30
    rng = np.random.default_rng(11)
    patterns = rng.integers(0, 2, (n_patterns, width), dtype=np.uint8)
    mem = SDM(storage="counters", item_width=width, radius=463, n_locations=20_000, seed=5)
    mem.write_many(patterns)
    cues = patterns.copy()
    for cue in cues:
        cue[rng.choice(width, width // 10, replace=False)] ^= 1
    for pattern, recall in zip(patterns, mem.read_many(cues), strict=True):
        assert not recall.fallback
        np.testing.assert_array_equal(recall.data, pattern)


@pytest.mark.parametrize("copies, spread", [(1, None), (5, None), (5, 2), (3, 40)])
def test_reallocation_leaves_every_datum_with_enough_locations(copies, spread):
    width, radius = 256, 60
    rng = np.random.default_rng(copies)
    items = rng.integers(0, 2, (120, width), dtype=np.uint8)
    items[60:] = items[:60] ^ (rng.random((60, width)) < 0.05)  # near neighbours share locations
    mem = SDM(storage="bits", item_width=width, radius=radius, copies=copies,
              placement="reallocation", spread=spread, seed=1)
    mem.write_many(items)
    assert copies * 60 <= mem.n_locations_ <= copies * 120
    for item in items:
        idx, dist = mem.activate(item)
        assert idx.size >= copies and dist.max() <= radius


@pytest.mark.parametrize("dtype, value_range", [("uint8", None), ("float64", (-1.0, 1.0))])
def test_numbers_reallocation_places_new_locations_within_radius(dtype, value_range):
    rng = np.random.default_rng(2)
    if dtype == "uint8":
        items = rng.integers(0, 256, (40, 30)).astype(np.uint8)
        radius, spread = 200, 20
    else:
        items = rng.uniform(-1, 1, (40, 30))
        radius, spread = 3.0, 0.5
    mem = SDM(storage="numbers", number_dtype=dtype, item_width=30, radius=radius, copies=4,
              placement="reallocation", spread=spread, value_range=value_range, seed=3)
    mem.write_many(items)
    assert mem.n_locations_ == 160
    assert np.all(mem.addresses_ >= (0 if value_range is None else -1))
    for item in items:
        idx, dist = mem.activate(item)
        assert idx.size >= 4 and dist.max() <= radius


def test_reallocation_respects_the_location_cap():
    rng = np.random.default_rng(8)
    mem = SDM(storage="counters", item_width=64, radius=10, copies=3, placement="reallocation",
              n_locations=10, seed=0)
    mem.write_many(rng.integers(0, 2, (20, 64), dtype=np.uint8))
    assert mem.n_locations_ == 10
    assert mem.writes_.sum() == 60  # every datum still went to 3 locations (the nearest)
    assert mem.writes_.min() >= 1  # locations allocated as the cap was reached were written too


def test_reallocation_cap_reached_mid_write_uses_new_and_nearest_locations():
    mem = SDM(storage="bits", item_width=32, radius=0, copies=3, placement="reallocation",
              n_locations=4, spread=1, seed=0)
    first = np.zeros(32, np.uint8)
    mem.write(first)  # three new locations, one bit from the datum each
    far = np.ones(32, np.uint8)
    written = mem.write(far)  # only one more may be made; the two nearest old ones make up 3
    assert mem.n_locations_ == 4
    assert 3 in written and written.size == 3
    np.testing.assert_array_equal(mem.contents_[3], far)


def test_reallocation_growth_is_amortised():
    mem = SDM(storage="bits", item_width=128, radius=20, placement="reallocation", seed=0)
    capacities = set()
    items = np.random.default_rng(0).integers(0, 2, (2000, 128), dtype=np.uint8)
    for item in items:
        mem.write(item)
        capacities.add(mem._addresses.shape[0])
    assert mem.n_locations_ == 2000
    assert len(capacities) <= 15  # geometric growth: a handful of copies, not one per write


def test_partial_addressing_ignores_the_other_bits():
    rng = np.random.default_rng(6)
    width, selection = 200, np.arange(0, 200, 2)
    mem = SDM(storage="counters", item_width=width, address_selection=selection, radius=40,
              n_locations=2000, seed=4)
    items = rng.integers(0, 2, (20, width), dtype=np.uint8)
    mem.write_many(items)
    cue = items[3].copy()
    other = np.setdiff1d(np.arange(width), selection)
    flipped = cue.copy()
    flipped[other] ^= 1
    np.testing.assert_array_equal(mem.distances(cue), mem.distances(flipped))
    a, b = mem.read(cue), mem.read(flipped)
    np.testing.assert_array_equal(a.data, b.data)
    np.testing.assert_array_equal(a.indices, b.indices)
    # and the distance counts address bits only
    expected = (mem.addresses_ != cue[selection]).sum(axis=1)
    np.testing.assert_array_equal(mem.distances(cue), expected)
