"""The manipulation item built from the dataset's own joints and pose; the PA10 item stays the paper's;
recipes checked against their datasets before anything runs, every problem at once."""

import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from fixtures_datasets import manipulation_dataset, navigation_dataset, saved, write_recipe_file
from recipe_texts import arm_text

from sdmtool.cli import main
from sdmtool.dataset import Dataset, Sequence, ingest, load_dataset
from sdmtool.encoding import Field, Layout, make_codec
from sdmtool.errors import RecipeError
from sdmtool.experiments.setup import run_records
from sdmtool.recipe.case_layout import build_codec
from sdmtool.recipe.load import recipe_from_dict

ROOT = Path(__file__).parent.parent
PA10 = ROOT / "datasets" / "recordings" / "manipulation"
ARM7 = [f"panda_joint{k}" for k in range(1, 8)]


def paper_pa10_layout() -> Layout:
    """The manipulation item as it was before items followed the dataset (commit 4a54b15), written
    out field by field: <j1..j6, x, y, z, roll, pitch, yaw, seq_id, i> with the declared ranges."""
    joints = [Field(f"j{k}", "float64", (), -255.0, 255.0, 0.5, "address") for k in range(1, 7)]
    position = [Field(n, "float64", (), -1.5, 1.5, 0.005) for n in ("x", "y", "z")]
    angles = [Field(n, "float64", (), -180.0, 180.0, 1.0) for n in ("roll", "pitch", "yaw")]
    return Layout("manipulation", (*joints, *position, *angles, Field("seq_id", "int32"), Field("i", "int32")))


def paper_pa10_records(seq: Sequence, seq_id: int) -> dict[str, np.ndarray]:
    """The records as the old run_records made them."""
    f = seq.fields
    records = {f"j{k + 1}": f["joints"][:, k] for k in range(6)}
    records |= {name: f["pose"][:, k] for k, name in enumerate(("x", "y", "z", "roll", "pitch", "yaw"))}
    return records | {"seq_id": np.full(len(seq), seq_id, np.int32), "i": np.arange(len(seq), dtype=np.int32)}


def arm_recipe(path: Path, layout: dict | None = None, encoding: str = "nbc", options: dict | None = None, **protocol) -> dict:
    return {
        "dataset": {"path": str(path)},
        "layout": layout or {"preset": "manipulation"},
        "encoding": {"name": encoding, "options": options or {}},
        "protocol": {"name": "manipulation-closed-loop", **protocol},
    }


@pytest.fixture(scope="module")
def pa10(tmp_path_factory) -> Path:
    """The shipped PA10 recordings, ingested as `make reproduce` does."""
    out = tmp_path_factory.mktemp("pa10") / "pa10"
    paths = [PA10 / "pa10_learn", PA10 / "pa10_noisy.bag", PA10 / "pa10_starts_near.mcap", PA10 / "pa10_starts_far.bag"]
    ingest(paths, kind="manipulation", out=out)
    return out


@pytest.fixture(scope="module")
def arm7(tmp_path_factory) -> Path:
    """Seven named joints and no tool pose (a Panda-like demonstration)."""
    base = manipulation_dataset()
    extra = np.linspace(-30, 60, 40)[:, None]
    sequences = []
    for seq in base.sequences:
        joints = np.concatenate([seq.fields["joints"], extra + seq.fields["joints"][:, :1] * 0.1], axis=1)
        sequences.append(Sequence(seq.label, {"joints": joints, "log_time_ns": seq.fields["log_time_ns"], "stamp_ns": seq.fields["stamp_ns"]}))
    return saved(Dataset("manipulation", sequences, {"joint_names": ARM7}), tmp_path_factory.mktemp("arm7") / "arm7")


@pytest.mark.parametrize(
    ("encoding", "options"),
    [("nbc", {}), ("gray", {"floats": "nbc"}), ("optimised", {"floats": "nbc"}), ("sum-code", {}),
     ("sum-code", {"unsorted": True, "seed": 3}), ("arithmetic", {})],
)
def test_pa10_items_are_the_papers_bit_for_bit(tmp_path, pa10, encoding, options):
    case = recipe_from_dict(arm_recipe(pa10, encoding=encoding, options=options), path=tmp_path / "r.toml").cases[0]
    assert case.layout.joints == ["j1", "j2", "j3", "j4", "j5", "j6"] and case.layout.pose is True
    codec = build_codec(case)
    reference = make_codec(paper_pa10_layout(), encoding, **options)
    assert (codec.width, list(codec.address_selection)) == (reference.width, list(reference.address_selection))
    dataset = load_dataset(pa10)
    for k, seq in enumerate(dataset.sequences):
        np.testing.assert_array_equal(codec.encode(run_records(seq, k, dataset.kind)), reference.encode(paper_pa10_records(seq, k)))


def test_pa10_item_is_832_bits(tmp_path, pa10):
    widths = {e: build_codec(recipe_from_dict(arm_recipe(pa10, encoding=e), path=tmp_path / "r.toml").cases[0]).width for e in ("nbc", "sum-code", "arithmetic")}
    assert widths == {"nbc": 12 * 64 + 2 * 32, "sum-code": 9064, "arithmetic": 14} and widths["nbc"] == 832


def test_seven_joints_without_pose_make_a_seven_joint_item(tmp_path, arm7):
    case = recipe_from_dict(arm_recipe(arm7), path=tmp_path / "r.toml").cases[0]
    assert case.layout.joints == ARM7 and case.layout.pose is False
    codec = build_codec(case)
    assert codec.layout.names == ("j1", "j2", "j3", "j4", "j5", "j6", "j7", "seq_id", "i")
    assert codec.width == 7 * 64 + 2 * 32 and list(codec.address_selection) == list(range(7 * 64))
    sum_code = build_codec(recipe_from_dict(arm_recipe(arm7, encoding="sum-code"), path=tmp_path / "r.toml").cases[0])
    assert sum_code.width == 7 * 1020 + 64
    dataset = load_dataset(arm7)
    items = codec.decode(codec.encode(run_records(dataset.sequences[0], 0, dataset.kind)))
    np.testing.assert_array_equal(items["j7"], dataset.sequences[0].fields["joints"][:, 6])


def test_ranges_and_resolutions_are_overridable_by_quantity_field_or_joint_name(tmp_path, arm7):
    layout = {"preset": "manipulation", "override": {"joints": {"resolution": 0.25}, "panda_joint7": {"range": [-100, 100]}, "j1": {"resolution": 1.0}}}
    codec = build_codec(recipe_from_dict(arm_recipe(arm7, layout, "sum-code"), path=tmp_path / "r.toml").cases[0])
    widths = codec.field_widths()
    assert widths["j1"] == 510 and widths["j2"] == 2040 and widths["j7"] == 800  # field over quantity
    assert (codec.layout.field("j7").low, codec.layout.field("j7").resolution) == (-100.0, 0.25)


def test_joints_only_run_report_and_joint_names_in_the_figure(tmp_path, arm7, joint_legends):
    text = arm_text("arm7", "radius = 10", 'starts = ["start-near"]', "sum-code").format(arm=arm7)
    recipe = write_recipe_file(tmp_path, text, "arm7.toml")
    runner = CliRunner()
    result = runner.invoke(main, ["run", str(recipe), "--out", str(tmp_path / "results"), "-q", "-j", "1"])
    assert result.exit_code == 0, result.output
    from sdmtool.results.files import load_results

    (r,) = load_results([tmp_path / "results" / "arm7"])
    # sum-code over the learnt run's ranges at 0.18 deg a bit, i over its 40 items, seq_id one bit
    learnt = load_dataset(arm7).sequences[0].fields["joints"]
    joint_bits = sum(math.ceil(r / 0.18 - 1e-9) for r in learnt.max(axis=0) - learnt.min(axis=0))
    assert r.arrays()["learnt_joints"].shape == (40, 7) and r.metrics["vector_bits"] == joint_bits + 39 + 1
    assert r.metrics["starts"] == 40 and r.metrics["errors"] == 0
    assert r.record["case"]["layout"]["joints"] == ARM7
    result = runner.invoke(main, ["report", str(tmp_path / "results" / "arm7"), "--out", str(tmp_path / "report")])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "report" / "manipulation_joints.png").exists() and (tmp_path / "report" / "manipulation_convergence.png").exists()
    assert joint_legends == [ARM7]  # the dataset's joint names, not the PA10's


def test_dry_run_shows_the_layout_its_ranges_and_bits(tmp_path, arm7):
    recipe = tmp_path / "r.toml"
    recipe.write_text(f"""
[dataset]
path = "{arm7}"
[layout]
preset = "manipulation"
override.j7 = {{ resolution = 1 }}
[encoding]
name = "nbc"
[protocol]
name = "manipulation-closed-loop"
[sweep]
"encoding.name" = ["nbc", "sum-code"]
""")
    result = CliRunner().invoke(main, ["run", str(recipe), "--dry-run"])
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    head = next(line for line in lines if line.startswith("layout "))
    assert head.startswith("layout manipulation preset, 7 joints, joints only: 9 fields, 7 float64 + 2 int32 = 512 bits (cases encoding=nbc, encoding=sum-code)")
    j7 = next(line for line in lines if line.split()[:2] == ["j7", "panda_joint7"]).split()
    assert j7[2:] == ["float64", "1", "deg", "[-255,", "255]", "1", "address", "64", "510"]
    total = next(line for line in lines if line.strip().startswith("total")).split()
    assert total == ["total", "512", str(6 * 1020 + 510 + 64)]


# ---- recipe problems found against the dataset: exit 2, one line each, nothing written ----


def run_recipe_error(tmp_path: Path, text: str) -> list[str]:
    recipe = tmp_path / "bad.toml"
    recipe.write_text(text)
    out = tmp_path / "results"
    result = CliRunner().invoke(main, ["run", str(recipe), "--out", str(out), "-q", "-j", "1"])
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output and not out.exists()
    lines = result.stderr.splitlines()
    assert lines[0].startswith(f"error: {recipe}: ")
    return [line.strip() for line in lines[1:]]


def test_manipulation_protocol_on_a_navigation_dataset_is_a_recipe_error(tmp_path):
    nav = saved(navigation_dataset(), tmp_path / "nav")
    lines = run_recipe_error(tmp_path, f"""
[dataset]
path = "{nav}"
[layout]
preset = "manipulation"
[encoding]
name = "nbc"
[protocol]
name = "manipulation-closed-loop"
[sweep]
"memory.copies" = [1, 5]
""")
    assert lines == [f"protocol.name: 'manipulation-closed-loop' needs a manipulation dataset; {nav} is a navigation dataset"]


def test_a_key_typo_does_not_hide_a_bad_run_label_and_shared_problems_are_printed_once(tmp_path, arm7):
    lines = run_recipe_error(tmp_path, f"""
[dataset]
path = "{arm7}"
learn = "lern"
[layout]
preset = "manipulation"
[encoding]
name = "nbc"
[memory]
copis = 1
[protocol]
name = "manipulation-closed-loop"
starts = ["start-far"]
[sweep]
"memory.radius" = [5, 10]
""")
    assert lines == [
        "memory.copis: unknown key (did you mean 'copies'?)",
        "dataset.learn: no run labelled 'lern'; the dataset has learn, noisy, start-near",
        "protocol.starts: no run labelled 'start-far'; the dataset has learn, noisy, start-near",
    ]


def test_a_problem_of_some_cases_names_them(tmp_path, arm7):
    nav = saved(navigation_dataset(), tmp_path / "nav")
    lines = run_recipe_error(tmp_path, f"""
[encoding]
name = "nbc"
[[variant]]
name = "a"
dataset = {{ path = "{arm7}", learn = "learn" }}
layout = {{ preset = "manipulation", pose = true }}
protocol = {{ name = "manipulation-closed-loop" }}
[[variant]]
name = "b"
dataset = {{ path = "{nav}", learn = "learn" }}
layout = {{ preset = "navigation", image_size = [80, 64] }}
protocol = {{ name = "navigation-replay" }}
[sweep]
"memory.copies" = [1, 5]
""")
    assert lines == [
        f"layout.pose: true, but {arm7} has joints only (no tool pose); expected false or no key (in case a_copies=1, a_copies=5)",
        f"layout.image_size: 80x64, but the images of {nav} are 20x16 (width x height); expected [20, 16] (in case b_copies=1, b_copies=5)",
    ]


def test_layout_fields_the_dataset_lacks_and_a_bad_override_are_recipe_errors(tmp_path, arm7):
    lines = run_recipe_error(tmp_path, f"""
[dataset]
path = "{arm7}"
[layout]
fields = [
  {{ name = "j1", dtype = "float64", range = [-255, 255], resolution = 0.5, role = "address" }},
  {{ name = "x", dtype = "float64", range = [-2, 2], resolution = 0.01 }},
  {{ name = "i", dtype = "int32" }},
]
[encoding]
name = "sum-code"
[protocol]
name = "manipulation-closed-loop"
""")
    assert lines == [f"layout.fields[1]: field 'x' is not in the items of {arm7}; expected one of j1, j2, j3, j4, j5, j6, j7, seq_id, i"]
    lines = run_recipe_error(tmp_path, f"""
[dataset]
path = "{arm7}"
[layout]
preset = "manipulation"
override.elbow = {{ resolution = 1 }}
override.joints = {{ range = [10, -10] }}
[encoding]
name = "sum-code"
[protocol]
name = "manipulation-closed-loop"
""")
    assert len(lines) == 1
    assert lines[0].startswith("layout.override.elbow: no such quantity or field in the layout; expected one of joints, j1, j2")
    assert "layout.override.joints: field 'j1': range must have low <= high, got [10.0, -10.0]" in lines[0]


def test_recipe_insisting_on_other_joints_is_refused(tmp_path, arm7):
    raw = arm_recipe(arm7, {"preset": "manipulation", "joints": ["a", "b"]})
    with pytest.raises(RecipeError, match=f"layout.joints: a, b, but the joints of {arm7} are panda_joint1, "):
        recipe_from_dict(raw, path=tmp_path / "r.toml")


def test_recipes_load_without_their_datasets(tmp_path):
    # checked against the dataset once it is there; until then the PA10's six joints stand in
    case = recipe_from_dict(arm_recipe(tmp_path / "not-yet"), path=tmp_path / "r.toml").cases[0]
    assert case.layout.joints is None and build_codec(case).width == 832


def test_a_layout_without_joint_fields_cannot_close_the_loop(tmp_path, arm7):
    lines = run_recipe_error(tmp_path, f"""
[dataset]
path = "{arm7}"
[layout]
fields = [{{ name = "i", dtype = "int32", role = "address" }}, {{ name = "seq_id", dtype = "int32" }}]
[encoding]
name = "nbc"
[protocol]
name = "manipulation-closed-loop"
""")
    assert lines == ["layout: the manipulation closed loop needs joint fields j1..jN in the item; the layout has none"]


def test_a_dataset_folder_that_is_not_readable_is_named(tmp_path):
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "manifest.json").write_text("{not json")
    lines = run_recipe_error(tmp_path, f"""
[dataset]
path = "{broken}"
[layout]
preset = "manipulation"
[encoding]
name = "nbc"
[protocol]
name = "manipulation-closed-loop"
""")
    assert len(lines) == 1 and lines[0].startswith(f"dataset.path: {broken / 'manifest.json'}: unreadable")


@pytest.mark.parametrize(("layout", "message"), [
    ('{ preset = "navigation", pose = false }', "layout: 'joints' and 'pose' apply to the manipulation preset only"),
    ('{ preset = "manipulation", joints = ["a", "a"] }', "layout: 'joints' must name distinct joints, got ['a', 'a']"),
])
def test_joints_and_pose_keys_are_checked(tmp_path, layout, message):
    lines = run_recipe_error(tmp_path, f"""
layout = {layout}
[dataset]
path = "{tmp_path / 'not-yet'}"
[encoding]
name = "nbc"
[protocol]
name = "manipulation-closed-loop"
""")
    assert lines == [message]


def test_dataset_whose_joint_names_disagree_with_its_arrays_is_one_line(tmp_path):
    import json

    folder = saved(manipulation_dataset(), tmp_path / "arm")
    manifest = json.loads((folder / "manifest.json").read_text())
    manifest["joint_names"] = ["a", "b"]
    (folder / "manifest.json").write_text(json.dumps(manifest))
    result = CliRunner().invoke(main, ["info", str(folder)])
    assert result.exit_code == 1 and "Traceback" not in result.output
    assert result.stderr.strip() == f"error: {folder / 'manifest.json'}: field joint_names lists 2 joints; the arrays hold 6"
