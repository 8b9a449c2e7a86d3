"""Recipes the fuzz suite found crashing `sdmtool run --dry-run`: each is now a recipe error (exit 2)
saying which key is wrong, never a traceback."""

from __future__ import annotations

import pytest
from click.testing import CliRunner

from sdmtool.cli import main

NAV = """
[dataset]
path = "{nav}"
learn = "learn"
[encoding]
name = "{encoding}"
[protocol]
name = "navigation-replay"
"""
ARM = NAV.replace("navigation-replay", "manipulation-closed-loop").replace("{nav}", "{arm}")
FIELDS = '[layout]\nfields = [{{ name = "j1", dtype = "{dtype}", {spec}, role = "address" }}, {{ name = "i", dtype = "int32" }}]\n'

# The two width cases name a dataset that does not exist yet, so the item's own size is what is
# refused (against a real dataset, its image size or field shape would be refused first).
LATER = {"{nav}": "not-ingested-yet", "{arm}": "not-ingested-yet"}
CASES = {
    "an image too large to encode": (NAV.replace("{nav}", LATER["{nav}"]) + '[layout]\npreset = "navigation"\nimage_size = [1000000000, 1000000000]\n', "nbc",
                                     "would be 8,000,000,000,000,000,104 bits wide under nbc; at most 67,108,864 fit"),
    "a field too large to encode": (ARM.replace("{arm}", LATER["{arm}"]) + FIELDS.format(dtype="float64", spec="shape = [1000000000, 1000000000]"), "arithmetic",
                                    "numbers wide under arithmetic; at most 67,108,864 fit"),
    "a sum-code finer than any item": (ARM + FIELDS.format(dtype="float64", spec="range = [0, 1e308], resolution = 1e-308"), "sum-code",
                                       "needs inf bits per element; expected at most 67,108,864 (a coarser resolution)"),
    "an infinite integer range": (ARM + FIELDS.format(dtype="int32", spec="range = [0, inf]"), "nbc",
                                  "range of a int32 field must be integers within"),
    "a swept key under a value": (NAV + '[layout]\npreset = "navigation"\nimage_size = [20, 16]\n[sweep]\n"encoding.name.x" = [1, 2]\n', "nbc",
                                  "sweep.encoding.name.x: encoding.name is 'nbc', not a table, so it cannot be swept"),
    "a variant named by a number": (NAV + '[layout]\npreset = "navigation"\nimage_size = [20, 16]\n[[variant]]\nname = 1.5\n', "nbc",
                                    "variant[0].name: expected a string naming the variant, got 1.5"),
    "a dataset path with a NUL byte": (NAV.replace('path = "{nav}"', 'path = "a\\u0000b"') + '[layout]\npreset = "navigation"\n', "nbc",
                                       "dataset.path: 'a\\x00b' is not a usable path (embedded null byte)"),
    "a dataset path too long for the filesystem": (NAV.replace('path = "{nav}"', 'path = "' + "a" * 5000 + '"') + '[layout]\npreset = "navigation"\n', "nbc",
                                                   "is not a usable path ([Errno 36] File name too long"),
    "no dataset at the path": (NAV.replace('path = "{nav}"', 'path = "nowhere"') + '[layout]\npreset = "navigation"\n', "nbc",
                               "dataset.path: no dataset at "),
}


@pytest.mark.parametrize("name", list(CASES))
def test_an_extreme_recipe_is_a_recipe_error(tmp_path, data_dir, name):
    text, encoding, says = CASES[name]
    path = tmp_path / "r.toml"
    path.write_text(text.replace("{encoding}", encoding).replace("{nav}", str(data_dir / "nav")).replace("{arm}", str(data_dir / "arm")))
    result = CliRunner().invoke(main, ["run", str(path), "--dry-run", "--out", str(tmp_path / "out")])
    assert result.exit_code == 2, (result.output, result.exception)
    assert "Traceback" not in result.output and says in result.output, result.output
    assert not (tmp_path / "out").exists()
