"""Generated recipes (valid ones, wrong types, unknown keys, extreme numbers, broken TOML) through
`sdmtool run --dry-run`: exit 0 or 2, never a traceback, never a hang, nothing written."""

from __future__ import annotations

import copy
import json
import math
import re
import time

import pytest
from fixtures_datasets import manipulation_dataset, navigation_dataset, saved
from fuzzing import Tally, Worker, cli_rule, examples
from hypothesis import given
from hypothesis import strategies as st


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    root = tmp_path_factory.mktemp("fuzz-data")
    return {"nav": str(saved(navigation_dataset(), root / "nav")), "arm": str(saved(manipulation_dataset(), root / "arm"))}


def bases(ds: dict[str, str]) -> list[dict]:
    """Valid recipes of every protocol, one with variants and a sweep."""
    nav = {"dataset": {"path": ds["nav"], "learn": "learn", "test": ["t1", "t2"]},
           "layout": {"preset": "navigation", "image_size": [20, 16]}, "encoding": {"name": "nbc"},
           "memory": {"copies": 1, "radius": "dynamic"}, "protocol": {"name": "navigation-replay", "queries": 10}}
    arm = {"dataset": {"path": ds["arm"], "learn": "learn", "test": ["noisy"]}, "layout": {"preset": "manipulation"},
           "encoding": {"name": "sum-code"}, "memory": {"copies": 2, "radius": 10},
           "protocol": {"name": "manipulation-closed-loop", "starts": ["start-near"]}}
    theory = {"protocol": {"name": "theory-activation", "dimensions": [256, 1000], "n_locations": 200}}
    sweep = {"name": "sweep", "memory": {"seed": 3}, "sweep": {"encoding.name": ["nbc", "arithmetic"], "memory.copies": [1, 5]},
             "variant": [{"name": "nav", **copy.deepcopy(nav)}, {"name": "arm", **copy.deepcopy(arm)}]}
    for v in sweep["variant"]:
        v.pop("encoding")
    return [nav, arm, theory, sweep]


KEYS = ["name", "description", "dataset.path", "dataset.learn", "dataset.test", "layout.preset", "layout.image_size",
        "layout.fields", "encoding.name", "encoding.options", "encoding.options.levels", "memory.storage",
        "memory.placement", "memory.copies", "memory.radius", "memory.radius_factor", "memory.calibration_frames",
        "memory.alpha", "memory.n_locations", "memory.spread", "memory.seed", "protocol.name", "protocol.queries",
        "protocol.seed", "protocol.predict", "protocol.max_steps", "protocol.starts", "protocol.unknown",
        "protocol.dimensions", "protocol.radii", "protocol.n_locations", "report.table4", "report.plots",
        "sweep.memory.copies", "sweep.memory.radius", "sweep.encoding.name", "variant"]
EXTREME_INTS = [0, -1, 1, 2, 7, 2**31, 2**53 + 1, 2**63 - 1, -(2**63), 10**6, 10**9, 10**12, 10**18]
EXTREME_FLOATS = [0.0, -0.0, 1e-300, 1e308, -1e308, math.inf, -math.inf, math.nan, 0.5, 1.2, 1e9]
WORDS = ["dynamic", "nbc", "gray", "optimised", "sum-code", "arithmetic", "uniform", "reallocation", "bits",
         "counters", "numbers", "auto", "navigation", "manipulation", "rest", "learn", "t1", "noisy", "", "x" * 300]

scalars = st.one_of(
    st.sampled_from(EXTREME_INTS), st.integers(), st.sampled_from(EXTREME_FLOATS), st.floats(allow_nan=True),
    st.booleans(), st.sampled_from(WORDS), st.text(max_size=20),
)
numbers = st.one_of(st.sampled_from(EXTREME_INTS), st.sampled_from(EXTREME_FLOATS), st.integers())
extreme_lists = st.lists(numbers, min_size=0, max_size=3)
fields = st.lists(st.fixed_dictionaries(
    {"name": st.sampled_from(["j1", "j2", "i", "seq_id", "image", "x", ""]),
     "dtype": st.sampled_from(["uint8", "int32", "float64", "char", "float16", 7])},
    optional={"shape": extreme_lists, "range": extreme_lists, "resolution": numbers,
              "role": st.sampled_from(["address", "data", "both", "x"])}), max_size=4)
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(st.sampled_from(["name", "x", "dtype", "role", "shape"]), inner, max_size=3)), max_leaves=8)


def _set(doc: dict, dotted: str, value) -> None:  # noqa: ANN001
    parts = dotted.split(".")
    if parts[0] == "sweep" and len(parts) > 1:  # sweep keys are dotted strings themselves
        parts = ["sweep", ".".join(parts[1:])]
    node = doc
    for part in parts[:-1]:
        if not isinstance(node.get(part), dict):
            node[part] = {}
        node = node[part]
    node[parts[-1]] = value


def _delete(doc: dict, dotted: str) -> None:
    node = doc
    parts = dotted.split(".")
    for part in parts[:-1]:
        node = node.get(part)
        if not isinstance(node, dict):
            return
    node.pop(parts[-1], None)


# ------------------------------------------------------------------------- a small TOML writer

_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(k: str) -> str:
    return k if _BARE.match(k) else json.dumps(k, ensure_ascii=False)


def _value(v) -> str:  # noqa: ANN001
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def to_toml(doc: dict) -> str:
    lines = [f"{_key(k)} = {_value(v)}" for k, v in doc.items() if not isinstance(v, dict) and not (k == "variant" and isinstance(v, list) and v and all(isinstance(x, dict) for x in v))]
    for k, v in doc.items():
        if isinstance(v, dict):
            lines.append(f"[{_key(k)}]")
            lines += [f"{_key(kk)} = {_value(vv)}" for kk, vv in v.items()]
        elif k == "variant" and isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            for table in v:
                lines.append("[[variant]]")
                lines += [f"{_key(kk)} = {_value(vv)}" for kk, vv in table.items()]
    return "\n".join(lines) + "\n"


@st.composite
def recipes(draw, ds: dict[str, str]) -> tuple[str, str]:
    doc = copy.deepcopy(draw(st.sampled_from(bases(ds))))
    how = []
    for _ in range(draw(st.integers(0, 3))):
        action = draw(st.sampled_from(["set", "set", "extreme", "extreme list", "fields", "delete", "unknown"]))
        key = draw(st.sampled_from(KEYS))
        if action == "set":
            _set(doc, key, draw(values))
        elif action == "extreme":
            _set(doc, key, draw(numbers))
        elif action == "extreme list":
            key = draw(st.sampled_from(["layout.image_size", "protocol.dimensions", "protocol.radii", "dataset.test", key]))
            _set(doc, key, draw(extreme_lists))
        elif action == "fields":  # an explicit layout instead of the preset
            key = "layout.fields"
            _delete(doc, "layout.preset")
            _set(doc, key, draw(fields))
        elif action == "delete":
            _delete(doc, key)
        else:
            key = key.rsplit(".", 1)[0] + "." + draw(st.sampled_from(["colour", "copys", "radious", "n_location", "x"]))
            _set(doc, key, draw(scalars))
        how.append(f"{action} {key}")
    try:
        text = to_toml(doc)
    except TypeError:
        text = "= broken\n"
    if draw(st.integers(0, 9)) == 0:  # now and then, the text itself is damaged
        cut = draw(st.integers(0, max(0, len(text) - 1)))
        text = text[:cut] + draw(st.sampled_from(["", "[", "]]", '"', "=", "\x00", "ü", "\n[memory]\n"])) + text[cut + 1:]
        how.append(f"text damaged at {cut}")
    return text, "; ".join(how) or "valid"


def test_generated_recipes_through_dry_run(tmp_path, datasets, worker: Worker, tally: Tally):
    @examples(quick=120)
    @given(recipes(datasets))
    def one(case) -> None:
        text, how = case
        path = tmp_path / "recipe.toml"
        path.write_bytes(text.encode("utf-8", "surrogatepass"))
        out = tmp_path / "results"
        started = time.perf_counter()
        outcome = worker.ask({"cli": ["run", str(path), "--dry-run", "--out", str(out)]})
        # Recipe errors list every problem, one per line under a heading: several lines by design.
        problem = cli_rule(outcome, {0, 2}, one_line=False)
        if problem is None and out.exists():
            problem = "a dry run wrote into --out"
        tally.record("recipes: run --dry-run", f"{how}\n{text}", problem, started, accepted=outcome.exit == 0)

    one()
    tally.check("recipes")
