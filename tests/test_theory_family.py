"""The theory checks (experiments/theory.py) and the family and theory reports.

Formulas against brute force on small spaces, the checks on a small recipe, and the CLI from a
recipe to the report files (happy path and the recipe error path).
"""

import itertools
import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from sdmtool.cli import main
from sdmtool.experiments.theory import (
    both_within,
    partial_cues,
    predicted_bit_errors,
)
from sdmtool.memory.activation import hamming_probability


def test_both_within_counts_the_shared_ball_by_brute_force():
    width, radius, d = 10, 3, 4
    x = np.zeros(width, dtype=np.uint8)
    y = x.copy()
    y[:d] = 1
    hits = 0
    for bits in itertools.product((0, 1), repeat=width):
        z = np.array(bits, dtype=np.uint8)
        hits += int(np.count_nonzero(z != x) <= radius and np.count_nonzero(z != y) <= radius)
    assert both_within(width, radius, d) == pytest.approx(hits / 2**width)
    assert both_within(width, radius, 0) == pytest.approx(hamming_probability(width, radius))


def test_one_item_errs_only_where_no_location_is_shared():
    # No other item: no noise; a bit is wrong (a tie, 1/2) only when the two balls share nothing.
    width, n, radius, d = 100, 500, 40, 20
    p2 = both_within(width, radius, d)
    assert predicted_bit_errors(width, n, radius, 1, d) == pytest.approx(0.5 * (1 - p2) ** n)


def test_prediction_grows_with_noise_and_load():
    by_noise = [predicted_bit_errors(1000, 10_000, 451, 100, d) for d in (0, 100, 200, 300)]
    by_load = [predicted_bit_errors(1000, 10_000, 451, t, 100) for t in (10, 100, 1000)]
    assert all(a < b for a, b in zip(by_noise, by_noise[1:], strict=False))
    assert all(a < b for a, b in zip(by_load, by_load[1:], strict=False))
    assert by_noise[-1] < 0.5


def test_partial_cues_keep_the_known_share_and_randomise_the_rest():
    rng = np.random.default_rng(0)
    items = rng.integers(0, 2, (200, 1000), dtype=np.uint8)
    cues = partial_cues(np.random.default_rng(1), items, 0.2)
    distance = np.count_nonzero(cues != items, axis=1)
    # 800 bits drawn at random: each wrong with probability 1/2 -> mean 400, sd sqrt(200).
    assert abs(distance.mean() - 400) <= 3 * math.sqrt(200 / 200)
    assert distance.max() <= 800


THEORY = """
name = "th"
[protocol]
name = "theory-activation"
dimensions = [256]
queries = 10
n_locations = 500
seed = 3
[protocol.theory]
checks = ["activation", "designs", "recall-noise", "capacity", "partial-cue"]
width = 256
n_locations = 10000
queries = 20
selected_k = [6]
hyperplane_k = [2]
hyperplane_ones = 40
radius = 112
noise_bits = [0, 20]
items = 20
stored_items = [5, 20]
capacity_noise_bits = 20
partial_locations = [2000]
partial_radii = [118]
partial_items = [1, 5]
partial_trials = 10
iterations = 3
"""


def test_theory_recipe_runs_and_reports(tmp_path):
    recipe = tmp_path / "th.toml"
    recipe.write_text(THEORY)
    cli = CliRunner()
    assert cli.invoke(main, ["run", str(recipe), "--out", str(tmp_path / "r"), "-q", "-j", "1"]).exit_code == 0
    out = tmp_path / "reports"
    result = cli.invoke(main, ["report", str(tmp_path / "r" / "th"), "--out", str(out), "--format", "md,csv"])
    assert result.exit_code == 0, result.output
    for stem in ("theory_designs", "theory_recall_noise", "theory_capacity", "theory_partial_cue"):
        assert (out / f"{stem}.md").exists() and (out / f"{stem}.csv").exists()
    designs = (out / "theory_designs.md").read_text()
    assert "Within tolerance: 8 of 8" in designs  # hamming, selected, hyperplane, karlsson x 2 each
    first = (out / "theory_partial_cue.csv").read_bytes()
    # Same recipe, same numbers: a second run into another folder reports the same bytes.
    assert cli.invoke(main, ["run", str(recipe), "--out", str(tmp_path / "r2"), "-q", "-j", "1"]).exit_code == 0
    cli.invoke(main, ["report", str(tmp_path / "r2" / "th"), "--out", str(tmp_path / "rep2"), "--format", "csv"])
    assert (tmp_path / "rep2" / "theory_partial_cue.csv").read_bytes() == first


def test_theory_key_typo_is_a_recipe_error(tmp_path):
    recipe = tmp_path / "th.toml"
    recipe.write_text(THEORY.replace("partial_trials", "partial_trails"))
    result = CliRunner().invoke(main, ["run", str(recipe), "--out", str(tmp_path / "r")])
    assert result.exit_code == 2
    assert "protocol.theory.partial_trails: unknown key (did you mean 'partial_trials'?)" in result.output
    assert not (tmp_path / "r").exists()


FAMILY = """
name = "fam"
[memory]
placement = "reallocation"
learn_radius = 0
[report]
table = "family"
plots = false
[encoding]
name = "nbc"
[[variant]]
name = "nav-hamming"
dataset = {{ path = "{nav}" }}
layout = {{ preset = "navigation", image_size = [20, 16] }}
memory = {{ radius = "dynamic" }}
protocol = {{ name = "navigation-replay", queries = 5 }}
[[variant]]
name = "nav-selected"
dataset = {{ path = "{nav}" }}
layout = {{ preset = "navigation", image_size = [20, 16] }}
memory = {{ activation = "selected-coordinates", radius = 0 }}
protocol = {{ name = "navigation-replay", queries = 5 }}
[[variant]]
name = "arm-kanerva"
dataset = {{ path = "{arm}" }}
layout = {{ preset = "manipulation" }}
memory = {{ placement = "uniform", n_locations = 300, storage = "counters", radius = 161, learn_radius = "read" }}
protocol = {{ name = "manipulation-closed-loop", queries = 5 }}
[[variant]]
name = "arm-shared"
dataset = {{ path = "{arm}" }}
layout = {{ preset = "manipulation" }}
memory = {{ radius = 10, learn_radius = "read", spread = 5 }}
protocol = {{ name = "manipulation-closed-loop", queries = 5 }}
[[variant]]
name = "arm-hyperplane"
dataset = {{ path = "{arm}" }}
layout = {{ preset = "manipulation" }}
memory = {{ activation = "hyperplane", radius = 0, copies = 2 }}
protocol = {{ name = "manipulation-closed-loop", queries = 5 }}
"""


def test_family_recipe_gets_its_own_table(tmp_path, data_dir):
    recipe = tmp_path / "fam.toml"
    recipe.write_text(FAMILY.format(nav=data_dir / "nav", arm=data_dir / "arm"))
    cli = CliRunner()
    ran = cli.invoke(main, ["run", str(recipe), "--out", str(tmp_path / "r"), "-q", "-j", "1"])
    assert ran.exit_code == 0, ran.output
    out = tmp_path / "reports"
    result = cli.invoke(main, ["report", str(tmp_path / "r" / "fam"), "--out", str(out), "--format", "md,csv"])
    assert result.exit_code == 0, result.output
    assert not (out / "family.tex").exists() and not (out / "findings.md").exists()
    import pandas as pd

    table = pd.read_csv(out / "family.csv")
    # Sorted by domain, copies, mode, design, learning: Kanerva's original (uniform locations)
    # first, Ratitch and Precup's sharing after the copies of their own.
    assert table["design"].tolist() == ["hamming", "hamming", "hyperplane", "hamming", "selected-coordinates"]
    assert table["learning"].tolist() == ["all within radius", "shared", "own copies", "own copies", "own copies"]
    assert table["placement"].tolist()[:2] == ["uniform", "reallocation"]
    assert table["hard_locations"].iloc[0] == 300
    assert table["k"].fillna(0).astype(int).tolist() == [0, 0, 3, 0, 10]
    arm = json.loads((tmp_path / "r" / "fam" / "arm-hyperplane.json").read_text())["metrics"]
    # Jaeckel's designs compare two rows (mask, values) of the address's words per location.
    words = arm["hard_locations"] * 2 * math.ceil(arm["address_width"] / 64)
    assert table.iloc[2]["address_words_per_read"] == words
    nav = json.loads((tmp_path / "r" / "fam" / "nav-hamming.json").read_text())["metrics"]
    assert table.iloc[3]["address_words_per_read"] == nav["hard_locations"] * math.ceil(nav["address_width"] / 64)
    md = (out / "family.md").read_text()
    assert "loop steps of" in md and "hamming (shared) " in md
    assert "hamming (Kanerva's original: uniform locations) " in md


def test_family_recipe_gives_kanerva_his_own_radius():
    # Kanerva's original rows use his rule, not a radius fitted to the data: the radius whose
    # P(Binomial(D, 1/2) <= r) is nearest 0.1 % for the mode's address width D (the widths the
    # dry run shows: 6 joints and 64 x 80 pixels under nbc and sum-code, the joints over their
    # learnt ranges at the paper's unit in sum-code).
    from pathlib import Path

    from sdmtool.memory.activation import hamming_probability
    from sdmtool.recipe.load import load_recipe

    widths = {("navigation-replay", "nbc"): 40_960, ("navigation-replay", "sum-code"): 81_920,
              ("manipulation-closed-loop", "nbc"): 384, ("manipulation-closed-loop", "sum-code"): 3_766}
    recipe = load_recipe(Path(__file__).resolve().parents[1] / "recipes" / "family.toml")
    kanerva = [c for c in recipe.cases if c.memory.placement == "uniform" and c.memory.activation == "hamming"]
    assert len(kanerva) == 4
    for case in kanerva:
        width = widths[(case.protocol.name, case.encoding.name)]
        centre = width // 2 - int(1.545 * math.sqrt(width))
        rule = min(range(centre - 30, centre + 30), key=lambda r: abs(hamming_probability(width, r) - 0.001))
        assert case.memory.radius == rule, (case.name, case.memory.radius, rule)
        assert case.memory.storage == "counters" and case.memory.learn_radius == "read"
        assert case.memory.n_locations == 10_000


def test_recall_is_scored_as_kanerva_reads_where_nothing_written_fires():
    # Radius 0 at 50 uniform locations: a cue fires no written location, so our memory falls back
    # to the nearest one (the item's own: exact) while Kanerva's sums nothing and gives its tie bits.
    from sdmtool.experiments.theory import _kanerva_memory, _recall_row

    memory = _kanerva_memory(64, 50, 0, seed=4)
    item = np.random.default_rng(4).integers(0, 2, (1, 64), dtype=np.uint8)
    memory.write_many(item)
    row = _recall_row(memory, item, item, noise=0, n_items=1)
    assert row["reads_from_nearest"] == 1 and row["measured_with_fallback"] == 0 and row["exact_recall"] == 1
    assert row["measured_bit_errors"] == np.count_nonzero(memory.tie_bits_ != item[0]) / 64 > 0
