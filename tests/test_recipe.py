"""Recipe validation: one test per kind of mistake, plus expansion of variants and sweeps."""

from pathlib import Path

import pytest

from sdmtool.errors import RecipeError
from sdmtool.recipe.load import load_recipe

GOOD = """
name = "demo"
[dataset]
path = "../datasets/navigation"
[layout]
preset = "navigation"
[encoding]
name = "nbc"
[memory]
copies = 1
radius = "dynamic"
[protocol]
name = "navigation-replay"
"""


def write(tmp_path: Path, text: str, name: str = "r.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def problems(tmp_path: Path, text: str) -> str:
    with pytest.raises(RecipeError) as info:
        load_recipe(write(tmp_path, text))
    assert info.value.exit_code == 2
    return str(info.value)


def test_good_recipe_has_one_case_with_defaults(tmp_path):
    recipe = load_recipe(write(tmp_path, GOOD))
    assert [c.name for c in recipe.cases] == ["demo"]
    case = recipe.cases[0]
    assert case.memory.radius_factor == 1.2 and case.protocol.queries == 30
    assert case.storage == "bits"
    assert recipe.dataset_path(case) == (tmp_path / "../datasets/navigation").resolve()


# Three modes x copies 1 and 5, and a first variant that keeps that grid.
SWEEP = GOOD + """
[sweep]
"encoding.name" = ["nbc", "sum-code", "arithmetic"]
memory.copies = [1, 5]
[[variant]]
name = "a"
"""


def test_sweep_is_a_grid_and_variants_multiply_it(tmp_path):
    text = SWEEP + """[[variant]]
name = "b"
memory.radius = 12
"""
    recipe = load_recipe(write(tmp_path, text))
    assert len(recipe.cases) == 2 * 3 * 2
    names = [c.name for c in recipe.cases]
    assert "a_encoding=nbc_copies=1" in names and "b_encoding=arithmetic_copies=5" in names
    b = [c for c in recipe.cases if c.name.startswith("b_")]
    assert {c.memory.radius for c in b} == {12.0}
    arithmetic = [c for c in recipe.cases if c.encoding.name == "arithmetic"]
    assert {c.storage for c in arithmetic} == {"numbers"}


def test_a_variants_own_sweep_replaces_the_recipes_for_that_variant(tmp_path):
    text = SWEEP + """[[variant]]
name = "long"
sweep = { "encoding.name" = ["nbc", "arithmetic"] }
"""
    names = [c.name for c in load_recipe(write(tmp_path, text)).cases]
    assert len(names) == 3 * 2 + 2
    assert [n for n in names if n.startswith("long")] == ["long_encoding=nbc", "long_encoding=arithmetic"]
    bad = GOOD + '[[variant]]\nname = "a"\n[[variant]]\nname = "b"\nsweep = { "memory.copies" = [] }\n'
    assert "variant[1].sweep.memory.copies: expected a non-empty list of values" in problems(tmp_path, bad)


def test_unknown_key_gets_did_you_mean(tmp_path):
    text = GOOD.replace("copies = 1", "copis = 1")
    assert "memory.copis: unknown key (did you mean 'copies'?)" in problems(tmp_path, text)


def test_unknown_top_level_table(tmp_path):
    assert "protocl: unknown key (did you mean 'protocol'?)" in problems(tmp_path, GOOD + "[protocl]\n")


def test_wrong_type_names_path_expected_and_found(tmp_path):
    text = GOOD + "queries = 'many'\n"
    assert "protocol.queries: expected an integer, got 'many'" in problems(tmp_path, text)


def test_out_of_range(tmp_path):
    text = GOOD.replace("copies = 1", "copies = 0").replace("[protocol]", "[protocol]\nqueries = -3")
    found = problems(tmp_path, text)
    assert "memory.copies: expected a number >= 1, got 0" in found
    assert "protocol.queries: expected a number >= 1, got -3" in found
    assert "2 problems" in found  # every problem at once


def test_bad_choice_lists_the_choices(tmp_path):
    found = problems(tmp_path, GOOD.replace('name = "nbc"', 'name = "nbcc"'))
    assert "encoding.name: expected one of 'nbc', 'gray', 'optimised', 'sum-code' or 'arithmetic', got 'nbcc'" in found


def test_radius_must_be_number_or_dynamic(tmp_path):
    found = problems(tmp_path, GOOD.replace('radius = "dynamic"', 'radius = "dyn"'))
    assert "memory.radius: expected a number or one of 'dynamic', got 'dyn'" in found


def test_missing_required_key(tmp_path):
    found = problems(tmp_path, GOOD.replace('path = "../datasets/navigation"', ""))
    assert "dataset.path: expected a value (this key is required)" in found


def test_missing_table_for_protocol(tmp_path):
    text = GOOD.replace('[encoding]\nname = "nbc"\n', "")
    assert "protocol 'navigation-replay' needs the table(s) encoding" in problems(tmp_path, text)


def test_uniform_placement_needs_size(tmp_path):
    found = problems(tmp_path, GOOD.replace("copies = 1", 'copies = 1\nplacement = "uniform"'))
    assert "uniform placement needs 'n_locations'" in found


def test_sweep_values_must_be_lists_over_known_sections(tmp_path):
    found = problems(tmp_path, GOOD + '[sweep]\n"memory.copies" = 5\n"report.plots" = [true]\n')
    assert "sweep.memory.copies: expected a non-empty list of values, got 5" in found
    assert "sweep.report.plots: sweeps go over" in found


def test_sweep_value_errors_name_the_case(tmp_path):
    found = problems(tmp_path, GOOD + '[sweep]\n"memory.copies" = [1, 0]\n')
    assert "memory.copies: expected a number >= 1, got 0 (in case copies=0)" in found


def test_variants_need_distinct_names(tmp_path):
    found = problems(tmp_path, GOOD + '[[variant]]\nname = "x"\n[[variant]]\nname = "x"\n')
    assert "case name 'x' is produced twice" in found
    found = problems(tmp_path, GOOD + '[[variant]]\nname = "x"\n[[variant]]\nmemory.copies = 2\n')
    assert "variant[1].name: expected a string" in found


def test_layout_needs_preset_or_fields(tmp_path):
    found = problems(tmp_path, GOOD.replace('preset = "navigation"', ""))
    assert "give exactly one of 'preset' or 'fields'" in found


def test_not_toml_and_missing_file(tmp_path):
    assert "not valid TOML" in problems(tmp_path, "name = [unclosed")
    with pytest.raises(RecipeError, match="no such recipe file"):
        load_recipe(tmp_path / "nope.toml")


def test_case_digest_is_stable_and_changes_with_settings(tmp_path):
    a = load_recipe(write(tmp_path, GOOD)).cases[0]
    b = load_recipe(write(tmp_path, GOOD, "again.toml")).cases[0]
    c = load_recipe(write(tmp_path, GOOD.replace("copies = 1", "copies = 2"), "c.toml")).cases[0]
    assert a.digest() == b.digest() != c.digest()


def test_shipped_recipes_validate():
    recipes = sorted((Path(__file__).parent.parent / "recipes").rglob("*.toml"))
    assert recipes, "the repo ships recipes"
    for path in recipes:
        assert load_recipe(path).cases, path
    table4 = load_recipe(Path(__file__).parent.parent / "recipes" / "table4.toml")
    keys = {(c.protocol.name, c.encoding.name, c.memory.copies) for c in table4.cases}
    assert len(table4.cases) == 12 and len(keys) == 12


def test_storage_must_fit_the_encoding(tmp_path):
    found = problems(tmp_path, GOOD.replace("copies = 1", 'copies = 1\nstorage = "numbers"'))
    assert "memory.storage 'numbers' does not fit encoding 'nbc': expected bits or counters" in found
    text = GOOD.replace('name = "nbc"', 'name = "arithmetic"').replace("copies = 1", 'copies = 1\nstorage = "counters"')
    assert "expected numbers" in problems(tmp_path, text)


def test_radius_must_be_finite(tmp_path):
    assert "radius must be a finite number >= 0" in problems(tmp_path, GOOD.replace('radius = "dynamic"', "radius = nan"))


def test_encoding_problems_are_found_before_running(tmp_path):
    # Gray applies to integer fields; the manipulation joints are floats.
    text = GOOD.replace('preset = "navigation"', 'preset = "manipulation"').replace('name = "nbc"', 'name = "gray"')
    found = problems(tmp_path, text)
    assert found.count("\n") == 1 and "encoding: " in found and "j1" in found
    assert "unknown option" in problems(tmp_path, GOOD.replace('name = "nbc"', 'name = "nbc"\noptions = { foo = 1 }'))
