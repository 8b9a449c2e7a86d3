"""The recipe reference, docs/recipes.md, generated from the recipe model (`model.py`): every key
of every table with its type, default and description, so the reference cannot drift from what
`sdmtool run` accepts (tests/test_docs_recipes.py compares the file with `recipe_reference()`).

    python -m sdmtool.recipe.reference > docs/recipes.md

Descriptions come from each field's `description` in the model; the few fields without one get a
line from `NOTES` below (the model's own description wins once it has one)."""

from __future__ import annotations

import json
import types
import typing
from typing import Any, Literal

from pydantic import BaseModel
from pydantic.fields import FieldInfo

from sdmtool.recipe.model import Case

# The keys of a recipe file that are not tables of a case (sdmtool/recipe/load.py reads them).
TOP_KEYS: dict[str, tuple[str, str, str]] = {
    "name": ("string of letters, digits, `-` and `_`", "the file's stem",
             "the recipe's name: results go to `OUT/<name>/<case>.json`, a report to `reports/<name>/`"),
    "description": ("string", '`""`', "one line saying what the recipe runs, for the reader"),
    "variant": ("list of tables (`[[variant]]`)", "one variant, the base itself",
                "partial recipes, each with a `name` and any keys of the tables below, deep-merged over the "
                "base: for keys that change together (a domain changes dataset, layout, protocol and radius); "
                "a variant's own `sweep` replaces the recipe's for that variant"),
    "sweep": ("table of dotted keys to non-empty lists", "`{}`",
              "lists over dataset, layout, encoding, memory or protocol keys (`\"memory.copies\" = [1, 5]`), "
              "expanded as a grid in every variant that has no `sweep` of its own"),
}

# Cases made by the loader, not set in a recipe.
FILLED_IN = {"recipe": "the recipe's `name`", "name": "the case's name"}

# Descriptions of the tables that have none in the model (Case's own fields).
TABLE_NOTES: dict[str, str] = {
    "dataset": "the dataset a case reads and which of its runs learn and test (every protocol but theory-activation needs it)",
    "layout": "the fields of one item and which of them form the address: a preset built from the dataset, or the fields one by one (every protocol but theory-activation needs it)",
    "encoding": "how an item becomes a vector (docs/encoding.md; every protocol but theory-activation needs it)",
    "memory": "the SDM the case learns into (docs/memory.md)",
    "protocol": "what the case does with the memory: the paper's protocols, the drive, the theory checks (required)",
    "report": "how `sdmtool report` shows the recipe's cases",
}

# Lines for the fields whose model has no description of their own, by dotted key.
NOTES: dict[str, str] = {
    "layout.preset": "build the item from the dataset: navigation (the paper's image, seq_id, i, timestamp, motion, addressed by the image) or manipulation (the N joints, the tool pose if the dataset has one, seq_id, i, addressed by the joints); give this or `fields`",
    "layout.fields": "the item's fields in order, one table each (recipes/examples/own-dataset.toml); give this or `preset`",
    "layout.fields[].name": "the item field it holds (image, seq_id, i, timestamp, motion; j1..jN, x, y, z, roll, pitch, yaw)",
    "layout.fields[].dtype": "its type in the item (`char`: one byte holding a character code)",
    "layout.fields[].shape": "elements per item (e.g. `[64, 80]` for an image; empty: one value)",
    "layout.fields[].range": "low and high value (default: the dtype's whole range; floats need one for sum-code)",
    "layout.fields[].resolution": "sum-code: the value step of one bit (without one the field stays in natural binary)",
    "layout.fields[].role": "address and both form the address; data is only stored",
    "layout.override.<name>.range": "low and high value of every field of that quantity, field or joint",
    "layout.override.<name>.resolution": "sum-code: the value step of one bit for that quantity, field or joint",
    "encoding.name": "nbc (the paper's bitwise mode), gray, optimised, sum-code or arithmetic (docs/encoding.md)",
    "memory.placement": "reallocation: Ratitch and Precup's Randomised Reallocation, locations made on demand; uniform: `n_locations` random locations",
    "memory.copies": "hard locations each datum is written to",
    "memory.radius_factor": "the dynamic radius: this factor x the measured noise (the paper's 20 % above it)",
    "memory.calibration_frames": "the dynamic radius: frames at the start of each test run the noise is measured on",
    "memory.alpha": "arithmetic mode: each write moves a location's numbers by h <- h + alpha (x - h)",
    "memory.n_locations": "uniform placement: the number of hard locations (required there); reallocation: an optional cap",
    "memory.seed": "seeds every random choice of the memory (placement, tie bits, reallocation)",
    "protocol.name": "navigation-replay and manipulation-closed-loop (the paper's), navigation-autonomous (Table IV's autonomous runs), navigation-closed-loop (the drive), theory-activation (random data)",
    "protocol.queries": "distance statistics over this many queries (the paper's 30)",
    "protocol.seed": "seeds the protocol's own draws (the drives' starts and noise, the theory's random data)",
}

PREFACE = """\
# Recipe reference

A recipe is a TOML file that declares one experiment: which dataset, how an item is laid out and
encoded, which memory, which protocol, how the report shows it. `sdmtool recipe new --dataset
DATASET --out FILE` writes one that fits a dataset; `sdmtool run FILE --dry-run` checks a recipe
whole before anything runs: every problem at once, each with its dotted key (`memory.radius`),
what was expected and what was found, unknown keys with a "did you mean"; cases whose dataset is
there are checked against it too (the protocol against its kind, the runs it names, the layout
against its fields). The shipped recipes are in `recipes/`, a commented layout of one's own in
`recipes/examples/own-dataset.toml`.

This file is generated from the recipe model (`sdmtool/recipe/model.py`) by
`python -m sdmtool.recipe.reference > docs/recipes.md`; `tests/test_docs_recipes.py` fails when
they differ. A key written `a.b[].c` is key `c` of each table in the list `a.b`; `a.<name>.c` is
key `c` of a table under a name of one's own. "not set" is a key left out (TOML has no null).

## Cases and their names

Cases = variants x sweep grid. A case is named after its variant, then `key=value` for each swept
key (the key's last part, or the table's name for a `name` key: `encoding=sum-code`), joined by
`_`; a recipe with neither is one case named after the recipe. `sdmtool run FILE --list` prints
the names, `--case PATTERN` runs some of them. A result records with its case two keys the
loader fills in, not set in a recipe:
"""


def recipe_reference() -> str:
    """docs/recipes.md: the preface, the top-level keys, then one table per recipe table (and per
    table nested in one), each key with its type, default and description."""
    filled = " and ".join(f"`{k}` ({v})" for k, v in FILLED_IN.items())
    out = [PREFACE.rstrip("\n") + f" {filled}.", "", "## Top-level keys", "",
           "| key | type | default | what it is |", "| --- | --- | --- | --- |"]
    out += [f"| `{key}` | {kind} | {default} | {_cell(text)} |" for key, (kind, default, text) in TOP_KEYS.items()]
    for key, field in _tables():
        model = _model_in(field.annotation)
        assert model is not None
        about = field.description or TABLE_NOTES.get(key, "")
        out += ["", f"## `[{key}]`", "", _sentence(about)]
        out += _model_tables(model, key)
    return "\n".join(out) + "\n"


def _tables() -> list[tuple[str, FieldInfo]]:
    """The Case's fields that are tables of a recipe, in the model's order."""
    return [(k, f) for k, f in Case.model_fields.items() if k not in FILLED_IN and _model_in(f.annotation) is not None]


def model_keys() -> dict[str, FieldInfo]:
    """Every key of every recipe table, dotted as the reference writes it, with its field."""
    keys: dict[str, FieldInfo] = {}

    def walk(model: type[BaseModel], prefix: str) -> None:
        for name, field in model.model_fields.items():
            dotted = f"{prefix}.{name}"
            keys[dotted] = field
            nested = _model_in(field.annotation)
            if nested is not None:
                walk(nested, dotted + _container(field.annotation))

    for key, field in _tables():
        walk(_model_in(field.annotation), key)  # type: ignore[arg-type]
    return keys


def _model_tables(model: type[BaseModel], prefix: str) -> list[str]:
    """The key table of `model` under `prefix`, then a table for each model nested in it."""
    rows = ["", "| key | type | default | description |", "| --- | --- | --- | --- |"]
    nested: list[tuple[str, type[BaseModel]]] = []
    for name, field in model.model_fields.items():
        dotted = f"{prefix}.{name}"
        text = field.description or NOTES.get(dotted, "")
        rows.append(f"| `{dotted}` | {_cell(_type(field))} | {_cell(_default(field))} | {_cell(text)} |")
        inner = _model_in(field.annotation)
        if inner is not None:
            nested.append((dotted + _container(field.annotation), inner))
    for dotted, inner in nested:
        head = f"### `{dotted}`"
        about = (inner.__doc__ or "").strip()
        rows += ["", head]
        if about:
            rows += ["", _sentence(" ".join(about.split()))]
        rows += _model_tables(inner, dotted)
    return rows


def _container(annotation: Any) -> str:
    """How a nested model's keys are written below its field: `[]` in a list, `.<name>` in a table."""
    for arg in _flat(annotation):
        origin = typing.get_origin(arg)
        if origin is list:
            return "[]"
        if origin is dict:
            return ".<name>"
    return ""


def _flat(annotation: Any) -> list[Any]:
    """The members of a union (None left out), or the annotation itself."""
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        return [a for a in typing.get_args(annotation) if a is not type(None)]
    return [annotation]


def _model_in(annotation: Any) -> type[BaseModel] | None:
    """The model a field holds: itself, or the items of a list or the values of a table of them."""
    for arg in _flat(annotation):
        if isinstance(arg, type) and issubclass(arg, BaseModel):
            return arg
        origin = typing.get_origin(arg)
        if origin in (list, dict):
            inner = typing.get_args(arg)[-1]
            if isinstance(inner, type) and issubclass(inner, BaseModel):
                return inner
    return None


_NAMES = {int: "integer", float: "number", str: "string", bool: "true or false", Any: "any value"}
_PLURALS = {int: "integers", float: "numbers", str: "strings", bool: "true or false", Any: "any values"}


def _kind(annotation: Any, plural: bool = False) -> str:
    """A type in TOML terms: `one of "a", "b"`, `list of integers`, `[number, number]`."""
    members = _flat(annotation)
    if len(members) > 1:
        parts = [_kind(m, plural) for m in members]
        return (", or " if any(" or " in p for p in parts) else " or ").join(parts)
    arg = members[0]
    origin, args = typing.get_origin(arg), typing.get_args(arg)
    if origin is Literal:
        quoted = [json.dumps(a) for a in args]
        if plural:
            return "values from " + ", ".join(quoted)
        return quoted[0] if len(quoted) == 1 else "one of " + ", ".join(quoted)
    if isinstance(arg, type) and issubclass(arg, BaseModel):
        return "table (keys below)"
    if origin is list:
        inner = args[0]
        if isinstance(inner, type) and issubclass(inner, BaseModel):
            return "list of tables (keys below)"
        return f"list of {_kind(inner, plural=True)}"
    if origin is tuple:
        return "[" + ", ".join(_kind(a) for a in args) + "]"
    if origin is dict:
        inner = args[1]
        if isinstance(inner, type) and issubclass(inner, BaseModel):
            return "table of tables (keys below)"
        return "table" if inner is Any else f"table of {_kind(inner)}"
    return (_PLURALS if plural else _NAMES).get(arg, getattr(arg, "__name__", str(arg)))


# The constraints pydantic keeps in a field's metadata (annotated_types' Ge, Gt, ..., a pattern).
_BOUNDS = (("ge", ">= {}"), ("gt", "> {}"), ("le", "<= {}"), ("lt", "< {}"),
           ("min_length", "at least {}"), ("max_length", "at most {}"), ("pattern", "matching `{}`"))


def _type(field: FieldInfo) -> str:
    """The field's type in TOML terms, with its bounds."""
    bounds = [form.format(getattr(m, attr)) for m in field.metadata for attr, form in _BOUNDS
              if getattr(m, attr, None) is not None]
    return ", ".join([_kind(field.annotation), *bounds])


def _default(field: FieldInfo) -> str:
    if field.is_required():
        return "required"
    value = field.get_default(call_default_factory=True)
    if value is None:
        return "not set"
    if isinstance(value, BaseModel) and value == type(value)():
        return "the defaults below"
    return f"`{_toml(value)}`"


def _toml(value: Any) -> str:
    """A value as a recipe writes it."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    if isinstance(value, BaseModel):
        changed = {k: v for k, v in value if v != type(value).model_fields[k].get_default(call_default_factory=True)}
        return _toml(changed)
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {_toml(v)}" for k, v in value.items()) + "}"
    return repr(value)


def _cell(text: str) -> str:
    """Text safe in a markdown table cell."""
    return text.replace("|", "\\|").replace("\n", " ")


def _sentence(text: str) -> str:
    text = text.strip()
    if not text:
        return ""
    text = text[0].upper() + text[1:]
    return text if text.endswith(".") else text + "."


if __name__ == "__main__":
    print(recipe_reference(), end="")
