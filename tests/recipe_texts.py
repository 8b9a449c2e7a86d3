"""Recipe texts the tests share, built from the parts that differ.

Most test recipes are one small case on the in-test datasets (tests/fixtures_datasets.py) written
out table by table, or a few [[variant]]s under shared seeds. Written out in every test they were
the same dozen lines again and again; here each part is written once and a test names only what
is its own. The texts are what the tests wrote before, to the byte, placeholders included: `{nav}`
and `{arm}` for the datasets' folders, and doubled braces around inline tables, for the tests' own
`str.format`.
"""

from __future__ import annotations

from typing import Any

from sdmtool.recipe.model import Case

REPLAY = 'name = "navigation-replay"'
CLOSED_LOOP = 'name = "manipulation-closed-loop"'
START_NEAR = f'{CLOSED_LOOP}, starts = ["start-near"]'
ARM_LAYOUT = 'preset = "manipulation"'


def _lines(*parts: str | None) -> str:
    """The parts one a line, the empty ones left out (a table with nothing more to say)."""
    return "\n".join(part for part in parts if part)


def dataset_table(folder: str, test: str) -> str:
    """A [dataset] table's body: the run labelled "learn" is learnt, the `test` runs replayed."""
    return _lines(f'path = "{folder}"', 'learn = "learn"', f"test = {test}")


NAV_DATASET = dataset_table("{nav}", '["t1", "t2"]')
ARM_DATASET = dataset_table("{arm}", '["noisy"]')


def recipe_text(name: str, dataset: str, layout: str, encoding: str | None, memory: str, protocol: str,
                tail: str = "") -> str:
    """One case table by table ([encoding] left out for None), then `tail` as it is
    ([[variant]]s, [sweep]): the shape of every one-case test recipe."""
    encoding_table = None if encoding is None else f'[encoding]\nname = "{encoding}"'
    body = _lines(f'name = "{name}"', "[dataset]", dataset, "[layout]", layout, encoding_table,
                  "[memory]", memory, "[protocol]", protocol)
    return f"\n{body}\n{tail}"


def nav_text(name: str, memory: str, protocol: str = "queries = 6", encoding: str = "nbc") -> str:
    """A navigation replay of the in-test route (views of 20 x 16, test runs t1 and t2)."""
    return recipe_text(name, NAV_DATASET, 'preset = "navigation"\nimage_size = [20, 16]', encoding,
                       memory, _lines(REPLAY, protocol))


def arm_text(name: str, memory: str, protocol: str = "", encoding: str | None = "nbc", tail: str = "") -> str:
    """A manipulation closed loop of the in-test arm, from its noisy run."""
    return recipe_text(name, ARM_DATASET, ARM_LAYOUT, encoding, memory, _lines(CLOSED_LOOP, protocol), tail)


def variant(name: str, **tables: str | None) -> str:
    """One [[variant]]: its name, then each table given as an inline table (None: left out)."""
    inline = [f"{key} = {{{{ {body} }}}}" for key, body in tables.items() if body is not None]
    return _lines("[[variant]]", f'name = "{name}"', *inline) + "\n"


def _encoding(name: str | None) -> str | None:
    """A variant's inline [encoding] body from the encoding's name alone (None: the recipe's)."""
    return None if name is None else f'name = "{name}"'


def nav_variant(name: str, encoding: str | None, memory: str, test: str = '["t1", "t2"]') -> str:
    """A variant replaying the in-test route (views of 20 x 16)."""
    return variant(name, dataset=f'path = "{{nav}}", learn = "learn", test = {test}',
                   layout='preset = "navigation", image_size = [20, 16]', encoding=_encoding(encoding),
                   memory=memory, protocol=REPLAY)


def arm_variant(name: str, encoding: str | None, memory: str, protocol: str = CLOSED_LOOP) -> str:
    """A variant closing the loop on the in-test arm, from its noisy run."""
    return variant(name, dataset='path = "{arm}", learn = "learn", test = ["noisy"]', layout=ARM_LAYOUT,
                   encoding=_encoding(encoding), memory=memory, protocol=protocol)


THEORY_VARIANT = variant("theory", protocol='name = "theory-activation", dimensions = [64], n_locations = 50, radii = [28, 32]')
# One copy at radius 10 and five at radius 15, the two memories of Table IV's manipulation rows.
ONE_AND_FIVE_COPIES = variant("one", memory="copies = 1, radius = 10") + variant("five", memory="copies = 5, radius = 15")


def variants_text(name: str, *variants: str, shared: str = "", seed: int = 3, queries: int = 10) -> str:
    """[[variant]]s under one name and the [memory] and [protocol] seeds they share; `shared`:
    more tables for all of them ([encoding], [sweep])."""
    head = _lines(f'name = "{name}"', "[memory]", f"seed = {seed}", "[protocol]", f"queries = {queries}",
                  f"seed = {seed}", shared)
    return f"\n{head}\n" + "".join(variants)


def drive_case(recipe: str, memory: dict[str, Any], protocol: dict[str, Any]) -> Case:
    """A navigation closed-loop (drive) case checked as the runner checks it, with no dataset
    behind it: what the drive tests need of a case beside their own memory and protocol keys."""
    doc = {
        "recipe": recipe, "name": "case",
        "dataset": {"path": "unused", "learn": 0},
        "layout": {"preset": "navigation"},
        "encoding": {"name": "nbc"},
        "memory": {"copies": 1, "radius": "dynamic", **memory},
        "protocol": {"name": "navigation-closed-loop", **protocol},
    }
    return Case.model_validate(doc)
