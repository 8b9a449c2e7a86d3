"""Loading a recipe: read the TOML, expand variants x sweep into cases, validate each case (the
models in `model.py`) and check it against its dataset (`check.py`), reporting every problem at once
with its dotted path."""

from __future__ import annotations

import copy
import difflib
import itertools
import tomllib
from pathlib import Path
from typing import Any

import pydantic
from pydantic import BaseModel

from sdmtool.errors import DatasetError, RecipeError
from sdmtool.recipe.check import (
    Outlines,
    check_layout_for_protocol,
    check_protocol,
    check_runs,
    resolve_layout,
)
from sdmtool.recipe.model import (
    Case,
    DatasetSpec,
    EncodingSpec,
    FieldSpec,
    LayoutSpec,
    MemorySpec,
    ProtocolSpec,
    Recipe,
    ReportSpec,
    StartSet,
    TheorySpec,
    TruthSpec,
)

_TOP_KEYS = {"name", "description", "dataset", "layout", "encoding", "memory", "protocol", "report", "truth", "sweep", "variant"}


def load_recipe(path: str | Path) -> Recipe:
    """Read, expand and validate a recipe file; raise RecipeError listing every problem."""
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise RecipeError(f"{path}: no such recipe file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise RecipeError(f"{path}: cannot read recipe ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise RecipeError(f"{path}: not valid TOML ({exc})") from None
    return recipe_from_dict(raw, path=path)


def recipe_from_dict(raw: dict[str, Any], *, path: Path) -> Recipe:
    problems: list[str] = []
    for key in raw:
        if key not in _TOP_KEYS:
            problems.append(f"{key}: unknown key{_did_you_mean(key, _TOP_KEYS)}")
    name = raw.get("name", path.stem)
    if not isinstance(name, str) or not name.replace("-", "").replace("_", "").isalnum():
        problems.append(f"name: expected letters, digits, '-' or '_', got {name!r}")
        name = path.stem
    variants = raw.get("variant", [{}])
    if not isinstance(variants, list) or not variants or not all(isinstance(v, dict) for v in variants):
        problems.append("variant: expected a list of tables ([[variant]]), got " + type(variants).__name__)
        variants = [{}]
    grid, grid_problems = _sweep_grid(raw.get("sweep", {}))
    problems += grid_problems

    base = {k: v for k, v in raw.items() if k in {"dataset", "layout", "encoding", "memory", "protocol", "report", "truth"}}
    cases: list[Case] = []
    seen: set[str] = set()
    case_problems: dict[str, list[str]] = {}  # problem -> the cases it appears in
    n_cases = 0
    outlines = Outlines()  # each dataset's manifest read once
    for vi, variant in enumerate(variants):
        variant = dict(variant)
        vname = variant.pop("name", None)
        if (len(variants) > 1 or vname is not None) and not isinstance(vname, str):
            problems.append(f"variant[{vi}].name: expected a string naming the variant, got {vname!r}")
            vname = f"v{vi}"
        # A variant's own sweep replaces the recipe's (a long route sweeps fewer cases).
        variant_grid = grid
        if "sweep" in variant:
            variant_grid, variant_problems = _sweep_grid(variant.pop("sweep"))
            problems += [f"variant[{vi}].{line}" for line in variant_problems]
        merged = _deep_merge(base, variant)
        for point in variant_grid:
            doc = copy.deepcopy(merged)
            label = _case_name(vname, point) or name
            n_cases += 1
            clashes = [c for dotted, value in point if (c := _set_dotted(doc, dotted, value)) is not None]
            for clash in clashes:
                case_problems.setdefault(clash, []).append(label)
            if clashes:
                continue
            doc = {"recipe": name, "name": label, **doc}
            case, found = _checked_case(doc, path.resolve().parent, outlines)
            for line in found:
                case_problems.setdefault(line, []).append(label)
            if case is None:
                continue
            if label in seen:
                problems.append(f"case name {label!r} is produced twice; give the variants distinct names")
            seen.add(label)
            cases.append(case)
    # A mistake shared by every case is reported once; others name the cases they appear in.
    for line, labels in case_problems.items():
        problems.append(line if len(labels) == n_cases else f"{line} (in case {', '.join(labels)})")
    if problems:
        head = f"{path}: {len(problems)} problem{'s' if len(problems) > 1 else ''} in the recipe"
        raise RecipeError(head + "\n  " + "\n  ".join(problems))
    return Recipe(
        path=path,
        name=name,
        description=str(raw.get("description", "")),
        cases=cases,
        base_dir=path.resolve().parent,
        raw=raw,
    )


def _checked_case(doc: dict[str, Any], base_dir: Path, outlines: Outlines) -> tuple[Case | None, list[str]]:
    """(the case resolved against its dataset, or None when it has problems; every problem found).

    A case whose tables fail validation is still checked against its dataset with the tables that
    pass, so a key typo does not hide a bad run label."""
    problems: list[str] = []
    try:
        case: Case | None = Case.model_validate(doc)
    except pydantic.ValidationError as exc:
        case, problems = None, _format_errors(exc)
    dataset = case.dataset if case else _section(doc, "dataset", DatasetSpec)
    protocol = case.protocol if case else _section(doc, "protocol", ProtocolSpec)
    layout = case.layout if case else _section(doc, "layout", LayoutSpec)
    if dataset is not None:
        try:
            outline = outlines.get((base_dir / dataset.path).resolve())
        except DatasetError as exc:
            return None, [*problems, f"dataset.path: {exc}"]
        except (OSError, ValueError) as exc:  # a NUL byte, a name too long for the filesystem
            return None, [*problems, f"dataset.path: {dataset.path[:80]!r} is not a usable path ({exc})"]
        if outline is not None:
            problems += check_runs(outline, dataset, protocol)
            wrong_kind = check_protocol(outline, protocol) if protocol is not None else []
            problems += wrong_kind
            if layout is not None and not wrong_kind:
                layout, layout_problems = resolve_layout(layout, outline)
                problems += layout_problems
                if case is not None:
                    case = case.model_copy(update={"layout": layout})
            if case is not None and case.truth is not None and case.truth.source == "poses" and not outline.has_pose:
                problems.append(f"truth.source: \"poses\" needs the dataset's pose field, which {dataset.path} has not: "
                                "expected a dataset ingested with a pose topic, or truth.source \"alignment\", \"file\" or \"dataset\"")
    if case is not None and not problems and case.encoding is not None and case.layout is not None:
        problems += _codec_problems(case)
    return (None if problems else case), problems


def _section(doc: dict[str, Any], key: str, model: type[BaseModel]) -> Any:
    """One table of a case validated on its own (None when it is missing or has problems of its own)."""
    try:
        return model.model_validate(doc.get(key))
    except pydantic.ValidationError:
        return None


def _codec_problems(case: Case) -> list[str]:
    """Build the case's codec now, so a layout or encoding option that cannot work is a recipe problem."""
    from sdmtool.errors import EncodingError
    from sdmtool.recipe.case_layout import build_codec

    try:
        codec = build_codec(case)
    except EncodingError as exc:
        return [f"encoding: {exc}"]
    except RecipeError as exc:
        return [str(exc)]
    return check_layout_for_protocol(list(codec.layout.names), case.protocol)


def _sweep_grid(sweep: Any) -> tuple[list[list[tuple[str, Any]]], list[str]]:
    if not isinstance(sweep, dict):
        return [[]], [f"sweep: expected a table of dotted keys to lists, got {type(sweep).__name__}"]
    flat = _flatten(sweep)
    problems = []
    axes = []
    for key, values in flat.items():
        if not isinstance(values, list) or not values:
            problems.append(f"sweep.{key}: expected a non-empty list of values, got {values!r}")
            continue
        section = key.split(".")[0]
        if section not in {"dataset", "layout", "encoding", "memory", "protocol"}:
            problems.append(f"sweep.{key}: sweeps go over dataset/layout/encoding/memory/protocol keys, got {key!r}")
            continue
        axes.append([(key, v) for v in values])
    return [list(p) for p in itertools.product(*axes)], problems


def _flatten(table: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in table.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flatten(value, dotted + "."))
        else:
            out[dotted] = value
    return out


def _deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def _set_dotted(doc: dict[str, Any], dotted: str, value: Any) -> str | None:
    """Set a swept key; a problem line if a key on its way holds a value rather than a table."""
    parts = dotted.split(".")
    node = doc
    for k, part in enumerate(parts[:-1]):
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            return f"sweep.{dotted}: {'.'.join(parts[:k + 1])} is {node!r}, not a table, so it cannot be swept"
    node[parts[-1]] = value
    return None


def _case_name(variant: str | None, point: list[tuple[str, Any]]) -> str:
    parts = [variant] if variant else []
    for dotted, value in point:
        keys = dotted.split(".")
        short = keys[-2] if keys[-1] == "name" and len(keys) > 1 else keys[-1]
        parts.append(f"{short}={value}")
    return "_".join(parts)


_EXPECTED = {
    "int_parsing": "an integer",
    "int_type": "an integer",
    "float_parsing": "a number",
    "float_type": "a number",
    "bool_type": "true or false",
    "bool_parsing": "true or false",
    "string_type": "a string",
    "list_type": "a list",
    "dict_type": "a table",
    "missing": "a value (this key is required)",
}


def _format_errors(exc: pydantic.ValidationError) -> list[str]:
    """One line per dotted path: what was expected and what was found."""
    by_path: dict[str, list[dict]] = {}
    for err in exc.errors():
        # Drop the union-member tags pydantic adds to the location (e.g. 'float', "literal['dynamic']").
        loc = [str(p) for p in err["loc"] if not _is_union_tag(p)]
        by_path.setdefault(".".join(loc), []).append(err)
    lines = []
    for dotted, errs in by_path.items():
        kinds = {e["type"] for e in errs}
        found = errs[0].get("input")
        if "extra_forbidden" in kinds:
            parent = dotted.rsplit(".", 1)[0] if "." in dotted else ""
            leaf = dotted.rsplit(".", 1)[-1]
            lines.append(f"{dotted}: unknown key{_did_you_mean(leaf, _known_keys(parent))}")
            continue
        if errs[0]["type"] == "value_error" and (not dotted or isinstance(found, dict)):
            # a check over a whole table: its own sentence says what is wrong, not the table's content
            message = errs[0]["msg"].removeprefix("Value error, ")
            lines.append(f"{dotted}: {message}" if dotted else message)
            continue
        expected = " or ".join(dict.fromkeys(_expected(e) for e in errs))
        if errs[0]["type"] == "missing":
            lines.append(f"{dotted}: expected {expected}")
        else:
            lines.append(f"{dotted}: expected {expected}, got {found!r}")
    return lines


def _is_union_tag(part: Any) -> bool:
    return isinstance(part, str) and (part in {"float", "int", "str", "bool", "list", "tuple", "none"} or part.startswith(("literal[", "list[", "tuple[", "function-")))


def _expected(err: dict) -> str:
    kind, ctx = err["type"], err.get("ctx") or {}
    if kind == "literal_error":
        return "one of " + ctx.get("expected", "?")
    if kind in {"greater_than_equal", "greater_than", "less_than_equal", "less_than"}:
        op = {"greater_than_equal": ">=", "greater_than": ">", "less_than_equal": "<=", "less_than": "<"}[kind]
        bound = next(iter(ctx.values()), "?")
        return f"a number {op} {bound}"
    if kind == "value_error":
        return err["msg"].removeprefix("Value error, ")
    return _EXPECTED.get(kind, err["msg"].lower())


_MODELS: dict[str, type[BaseModel]] = {
    "": Case,
    "dataset": DatasetSpec,
    "layout": LayoutSpec,
    "encoding": EncodingSpec,
    "memory": MemorySpec,
    "protocol": ProtocolSpec,
    "report": ReportSpec,
    "truth": TruthSpec,
}


def _known_keys(parent: str) -> set[str]:
    model = _MODELS.get(parent.split(".")[0] if parent else "")
    if parent.startswith("layout.fields"):
        model = FieldSpec
    if parent.startswith("protocol.start_sets"):
        model = StartSet
    if parent.startswith("protocol.theory"):
        model = TheorySpec
    return set(model.model_fields) if model else set()


def _did_you_mean(word: str, options: set[str]) -> str:
    close = difflib.get_close_matches(word, sorted(options), n=1)
    return f" (did you mean {close[0]!r}?)" if close else f" (expected one of {', '.join(sorted(options))})"
