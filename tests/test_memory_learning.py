"""The learning radius, the spread of reallocated copies and the copies count, by hand.

The paper's Table IV memory: each datum gets `copies` hard locations of its own (learning radius
0), each copy placed at the spread's distance from the datum's address, and the reading radius
has nothing to do with either.
"""

import numpy as np
import pytest

from sdmtool.memory import SDM, MemoryParameterError


def bits(*values: int) -> np.ndarray:
    return np.array(values, dtype=np.uint8)


def test_learn_radius_zero_gives_every_datum_its_own_location():
    # Two data one address bit apart; the reading radius (3) would join them, the learning radius
    # (0) must not: two locations, each holding its own datum.
    mem = SDM(storage="bits", item_width=6, address_selection=[0, 1, 2, 3], radius=3,
              learn_radius=0, placement="reallocation", spread=0, seed=1)
    a, b = bits(0, 0, 0, 0, 1, 1), bits(0, 0, 0, 1, 0, 0)
    mem.write(a)
    mem.write(b)
    assert mem.n_locations_ == 2
    np.testing.assert_array_equal(mem.contents_, [a, b])
    np.testing.assert_array_equal(mem.writes_, [1, 1])


def test_learn_radius_above_zero_shares_a_location_within_it():
    # The same two data with learning radius 1: the second finds the first's location (distance 1)
    # and overwrites it (single bits); no location is added.
    mem = SDM(storage="bits", item_width=6, address_selection=[0, 1, 2, 3], radius=0,
              learn_radius=1, placement="reallocation", spread=0, seed=1)
    mem.write(bits(0, 0, 0, 0, 1, 1))
    written = mem.write(bits(0, 0, 0, 1, 0, 0))
    assert mem.n_locations_ == 1 and list(written) == [0]
    np.testing.assert_array_equal(mem.contents_, [bits(0, 0, 0, 1, 0, 0)])
    np.testing.assert_array_equal(mem.addresses_, [bits(0, 0, 0, 0)])  # the location stays put


def test_learn_radius_none_is_the_reading_radius():
    mem = SDM(storage="bits", item_width=4, radius=1, placement="reallocation", spread=0)
    assert mem.learn_radius_ == 1
    mem.write(bits(0, 0, 0, 0))
    mem.write(bits(0, 0, 0, 1))  # within the (reading) radius: shares
    assert mem.n_locations_ == 1
    assert SDM(storage="bits", item_width=4, radius=1, learn_radius=0, placement="reallocation").learn_radius_ == 0


def test_every_copy_lies_exactly_the_spread_from_its_datum_and_is_never_clamped():
    # Reading radius 2, learning radius 0, spread 5: each of the 4 copies sits exactly 5 bits from
    # the datum, outside both radii (nothing clamps it), in 4 distinct locations.
    rng = np.random.default_rng(0)
    data = rng.integers(0, 2, (10, 64), dtype=np.uint8)
    mem = SDM(storage="bits", item_width=64, radius=2, learn_radius=0, copies=4,
              placement="reallocation", spread=5, seed=3)
    mem.write_many(data)
    assert mem.n_locations_ == 40
    d = mem.distances_many(data)
    for k in range(10):
        own = np.arange(4 * k, 4 * k + 4)
        np.testing.assert_array_equal(d[k, own], [5, 5, 5, 5])
        np.testing.assert_array_equal(mem.contents_[own], np.repeat(data[k][None], 4, axis=0))
    assert len({row.tobytes() for row in mem.addresses_}) == 40  # distinct addresses


def test_numbers_copies_lie_exactly_the_spread_away_inside_the_value_range():
    # uint8 addresses at the edges of [0, 255]: a move out of the range is reflected, so the sum of
    # absolute differences stays exactly the spread (12), which is far beyond the radius (1).
    datum = np.array([0, 255, 3, 128], dtype=np.uint8)
    mem = SDM(storage="numbers", number_dtype="uint8", item_width=4, radius=1, learn_radius=0,
              copies=50, placement="reallocation", spread=12, seed=2)
    mem.write(datum)
    addresses = mem.addresses_.astype(int)
    assert addresses.min() >= 0 and addresses.max() <= 255
    np.testing.assert_array_equal(np.abs(addresses - datum).sum(axis=1), np.full(50, 12))
    floats = SDM(storage="numbers", item_width=3, radius=0.1, learn_radius=0, copies=20,
                 placement="reallocation", spread=0.75, value_range=(-1.0, 1.0), seed=2)
    floats.write(np.array([0.0, 0.99, -0.5]))
    np.testing.assert_allclose(np.abs(floats.addresses_ - [0.0, 0.99, -0.5]).sum(axis=1), 0.75)
    assert np.all(np.abs(floats.addresses_) <= 1.0)


def test_default_spread_is_one_percent_of_the_largest_address_distance():
    # It depends on the address alone, never on a radius set before or after construction.
    mem = SDM(storage="bits", item_width=1000, address_selection=np.arange(600), radius=10,
              placement="reallocation")
    assert mem.spread_ == 6
    mem.radius = 400
    assert mem.spread_ == 6
    nav = SDM(storage="numbers", number_dtype="uint8", item_width=5133,
              address_selection=np.arange(5120), radius=3, placement="reallocation")
    assert nav.spread_ == round(0.01 * 5120 * 255)  # 13,056 grey levels in all
    arm = SDM(storage="numbers", item_width=14, address_selection=np.arange(6), radius=10,
              placement="reallocation", value_range=(-255.0, 255.0))
    assert arm.spread_ == pytest.approx(0.01 * 6 * 510)


def test_copies_count_with_learn_radius_zero_even_for_a_repeated_datum():
    mem = SDM(storage="counters", item_width=16, radius=100, learn_radius=0, copies=3,
              placement="reallocation", spread=2, seed=4)
    datum = np.zeros(16, np.uint8)
    mem.write(datum)
    mem.write(datum)  # its copies lie 2 bits away: none within learning radius 0, 3 more
    assert mem.n_locations_ == 6 and list(mem.writes_) == [1] * 6


@pytest.mark.parametrize("kwargs, message", [
    (dict(learn_radius=-1), "learn_radius must be"),
    (dict(spread=2.5), "whole number"),
    (dict(spread=9), "at most the 8 address bits"),
])
def test_bad_learning_parameters_are_refused(kwargs, message):
    with pytest.raises(MemoryParameterError, match=message):
        SDM(storage="bits", item_width=8, radius=2, placement="reallocation", **kwargs)


def test_float_reallocation_needs_a_spread_or_a_range():
    with pytest.raises(MemoryParameterError, match="spread \\(or value_range"):
        SDM(storage="numbers", item_width=2, radius=1, placement="reallocation")
    assert SDM(storage="numbers", item_width=2, radius=1, placement="reallocation", spread=0.5).spread_ == 0.5


def test_save_and_load_keep_the_learning_radius(tmp_path):
    mem = SDM(storage="bits", item_width=8, radius=3, learn_radius=1, placement="reallocation", spread=2)
    mem.write(np.ones(8, np.uint8))
    mem.save(tmp_path / "m.sdm")
    back = SDM.load(tmp_path / "m.sdm")
    assert back.learn_radius == 1 and back.spread_ == 2 and back.radius == 3
