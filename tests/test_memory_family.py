"""The SDM family: Jaeckel's selected-coordinate and hyperplane designs and Karlsson's masks
beside Kanerva's.

Hand-computed tiny memories (which locations fire is plain from the table), each design's
activation probability at N = 10,000 against its own formula, reallocation and refusals.
"""

import math
from pathlib import Path

import numpy as np
import pytest

from sdmtool.errors import RecipeError
from sdmtool.memory import SDM, MemoryParameterError
from sdmtool.memory.activation import (
    DEFAULT_K,
    hamming_probability,
    hyperplane_probability,
    karlsson_activated,
    mask_groups,
    selected_probability,
)
from sdmtool.memory.activation_kernels import masked_scan_many, masked_scan_many_parallel
from sdmtool.recipe.load import load_recipe


def _pack(rows: np.ndarray) -> np.ndarray:
    rows = np.asarray(rows, dtype=np.uint8)
    words = (rows.shape[1] + 63) // 64
    packed = np.packbits(rows, axis=1, bitorder="little")
    out = np.zeros((rows.shape[0], words * 8), dtype=np.uint8)
    out[:, : packed.shape[1]] = packed
    return out.view(np.uint64)


def _tiny(design: str, width: int, coords: list[list[int]], values: list[list[int]],
          radius: int = 0, storage: str = "bits") -> SDM:
    """A uniform memory whose locations are set by hand: coordinates and their values."""
    mem = SDM(storage=storage, item_width=width, radius=radius, n_locations=len(coords),
              placement="uniform", seed=0, activation=design, activation_k=len(coords[0]),
              learn_radius=None)
    mask = np.zeros((len(coords), width), dtype=np.uint8)
    value = np.zeros_like(mask)
    for row, (c, v) in enumerate(zip(coords, values, strict=True)):
        mask[row, c] = 1
        value[row, c] = v
    mem._masks[:] = _pack(mask)
    mem._addresses[:] = _pack(value)
    return mem


CUE = np.array([1, 0, 1, 1, 0, 1, 0, 1], dtype=np.uint8)


def test_selected_coordinates_fire_only_where_every_chosen_bit_matches():
    # L0 wants bit0=1, bit1=0; L1 bit2=1, bit3=1; L2 bit0=0, bit7=1; L3 bit4=0, bit5=0.
    mem = _tiny("selected-coordinates", 8, [[0, 1], [2, 3], [0, 7], [4, 5]],
                [[1, 0], [1, 1], [0, 1], [0, 0]])
    np.testing.assert_array_equal(mem.distances(CUE), [0, 0, 1, 1])
    idx, _ = mem.activate(CUE)
    assert idx.tolist() == [0, 1]
    assert mem.activate(CUE, radius=1)[0].tolist() == [0, 1, 2, 3]
    item = np.array([0, 1, 1, 0, 0, 1, 1, 0], dtype=np.uint8)
    assert sorted(mem.write(item, cue=CUE).tolist()) == [0, 1]
    recall = mem.read(CUE)
    assert recall.n_activated == 2 and not recall.fallback
    np.testing.assert_array_equal(recall.data, item)
    np.testing.assert_array_equal(mem.writes_, [1, 1, 0, 0])


def test_hyperplane_fires_where_the_cue_has_ones_at_all_its_coordinates():
    # Cue ones at 0, 2, 3, 5, 7: L0 {0,2} and L2 {5,7} fire; L1 {1,3} misses 1; L3 {4,6} both.
    mem = _tiny("hyperplane", 8, [[0, 2], [1, 3], [5, 7], [4, 6]], [[1, 1]] * 4)
    np.testing.assert_array_equal(mem.distances(CUE), [0, 1, 0, 2])
    assert mem.activate(CUE)[0].tolist() == [0, 2]
    assert mem.activate(CUE, radius=1)[0].tolist() == [0, 2, 1]  # nearest first


def test_karlsson_fires_in_each_mask_the_pattern_the_cue_spells():
    # Two masks, {0, 1} and {2, 5}, each with its four patterns (pattern v: bit i of v at the
    # mask's i-th coordinate). CUE has (1, 0) on the first -> v = 1, (1, 1) on the second -> v = 3.
    patterns = [[0, 0], [1, 0], [0, 1], [1, 1]]
    mem = _tiny("karlsson", 8, [[0, 1]] * 4 + [[2, 5]] * 4, patterns * 2)
    np.testing.assert_array_equal(mem.distances(CUE), [1, 0, 2, 1, 2, 1, 1, 0])
    assert mem.activate(CUE)[0].tolist() == [1, 7]
    assert sorted(mem.activate(CUE, radius=1)[0].tolist()) == [0, 1, 3, 5, 6, 7]
    assert karlsson_activated(2, 0, 2) == 2 and karlsson_activated(2, 1, 2) == 6


def test_karlsson_layout_gives_every_pattern_of_each_mask_once():
    k, width = 4, 100
    values, masks = mask_groups(np.random.default_rng(5), 3 * 2 ** k, width, k)
    bits = lambda packed: np.unpackbits(packed.view(np.uint8), axis=1, bitorder="little")[:, :width]  # noqa: E731
    v, m = bits(values), bits(masks)
    for group in range(3):
        rows = slice(group * 2 ** k, (group + 1) * 2 ** k)
        coords = np.flatnonzero(m[rows][0])
        assert coords.size == k and (m[rows] == m[rows][0]).all()  # one mask per group
        assert not (v[rows] & ~m[rows]).any()  # values only on the mask
        spelled = (v[rows][:, coords] << np.arange(k)).sum(axis=1)
        assert spelled.tolist() == list(range(2 ** k))  # location g * 2^k + v spells v


@pytest.mark.parametrize("k, radius", [(10, 0), (10, 1), (6, 2)])
def test_karlsson_fires_the_same_count_for_every_cue(k, radius):
    # At N = 10,240 or more: Jaeckel's fraction, but exactly, cue by cue (no binomial spread).
    n = -(-N_LOCATIONS // 2 ** k) * 2 ** k
    mem = SDM(storage="bits", item_width=WIDTH, radius=radius, n_locations=n, placement="uniform",
              seed=k + radius, activation="karlsson", activation_k=k)
    cues = np.random.default_rng(k).integers(0, 2, (N_CUES, WIDTH), dtype=np.uint8)
    fired = (mem.distances_many(cues) <= radius).sum(axis=1)
    assert n >= 10_000 and (fired == karlsson_activated(k, radius, n // 2 ** k)).all()
    assert karlsson_activated(k, radius, n // 2 ** k) == pytest.approx(n * selected_probability(k, radius))


@pytest.mark.parametrize("design", ["selected-coordinates", "hyperplane"])
def test_counters_sum_what_each_cue_fires_by_hand(design, kernel_path):
    # Three cues, each firing a set of locations plain from the table; A is written where CUE
    # fires, B where CUE2 fires, so L1 holds A + B and every other location one of them.
    if design == "selected-coordinates":  # the same four locations as above
        coords, values = [[0, 1], [2, 3], [0, 7], [4, 5]], [[1, 0], [1, 1], [0, 1], [0, 0]]
        cue2 = np.array([0, 0, 1, 1, 0, 0, 0, 1], dtype=np.uint8)  # L0 misses bit 0: L1, L2, L3
        cue3 = np.array([0, 0, 1, 1, 0, 1, 0, 0], dtype=np.uint8)  # L0, L2, L3 miss one: L1
    else:  # CUE fires L0 {0,2} and L1 {3,5}
        coords, values = [[0, 2], [3, 5], [1, 3], [4, 6]], [[1, 1]] * 4
        cue2 = np.array([0, 1, 0, 1, 1, 1, 1, 0], dtype=np.uint8)  # L1, L2, L3
        cue3 = np.array([0, 0, 0, 1, 0, 1, 0, 0], dtype=np.uint8)  # L1 only
    mem = _tiny(design, 8, coords, values, storage="counters")
    a = np.array([1, 1, 0, 0, 1, 0, 1, 0], dtype=np.uint8)
    b = np.array([1, 0, 1, 0, 0, 1, 1, 0], dtype=np.uint8)
    assert sorted(mem.write(a, cue=CUE).tolist()) == [0, 1]
    assert sorted(mem.write(b, cue=cue2).tolist()) == [1, 2, 3]
    counters = mem.contents_
    pm = {0: -1, 1: 1}
    np.testing.assert_array_equal(counters[1], [pm[x] + pm[y] for x, y in zip(a, b, strict=True)])
    np.testing.assert_array_equal(counters[0], [pm[x] for x in a])
    one, two, three = mem.read_many(np.stack([CUE, cue2, cue3]))
    assert (one.n_activated, two.n_activated, three.n_activated) == (2, 3, 1)
    np.testing.assert_array_equal(one.data, a)    # 2A + B: A's sign everywhere
    np.testing.assert_array_equal(two.data, b)    # A + 3B: B's sign everywhere
    # A + B alone: A where A and B agree, the seeded tie bit where they cancel to 0.
    np.testing.assert_array_equal(three.data, np.where(a == b, a, mem.tie_bits_))


def test_selected_coordinates_across_word_boundaries_and_batches():
    width = 130  # three words: coordinates 63, 64 and 129 sit on the edges
    coords = [[3, 64, 129], [63, 64, 65], [0, 100, 129]]
    values = [[1, 0, 1], [1, 1, 1], [0, 0, 0]]
    mem = _tiny("selected-coordinates", width, coords, values)
    cues = np.zeros((5, width), dtype=np.uint8)
    cues[0, [3, 129]] = 1                 # L0 exactly; L1 misses 3; L2 misses 129
    cues[1, [63, 64, 65]] = 1             # L1 exactly; L0 misses 3, 64, 129; L2 matches all zeros
    cues[3, [3, 63, 64, 65, 129]] = 1     # L0 misses 64; L1 exactly; L2 misses 129
    expected = [[0, 3, 1], [3, 0, 0], [2, 3, 0], [1, 0, 1], [2, 3, 0]]
    np.testing.assert_array_equal(mem.distances_many(cues), expected)


@pytest.mark.parametrize("n_queries", [1, 3, 4, 9])
def test_masked_kernels_match_numpy(n_queries):
    rng = np.random.default_rng(n_queries)
    values = rng.integers(0, 2**63, (70, 5), dtype=np.uint64)
    masks = rng.integers(0, 2**63, (70, 5), dtype=np.uint64)
    queries = rng.integers(0, 2**63, (n_queries, 5), dtype=np.uint64)
    x = (queries[:, None, :] ^ values[None]) & masks[None]
    expected = np.unpackbits(x.view(np.uint8), axis=-1).reshape(n_queries, 70, -1).sum(-1)
    for scan in (masked_scan_many, masked_scan_many_parallel):
        out = np.empty((n_queries, 70), dtype=np.int64)
        scan(values, masks, queries, out)
        np.testing.assert_array_equal(out, expected)


# ----------------------------------------------------------------- theory at N = 10,000

N_LOCATIONS, WIDTH, N_CUES = 10_000, 1000, 40


def _measured_fraction(design: str, k: int | None, radius: int, cues: np.ndarray) -> float:
    mem = SDM(storage="bits", item_width=WIDTH, radius=radius, n_locations=N_LOCATIONS,
              placement="uniform", seed=k or radius, activation=design, activation_k=k)
    return float(np.mean(mem.distances_many(cues) <= radius))


def _within_3_se(measured: float, p: float) -> None:
    # Given a cue, each uniform location fires independently with probability p.
    se = math.sqrt(p * (1 - p) / (N_LOCATIONS * N_CUES))
    assert abs(measured - p) <= 3 * se, (measured, p, se)


@pytest.mark.parametrize("k, radius", [(6, 0), (8, 0), (10, 0), (8, 1), (10, 2)])
def test_selected_coordinates_activation_is_binomial_in_k(k, radius):
    cues = np.random.default_rng(k).integers(0, 2, (N_CUES, WIDTH), dtype=np.uint8)
    p = selected_probability(k, radius)
    assert selected_probability(k, 0) == 2.0 ** -k
    _within_3_se(_measured_fraction("selected-coordinates", k, radius, cues), p)


def test_selected_values_are_fair_coins_whatever_the_cue():
    # An all-zero cue fires a location only where all k values are 0: 2^-k with fair values.
    cues = np.zeros((N_CUES, WIDTH), dtype=np.uint8)
    _within_3_se(_measured_fraction("selected-coordinates", 8, 0, cues), 2.0 ** -8)


@pytest.mark.parametrize("k, radius, ones", [(2, 0, 100), (3, 0, 100), (3, 0, 300), (3, 1, 100)])
def test_hyperplane_activation_is_hypergeometric(k, radius, ones):
    rng = np.random.default_rng(ones + k)
    cues = np.zeros((N_CUES, WIDTH), dtype=np.uint8)
    for cue in cues:
        cue[rng.choice(WIDTH, ones, replace=False)] = 1
    p = hyperplane_probability(WIDTH, ones, k, radius)
    if radius == 0:
        assert p == pytest.approx(math.comb(ones, k) / math.comb(WIDTH, k))
    _within_3_se(_measured_fraction("hyperplane", k, radius, cues), p)


@pytest.mark.parametrize("radius", [451, 470])
def test_hamming_activation_at_ten_thousand_locations(radius):
    cues = np.random.default_rng(radius).integers(0, 2, (N_CUES, WIDTH), dtype=np.uint8)
    _within_3_se(_measured_fraction("hamming", None, radius, cues), hamming_probability(WIDTH, radius))


def test_formulas_by_hand():
    assert selected_probability(3, 1) == pytest.approx(4 / 8)       # (1 + 3) / 2^3
    assert hyperplane_probability(4, 2, 2, 0) == pytest.approx(1 / 6)  # one pair of six
    assert hyperplane_probability(4, 2, 2, 1) == pytest.approx(5 / 6)  # all but the zeros' pair
    assert hamming_probability(4, 1) == pytest.approx(5 / 16)


# ------------------------------------------------------------ placement and refusals

@pytest.mark.parametrize("design", ["selected-coordinates", "hyperplane"])
@pytest.mark.parametrize("storage", ["bits", "counters"])
def test_reallocated_copies_fire_for_their_datum(design, storage):
    rng = np.random.default_rng(3)
    items = rng.integers(0, 2, (12, 512), dtype=np.uint8)
    mem = SDM(storage=storage, item_width=512, radius=0, placement="reallocation", copies=3,
              seed=2, activation=design, activation_k=20, learn_radius=0)
    mem.write_many(items)
    assert mem.n_locations_ == 36  # 20 coordinates: another datum fires a copy with p = 2^-20
    for item in items:
        idx, dist = mem.activate(item)
        assert idx.size == 3 and dist.max() == 0
    masks = mem.masks_
    assert (masks.sum(axis=1) == 20).all()
    if design == "hyperplane":  # its coordinates sit on the datum's ones, values all 1
        np.testing.assert_array_equal(mem.addresses_, masks)
    recalls = mem.read_many(items)
    for item, recall in zip(items, recalls, strict=True):
        np.testing.assert_array_equal(recall.data, item)


def test_reallocation_spread_counts_mismatched_coordinates():
    item = np.random.default_rng(0).integers(0, 2, 300, dtype=np.uint8)
    mem = SDM(storage="bits", item_width=300, radius=0, placement="reallocation", copies=4,
              seed=1, activation="selected-coordinates", activation_k=10, spread=2)
    mem.write(item)
    np.testing.assert_array_equal(mem.distances(item), [2, 2, 2, 2])


def test_save_and_load_keep_the_design(tmp_path):
    rng = np.random.default_rng(1)
    items = rng.integers(0, 2, (20, 200), dtype=np.uint8)
    mem = SDM(storage="counters", item_width=200, radius=1, n_locations=3000, seed=4,
              activation="selected-coordinates", activation_k=6, learn_radius=None)
    mem.write_many(items)
    mem.save(tmp_path / "m.sdm")
    back = SDM.load(tmp_path / "m.sdm")
    assert back.activation == "selected-coordinates" and back.activation_k_ == 6
    np.testing.assert_array_equal(back.distances_many(items), mem.distances_many(items))
    np.testing.assert_array_equal(back.read(items[0]).data, mem.read(items[0]).data)


@pytest.mark.parametrize("kwargs, words", [
    ({"storage": "numbers", "number_dtype": "uint8", "activation": "hyperplane"}, "numbers storage"),
    ({"storage": "bits", "activation": "hamming", "activation_k": 4}, "activation_k applies"),
    ({"storage": "bits", "activation": "selected-coordinates", "activation_k": 65}, "[1, 64]"),
    ({"storage": "bits", "activation": "selected-coordinates", "activation_k": 4, "spread": 5}, "at most activation_k"),
    ({"storage": "bits", "activation": "kanerva"}, "must be one of"),
    ({"storage": "bits", "activation": "karlsson", "activation_k": 4}, "expected placement 'uniform'"),
])
def test_combinations_that_make_no_sense_are_refused(kwargs, words):
    with pytest.raises(MemoryParameterError, match=None) as info:
        SDM(item_width=64, radius=0, placement="reallocation", **kwargs)
    assert words in str(info.value)


@pytest.mark.parametrize("k, n, words", [(4, 24, "positive multiple of 16, got 24"), (4, 8, "multiple of 16"),
                                         (21, 2 ** 21, "activation_k <= 20")])
def test_karlsson_needs_whole_masks(k, n, words):
    with pytest.raises(MemoryParameterError) as info:
        SDM(storage="bits", item_width=64, radius=0, placement="uniform", n_locations=n,
            activation="karlsson", activation_k=k)
    assert words in str(info.value)


RECIPE = """
name = "r"
[dataset]
path = "nowhere"
[layout]
preset = "navigation"
[encoding]
name = "{encoding}"
[memory]
activation = "{activation}"
{extra}
[protocol]
name = "navigation-replay"
"""


def refused(tmp_path: Path, encoding: str, activation: str, extra: str = "") -> RecipeError:
    """The error loading RECIPE with these parts raises: the tests below differ only in the parts
    and in what the message must say."""
    path = tmp_path / "r.toml"
    path.write_text(RECIPE.format(encoding=encoding, activation=activation, extra=extra))
    with pytest.raises(RecipeError) as info:
        load_recipe(path)
    return info.value


def test_recipe_refuses_jaeckel_designs_on_arithmetic_numbers(tmp_path):
    error = refused(tmp_path, "arithmetic", "selected-coordinates")
    assert error.exit_code == 2
    assert "memory.activation: 'selected-coordinates' matches address bits" in str(error)


def test_recipe_refuses_activation_k_with_hamming(tmp_path):
    assert "activation_k applies to activation" in str(refused(tmp_path, "nbc", "hamming", "activation_k = 5"))


def test_recipe_refuses_a_spread_beyond_the_selected_coordinates(tmp_path):
    assert "expected at most activation_k = 3, got 4" in str(refused(tmp_path, "nbc", "hyperplane", "spread = 4"))
    assert DEFAULT_K == {"selected-coordinates": 10, "hyperplane": 3, "karlsson": 10}  # Jaeckel's examples


def test_recipe_refuses_karlsson_without_whole_masks(tmp_path):
    assert "expected placement 'uniform', got 'reallocation'" in str(refused(tmp_path, "nbc", "karlsson"))
    error = refused(tmp_path, "nbc", "karlsson", 'placement = "uniform"\nn_locations = 1000')
    assert error.exit_code == 2 and "n_locations a positive multiple of 1024, got 1000" in str(error)


def test_family_benchmark_times_every_design_on_every_path(monkeypatch, capsys):
    # The benchmark at a toy size: it must run on every kernel path and record what it printed.
    from benchmarks import bench_family
    from sdmtool.memory import kernels

    for name, value in {"WIDTH": 200, "LOCATIONS": 300, "ITEMS": 5, "BATCH": 6, "ROUNDS": 1}.items():
        monkeypatch.setattr(bench_family, name, value)
    monkeypatch.setattr(bench_family, "DESIGNS", (("hamming", None, 90), ("selected-coordinates", 4, 0),
                                                  ("hyperplane", 2, 0), ("karlsson", 3, 0)))
    before, results = kernels.PATH, {}
    bench_family.run(results)
    assert kernels.PATH == before  # the process's own path is put back
    paths = results["family"]["paths"]
    assert list(paths) == ["auto", *kernels.PATHS]
    for per_design in paths.values():
        assert set(per_design) == {"hamming", "selected-coordinates", "hyperplane", "karlsson"}
        assert all(f["single_ms"] > 0 and f["batch64_ms"] > 0 for f in per_design.values())
    out = capsys.readouterr().out
    assert out.count("hyperplane") == out.count("karlsson") == 1 + len(kernels.PATHS)
    assert results["family"]["paths"]["auto"]["karlsson"]["mean_activated"] == 10  # one per whole mask
