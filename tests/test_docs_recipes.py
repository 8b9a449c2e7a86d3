"""docs/recipes.md is the recipe model's own reference: the file is what `recipe_reference()`
renders from sdmtool/recipe/model.py, every key of every table is in it with a description, and
its top-level keys are the ones the loader accepts, so the reference cannot drift from what
`sdmtool run` reads.

Break it was seen to catch: a field added to `MemorySpec` (`extra: int = 0`) without regenerating
docs/recipes.md (and, without a description, the missing-description check)."""

from __future__ import annotations

import re
import subprocess
import sys
import typing
from pathlib import Path

from pydantic import BaseModel

from sdmtool.recipe import load, reference
from sdmtool.recipe.model import Case

DOC = Path(__file__).resolve().parents[1] / "docs" / "recipes.md"
REGENERATE = ".venv/bin/python -m sdmtool.recipe.reference > docs/recipes.md"


def test_docs_recipes_md_is_the_generated_reference():
    assert DOC.read_text() == reference.recipe_reference(), (
        f"docs/recipes.md differs from the recipe model (sdmtool/recipe/model.py): regenerate it with `{REGENERATE}`")


def test_the_module_prints_the_reference():
    done = subprocess.run([sys.executable, "-m", "sdmtool.recipe.reference"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout == reference.recipe_reference()


def _models_in(annotation: typing.Any) -> list[type[BaseModel]]:
    """Every model an annotation holds, at any depth (Optional, list, dict, union)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    return [m for arg in typing.get_args(annotation) for m in _models_in(arg)]


def _every_model() -> dict[type[BaseModel], None]:
    found: dict[type[BaseModel], None] = {}
    todo = [m for f in Case.model_fields.values() for m in _models_in(f.annotation)]
    while todo:
        model = todo.pop()
        if model not in found:
            found[model] = None
            todo += [m for f in model.model_fields.values() for m in _models_in(f.annotation)]
    return found


def test_every_field_of_every_model_has_a_row_with_a_description():
    text = reference.recipe_reference()
    rows = dict(re.findall(r"^\| `([^`]+)` \| [^\n]*? \| ([^|\n]*(?:\\\|[^|\n]*)*) \|$", text, flags=re.M))
    for model in _every_model():
        for name in model.model_fields:
            keys = [k for k in rows if k.endswith(f".{name}")]
            assert keys, f"{model.__name__}.{name} has no row in docs/recipes.md"
    missing = [k for k, description in rows.items() if not description.strip()]
    assert not missing, (f"no description for {', '.join(missing)}: give the field a Field(description=...) in "
                         f"sdmtool/recipe/model.py (or a line in reference.NOTES), then `{REGENERATE}`")
    # The generator's own walk names every key the rows hold, and nothing else.
    assert set(reference.model_keys()) == {k for k in rows if k not in reference.TOP_KEYS}


def test_the_tables_and_top_level_keys_are_the_loaders():
    text = reference.recipe_reference()
    tables = re.findall(r"^## `\[(\w+)\]`$", text, flags=re.M)
    assert set(tables) | set(reference.TOP_KEYS) == load._TOP_KEYS
    for name, field in Case.model_fields.items():
        assert name in tables or name in reference.FILLED_IN, f"Case.{name}: neither a table nor filled in by the loader"
        if name in reference.FILLED_IN:
            assert not _models_in(field.annotation)


def test_the_hand_written_lines_name_keys_that_exist():
    keys = reference.model_keys()
    assert not set(reference.NOTES) - set(keys), "reference.NOTES names keys the model no longer has"
    assert not set(reference.TABLE_NOTES) - set(Case.model_fields), "reference.TABLE_NOTES names tables the model no longer has"
