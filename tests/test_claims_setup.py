"""Claims about the memory a case learns and the figures a run sums, against answers worked out by
hand: each datum gets `copies` locations of its own where the reading radius is fixed, Ratitch and
Precup's sharing (`learn_radius = "read"`) gives the count of locations a greedy pass predicts,
reads from the nearest location add up over the test runs, and the dry run's `footprint_mb` is the
estimate's.

Breaks each test was seen to catch (issue 25): the memory learnt once per case learning with the
reading radius (experiments/setup.py `CaseMemory`); the learning radius None read as 0
(memory/sdm.py); reads from the nearest averaged over runs (experiments/navigation.py);
`footprint_mb` 1000x too large (runner.py).
"""

import numpy as np
import pytest
from fixtures_datasets import write_recipe_file
from recipe_texts import ONE_AND_FIVE_COPIES, arm_text, nav_text

from sdmtool.dataset import load_dataset
from sdmtool.experiments.setup import CaseMemory, run_records
from sdmtool.memory import SDM
from sdmtool.recipe.case_layout import build_codec
from sdmtool.recipe.load import load_recipe
from sdmtool.runs import runner

NAV = nav_text("claims", "{memory}")


def hamming(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(len(a), len(b)) Hamming distances of 0/1 rows, by numpy alone."""
    return (a[:, None, :] != b[None, :, :]).sum(axis=2)


def nav_case(tmp_path, data_dir, memory: str):
    """(metrics of the replay, the case, its codec, each run's encoded items)."""
    tmp_path.mkdir(exist_ok=True)
    recipe = load_recipe(write_recipe_file(tmp_path, NAV.format(nav=data_dir / "nav", memory=memory)))
    (p,) = runner.plan(recipe, tmp_path / "r")
    metrics, _ = runner.execute_case(p.payload())
    case = recipe.cases[0]
    codec = build_codec(case)
    items = [codec.encode(run_records(s, k, "navigation")) for k, s in enumerate(load_dataset(data_dir / "nav").sequences)]
    return metrics, case, codec, items


# ------------------------------------------------- each datum's copies, with a fixed radius


@pytest.mark.parametrize("copies", [1, 3])
def test_a_fixed_reading_radius_still_gives_each_datum_copies_locations_of_its_own(tmp_path, data_dir, copies):
    # A reading radius as wide as the whole address (20 x 16 pixels x 8 bits): had learning used
    # it, every view after the first would land in the first view's locations. With the learning
    # radius at its default 0, each of the 12 views gets `copies` locations, each written once and
    # exactly `spread` (7) bits from its view's address.
    metrics, case, codec, items = nav_case(tmp_path, data_dir, f"copies = {copies}\nspread = 7\nradius = 2560")
    learnt = items[0]
    assert [r["hard_locations"] for r in metrics["runs"]] == [12 * copies] * 2
    assert metrics["hard_locations"] == 12 * copies
    memory = CaseMemory(case, codec, learnt)._learnt
    assert memory.n_locations_ == 12 * copies and np.all(memory.writes_ == 1)
    contents, views = memory.contents_, learnt[:, codec.address_selection]
    for k, item in enumerate(learnt):
        own = np.flatnonzero((contents == item).all(axis=1))
        assert len(own) == copies, k
        assert np.all(hamming(memory.addresses_[own], views[k: k + 1])[:, 0] == 7)


def test_manipulation_with_fixed_radii_holds_items_times_copies_locations(tmp_path, data_dir):
    # Table IV's manipulation rows: radius 10 (1 copy) and 15 (5 copies), spread 5, learning radius 0.
    # The 40-frame trajectory gives 39 items (address = joints at n - 1, data = item n).
    text = arm_text("arm", "spread = 5", "queries = 5", "arithmetic", ONE_AND_FIVE_COPIES).format(arm=data_dir / "arm")
    planned = runner.plan(load_recipe(write_recipe_file(tmp_path, text)), tmp_path / "r")
    found = {p.case.name: runner.execute_case(p.payload())[0]["hard_locations"] for p in planned}
    assert found == {"one": 39, "five": 39 * 5}


# -------------------------------------------- Ratitch and Precup's sharing: learn_radius "read"


def test_read_sharing_in_a_hand_made_memory():
    # 16-bit items, one copy each, copies placed at the datum itself (spread 0), radius 3.
    # a = 0; b = a with 2 bits set (within 3 of a's location: shares it); c = 10 bits set (a new
    # location); d = c with one more bit (within 3 of c's: shares it); e = 6 bits set (4 from c, 6
    # from a: a new one). So 3 locations: a's (holding a, b), c's (c, d) and e's.
    def bits(ones: list[int]) -> np.ndarray:
        v = np.zeros(16, np.uint8)
        v[ones] = 1
        return v

    a, b, c = bits([]), bits([0, 1]), bits(list(range(10)))
    d, e = bits([*range(10), 15]), bits(list(range(6)))
    items = np.stack([a, b, c, d, e])
    shared = SDM(storage="bits", item_width=16, radius=3, learn_radius=None, copies=1, placement="reallocation", spread=0)
    shared.write_many(items)
    assert shared.n_locations_ == 3
    np.testing.assert_array_equal(shared.addresses_, np.stack([a, c, e]))
    np.testing.assert_array_equal(shared.writes_, [2, 2, 1])
    # Two copies: b finds a's two locations within 3, d finds c's; still no location of their own.
    two = SDM(storage="bits", item_width=16, radius=3, learn_radius=None, copies=2, placement="reallocation", spread=0)
    two.write_many(items)
    assert two.n_locations_ == 6 and list(two.writes_) == [2, 2, 2, 2, 1, 1]
    # The learning radius 0: every datum its own location, whatever the reading radius.
    own = SDM(storage="bits", item_width=16, radius=3, learn_radius=0, copies=2, placement="reallocation", spread=0)
    own.write_many(items)
    assert own.n_locations_ == 10


def test_read_sharing_through_a_recipe_counts_the_locations_a_greedy_pass_predicts(tmp_path, data_dir):
    # learn_radius = "read" with a fixed radius: a view makes a location of its own only when no
    # location made so far lies within the radius (spread 0: a location sits at its view's address).
    probe = nav_case(tmp_path / "probe", data_dir, "copies = 1\nspread = 0\nradius = 0")
    views = probe[3][0][:, probe[2].address_selection]
    between = hamming(views, views)
    radius = int(np.median(between[np.triu_indices(len(views), 1)]))
    leaders: list[int] = []
    for k in range(len(views)):
        if not any(between[k, j] <= radius for j in leaders):
            leaders.append(k)
    assert 1 < len(leaders) < len(views)  # sharing happens, and not all in one location
    metrics, *_ = nav_case(tmp_path, data_dir, f'copies = 1\nspread = 0\nradius = {radius}\nlearn_radius = "read"')
    assert [r["hard_locations"] for r in metrics["runs"]] == [len(leaders)] * 2


# ----------------------------------------------------------- sums over the test runs


def test_reads_from_the_nearest_location_are_summed_over_the_test_runs(tmp_path, data_dir):
    # One copy at each view's address (spread 0, learning radius 0): a frame reads from the nearest
    # location exactly when no learnt view lies within the fixed radius. A radius between the two
    # runs' noise levels gives them different, non-zero counts.
    probe = nav_case(tmp_path / "probe", data_dir, "copies = 1\nspread = 0\nradius = 0")
    _, _, codec, items = probe
    learnt = items[0][:, codec.address_selection]
    nearest = [hamming(run[:, codec.address_selection], learnt).min(axis=1) for run in items[1:]]
    radius = int(np.median(nearest[0]))
    expected = [int((d > radius).sum()) for d in nearest]
    assert 0 < expected[0] < expected[1]
    metrics, *_ = nav_case(tmp_path, data_dir, f"copies = 1\nspread = 0\nradius = {radius}")
    assert [r["frames_read_from_nearest"] for r in metrics["runs"]] == expected
    assert metrics["frames_read_from_nearest"] == sum(expected)


# ---------------------------------------------------------------- the dry run's figure


def test_the_dry_runs_footprint_is_the_estimate_in_megabytes(tmp_path, data_dir):
    text = NAV.format(nav=data_dir / "nav", memory="copies = 5")
    planned = runner.plan(load_recipe(write_recipe_file(tmp_path, text)), tmp_path / "r")
    (row,) = runner.describe(planned)
    size = runner.estimate(planned[0])
    assert size.hard_locations == 12 * 5  # views x copies, reallocation's bound
    assert row["hard_locations"] == 60
    assert row["footprint_mb"] == round(size.total / 1e6, 1)
    # The process alone (256 MiB) is most of this small case: a few hundred MB, not GB or kB.
    assert 256 * 2**20 / 1e6 < row["footprint_mb"] < 1000
