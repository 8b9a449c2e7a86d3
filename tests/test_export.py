"""`sdmtool export`: results -> MCAP read back with the mcap reader (schemas decoded from the file
itself), checked against the result's arrays and its dataset; bad results refused with one line."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from recipe_texts import START_NEAR, THEORY_VARIANT, arm_variant, nav_variant, variants_text

from sdmtool.cli import main
from sdmtool.dataset import Dataset, Sequence, load_dataset
from sdmtool.experiments.metrics import query_distances, query_positions
from sdmtool.export import export_results
from sdmtool.export.drive import drive
from sdmtool.export.inputs import ExportInput
from sdmtool.export.topics import topic_names
from sdmtool.export.writer import encode_mcap
from sdmtool.recipe.load import load_recipe
from sdmtool.results.files import encode_result, load_results, write_result
from sdmtool.runs import runner

RECIPE = variants_text(
    "mini",
    nav_variant("nav", "nbc", 'copies = 1, radius = "dynamic"'),
    nav_variant("blend", "arithmetic", "copies = 1, radius = 1e9, learn_radius = 1e9", test='["t1"]'),
    arm_variant("arm", "nbc", "copies = 2, radius = 10", START_NEAR),
    THEORY_VARIANT,
)


def rewrite(path: Path, record: dict) -> None:
    """Write an edited record with a matching checksum: what the export's own checks must catch
    (a plain hand edit is refused earlier, as a damaged file)."""
    path.write_bytes(encode_result(record, record.get("arrays_sha256")))


@pytest.fixture(scope="module")
def results(tmp_path_factory, data_dir) -> Path:
    """One finished result per case of the recipe above (run once per module)."""
    root = tmp_path_factory.mktemp("export")
    recipe_path = root / "mini.toml"
    recipe_path.write_text(RECIPE.format(nav=data_dir / "nav", arm=data_dir / "arm"))
    summary = runner.run_planned(runner.plan(load_recipe(recipe_path), root / "results"), progress=False)
    assert summary.ok, summary.failed
    return root / "results" / "mini"


def result_copy(results: Path, case: str, dest: Path) -> Path:
    """A copy of one result and its side file, safe to damage."""
    dest.mkdir(parents=True, exist_ok=True)
    for suffix in (".json", ".npz"):
        src = results / f"{case}{suffix}"
        if src.exists():
            shutil.copy(src, dest / src.name)
    return dest / f"{case}.json"


class JsonDecoders(McapDecoderFactory):
    """JSON messages with a JSON schema, as Foxglove reads them."""

    def decoder_for(self, message_encoding, schema):
        if message_encoding == "json" and schema is not None and schema.encoding == "jsonschema":
            return json.loads
        return None


def read_back(path: Path) -> dict:
    """Everything in an MCAP file, decoded through the schemas it embeds."""
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory(), JsonDecoders()])
        summary = reader.get_summary()
        schemas = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        counts = {c.topic: summary.statistics.channel_message_counts[i] for i, c in summary.channels.items()}
        messages: dict[str, list] = {}
        for _schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            messages.setdefault(channel.topic, []).append((message.log_time, decoded))
        f.seek(0)
        metadata = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    return {"schemas": schemas, "counts": counts, "messages": messages, "metadata": metadata}


def assert_times_increase(content: dict) -> None:
    for topic, items in content["messages"].items():
        times = [t for t, _ in items]
        assert all(b > a for a, b in zip(times, times[1:], strict=False)), topic


def assert_provenance(content: dict, record: dict) -> None:
    case = content["metadata"]["sdmtool.case"]
    assert case["recipe"] == record["case"]["recipe"] and case["case"] == record["case"]["name"]
    assert case["hash"] == record["hash"] and case["dataset_sha256"] == record["dataset"]["sha256"]
    assert json.loads(case["case_json"]) == record["case"]
    assert content["metadata"]["sdmtool.versions"] == record["versions"]


def test_replay_export_reads_back_frame_by_frame(results, tmp_path, data_dir):
    out = tmp_path / "nav.mcap"
    summary = export_results([results / "nav.json"], out)
    assert summary.written == [out]
    (result,) = load_results([results / "nav.json"])
    arrays, record = result.arrays(), result.record
    dataset = load_dataset(data_dir / "nav")
    runs = {s.label: s.fields for s in dataset.sequences}
    content = read_back(out)
    expected = {f"/replay/{r}/{what}" for r in ("t1", "t2") for what in ("test_view", "recalled_view", "frame")}
    assert set(content["schemas"]) == expected
    for run in ("t1", "t2"):
        n = len(runs[run]["image"])
        assert content["schemas"][f"/replay/{run}/test_view"] == "foxglove.RawImage"
        assert content["schemas"][f"/replay/{run}/recalled_view"] == "foxglove.RawImage"
        assert content["schemas"][f"/replay/{run}/frame"] == "sdmtool.ReplayFrame"
        for what in ("test_view", "recalled_view", "frame"):
            assert content["counts"][f"/replay/{run}/{what}"] == n
        # on the run's own timeline, frame by frame
        test_views = content["messages"][f"/replay/{run}/test_view"]
        assert [t for t, _ in test_views] == runs[run]["log_time_ns"].tolist()
        first = test_views[3][1]
        assert (first.width, first.height, first.encoding) == (20, 16, "mono8")
        assert first.timestamp.ToNanoseconds() == runs[run]["stamp_ns"][3]
        np.testing.assert_array_equal(np.frombuffer(first.data, np.uint8).reshape(16, 20), runs[run]["image"][3])
        recalled = content["messages"][f"/replay/{run}/recalled_view"]
        held = arrays[f"closest_item/{run}"]
        for k in (0, n - 1):
            view = np.frombuffer(recalled[k][1].data, np.uint8).reshape(16, 20)
            np.testing.assert_array_equal(view, runs["learn"]["image"][held[k]])
        frames = [d for _, d in content["messages"][f"/replay/{run}/frame"]]
        assert [f["predicted_index"] for f in frames] == arrays[f"predicted_index/{run}"].tolist()
        assert [f["activated"] for f in frames] == arrays[f"activated/{run}"].tolist()
        assert [f["fallback"] for f in frames] == arrays[f"fallback/{run}"].astype(int).tolist()
        assert [f["closest_item"] for f in frames] == held.tolist()
        np.testing.assert_array_equal([[f["dist_closest"], f["dist_second"], f["dist_mean"]] for f in frames], arrays[f"frame_distances/{run}"])
        assert sum(f["step_back"] for f in frames) == next(r["errors"] for r in record["metrics"]["runs"] if r["run"] == run)
    assert_times_increase(content)
    assert_provenance(content, record)


def test_replay_arrays_hold_every_frame_and_the_queries_are_among_them(results, data_dir):
    # The export's per-frame arrays: the distance queries are rows of them, the fallbacks add up
    # to the metric, and the closest location of every nbc one-copy read holds a learnt item.
    (result,) = load_results([results / "nav.json"])
    arrays, metrics = result.arrays(), result.record["metrics"]
    rows = np.concatenate([arrays["frame_distances/t1"], arrays["frame_distances/t2"]])
    np.testing.assert_array_equal(arrays["query_distances"], rows[query_positions(len(rows), 10)])
    assert sum(int(arrays[f"fallback/{r}"].sum()) for r in ("t1", "t2")) == metrics["frames_read_from_nearest"]
    # with reallocation every location holds data: a read falls back exactly when none is in reach
    for run in ("t1", "t2"):
        np.testing.assert_array_equal(arrays[f"fallback/{run}"], arrays[f"activated/{run}"] == 0)
    assert np.all(arrays["closest_item/t1"] >= 0) and "closest_view/t1" not in arrays
    # closest = the smallest of all distances: the learnt run against itself is at distance 0
    assert query_distances(np.array([[3.0, 1.0, 2.0]]))[0, 0] == 1.0


def test_a_location_holding_a_blend_is_shown_as_stored(results, tmp_path):
    # One huge learning radius: every datum is written into the same location, averaged in.
    (result,) = load_results([results / "blend.json"])
    arrays = result.arrays()
    held = arrays["closest_item/t1"]
    assert np.all(held == -1) and arrays["closest_view/t1"].shape == (len(held), 16, 20)
    out = tmp_path / "blend.mcap"
    export_results([results / "blend.json"], out)
    recalled = read_back(out)["messages"]["/replay/t1/recalled_view"]
    np.testing.assert_array_equal(np.frombuffer(recalled[2][1].data, np.uint8).reshape(16, 20), arrays["closest_view/t1"][2])


def test_closed_loop_export_names_the_joints_and_gives_each_start_a_channel(results, tmp_path, data_dir):
    (result,) = load_results([results / "arm.json"])
    arrays, record = result.arrays(), result.record
    out = tmp_path / "arm.mcap"
    export_results([results / "arm.json"], out)
    content = read_back(out)
    starts = [c["start"] for c in record["metrics"]["convergence"]]
    expected = {"/closed_loop/learnt", "/closed_loop/noisy/recalled"} | {f"/closed_loop/start/{s.replace('#', '_')}" for s in starts}
    assert set(content["schemas"]) == expected and len(starts) == 40  # every frame of start-near
    assert content["schemas"]["/closed_loop/noisy/recalled"] == "sdmtool.ClosedLoopStep"
    assert content["counts"]["/closed_loop/learnt"] == len(arrays["learnt_joints"])
    assert content["counts"]["/closed_loop/noisy/recalled"] == record["metrics"]["runs"][0]["steps"]
    for entry in record["metrics"]["convergence"]:
        topic = f"/closed_loop/start/{entry['start'].replace('#', '_')}"
        assert content["schemas"][topic] == "sdmtool.StartStep" and content["counts"][topic] == entry["steps"]
    steps = [d for _, d in content["messages"]["/closed_loop/noisy/recalled"]]
    assert list(steps[0]["joints_deg"]) == [f"j{k}" for k in range(1, 7)]  # no names in this manifest
    np.testing.assert_array_equal([list(s["joints_deg"].values()) for s in steps], arrays["recalled_joints/noisy"])
    assert [s["predicted_index"] for s in steps] == arrays["predicted_index/noisy"].tolist()
    # step k sits at the learnt time of item k + 1, what a perfect loop recalls then
    learnt_times = load_dataset(data_dir / "arm").sequences[0].fields["log_time_ns"]
    assert content["messages"]["/closed_loop/noisy/recalled"][0][0] == learnt_times[1]
    assert [t for t, _ in content["messages"]["/closed_loop/learnt"]] == learnt_times.tolist()
    assert_times_increase(content)
    assert_provenance(content, record)


def test_closed_loop_joints_take_the_dataset_manifests_names(results, tmp_path, data_dir):
    # The manifest is outside the content hash: names added there reach the export.
    arm = tmp_path / "arm"
    shutil.copytree(data_dir / "arm", arm)
    manifest = json.loads((arm / "manifest.json").read_text())
    names = ["shoulder", "upper_arm", "elbow", "forearm", "wrist", "flange"]
    manifest["joint_names"] = names
    (arm / "manifest.json").write_text(json.dumps(manifest))
    path = result_copy(results, "arm", tmp_path / "r")
    record = json.loads(path.read_text())
    record["dataset"]["path"] = str(arm)
    rewrite(path, record)
    out = tmp_path / "arm.mcap"
    export_results([path], out)
    _, first = read_back(out)["messages"]["/closed_loop/learnt"][0]
    assert list(first["joints_deg"]) == names


def hand_made_drive(n: int = 6) -> dict[str, np.ndarray]:
    """The arrays docs say a navigation-closed-loop result holds: two starts along a route."""
    t0 = 1_700_000_000_000_000_000
    route = np.stack([np.linspace(0, 2, 5), np.zeros(5), np.zeros(5)], axis=1)
    arrays = {"learnt/pose": route}
    for s, start in enumerate(("a", "b")):
        arrays[f"drive/{start}/time_ns"] = t0 + np.arange(n, dtype=np.int64) * 250_000_000 + s
        arrays[f"drive/{start}/pose"] = np.stack([np.linspace(0, 2, n), np.full(n, 0.1 * s), np.linspace(0, 0.5, n)], axis=1)
        arrays[f"drive/{start}/predicted_index"] = np.array([0, 1, 1, 2, 1, 4][:n])
        arrays[f"drive/{start}/view"] = np.arange(n * 12 * 10, dtype=np.int64).reshape(n, 12, 10).astype(np.uint8)
    return arrays


def test_drive_export_is_a_3d_scene_with_the_views(tmp_path):
    arrays = hand_made_drive()
    empty = Dataset("navigation", [Sequence("learn", {})])
    inp = ExportInput(tmp_path / "drive.json", {"metrics": {}}, arrays, empty)
    out = tmp_path / "drive.mcap"
    out.write_bytes(encode_mcap(drive(inp).messages(), {"sdmtool.case": {"recipe": "hand"}}))
    content = read_back(out)
    assert content["schemas"] == {
        "/drive/route": "foxglove.PosesInFrame",
        **{f"/drive/{s}/{what}": schema for s in ("a", "b") for what, schema in (
            ("pose", "foxglove.PoseInFrame"), ("tf", "foxglove.FrameTransform"), ("view", "foxglove.RawImage"), ("step", "sdmtool.DriveStep"))},
    }
    assert content["counts"]["/drive/route"] == 1 and all(content["counts"][f"/drive/b/{w}"] == 6 for w in ("pose", "tf", "view", "step"))
    (_, route), = content["messages"]["/drive/route"]
    assert [p.position.x for p in route.poses] == arrays["learnt/pose"][:, 0].tolist()
    _, pose = content["messages"]["/drive/b/pose"][5]
    assert (pose.pose.position.x, pose.pose.position.y) == (2.0, 0.1)
    assert pose.pose.orientation.z == pytest.approx(np.sin(0.25)) and pose.frame_id == "world"
    _, tf = content["messages"]["/drive/a/tf"][0]
    assert (tf.parent_frame_id, tf.child_frame_id) == ("world", "robot_a")
    _, view = content["messages"]["/drive/a/view"][4]
    np.testing.assert_array_equal(np.frombuffer(view.data, np.uint8).reshape(12, 10), arrays["drive/a/view"][4])
    steps = [d for _, d in content["messages"]["/drive/a/step"]]
    assert [s["step_back"] for s in steps] == [0, 0, 0, 0, 1, 0]
    assert [t for t, _ in content["messages"]["/drive/b/step"]] == arrays["drive/b/time_ns"].tolist()
    assert_times_increase(content)


def test_drive_arrays_that_break_the_contract_are_one_line(tmp_path):
    empty = Dataset("navigation", [Sequence("learn", {})])
    arrays = hand_made_drive()
    arrays["drive/a/time_ns"] = arrays["drive/a/time_ns"][::-1].copy()
    with pytest.raises(Exception, match="drive/a/time_ns' must hold increasing step times"):
        drive(ExportInput(tmp_path / "d.json", {}, arrays, empty))
    arrays = hand_made_drive()
    del arrays["drive/b/view"]
    with pytest.raises(Exception, match="its arrays lack 'drive/b/view'"):
        drive(ExportInput(tmp_path / "d.json", {}, arrays, empty))


def test_export_is_deterministic(results, tmp_path):
    export_results([results / "nav.json"], tmp_path / "a.mcap")
    export_results([results / "nav.json"], tmp_path / "b.mcap")
    assert (tmp_path / "a.mcap").read_bytes() == (tmp_path / "b.mcap").read_bytes()


def test_topic_names_are_safe_and_distinct():
    assert topic_names("/r", ["run 1", "run#1", "ok.2", ""]) == ["/r/run_1", "/r/run_1_2", "/r/ok.2", "/r/_"]


# --- the command ------------------------------------------------------------------------------


def run_export(*args: str):
    return CliRunner().invoke(main, ["export", *args])


def test_cli_exports_a_folder_one_file_per_case_and_skips_theory(results, tmp_path):
    result = run_export(str(results), "--out", str(tmp_path / "out"))
    assert result.exit_code == 0, result.output
    written = sorted(p.relative_to(tmp_path / "out").as_posix() for p in (tmp_path / "out").rglob("*.mcap"))
    assert written == ["mini/arm.mcap", "mini/blend.mcap", "mini/nav.mcap"]
    assert "skipped: " in result.output and "theory.json: protocol 'theory-activation' has no frames" in result.output
    # a second export refuses to overwrite, --force replaces
    again = run_export(str(results), "--out", str(tmp_path / "out"))
    assert again.exit_code == 1 and "exists already; refusing to overwrite it (use --force)" in again.output
    assert run_export(str(results), "--out", str(tmp_path / "out"), "--force").exit_code == 0


def test_cli_error_paths_are_one_line_and_write_nothing(results, tmp_path):
    def refused(args, code, text):
        out = tmp_path / "never.mcap"
        result = run_export(*map(str, args), "--out", str(out))
        assert result.exit_code == code, result.output
        lines = result.output.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: ") and text in lines[0], result.output
        assert not out.exists() and not list(out.parent.glob(".never.mcap*"))

    refused([tmp_path / "nothing-here.json"], 1, "no such results file or folder")
    refused([results], 2, "one .mcap file holds one result, and there are 3 to export")
    refused([results / "theory.json"], 1, "protocol 'theory-activation' has no frames or steps to export")

    lost = result_copy(results, "nav", tmp_path / "lost")
    lost.with_suffix(".npz").unlink()
    refused([lost], 1, "nav.npz: missing; the arrays beside nav.json are needed to export it")

    by_hand = result_copy(results, "nav", tmp_path / "by-hand")
    text = by_hand.read_text()
    assert '"copies": 1' in text
    by_hand.write_text(text.replace('"copies": 1', '"copies": 5', 1))  # by hand: no new checksum
    refused([by_hand], 1, "damaged result file (its checksum does not match its content)")

    edited = result_copy(results, "nav", tmp_path / "case-edited")
    record = json.loads(edited.read_text())
    record["case"]["memory"]["copies"] = 5
    rewrite(edited, record)
    refused([edited], 1, "edited since it was written (its hash does not match its case and dataset)")

    metric = result_copy(results, "nav", tmp_path / "metric-edited")
    record = json.loads(metric.read_text())
    record["metrics"]["runs"][1]["errors"] += 1
    rewrite(metric, record)
    refused([metric], 1, "metrics.runs[t2].errors is")

    older = result_copy(results, "nav", tmp_path / "older")
    with np.load(older.with_suffix(".npz")) as z:
        kept = {k: z[k] for k in z.files if not k.startswith("frame_distances/")}
    write_result(older, json.loads(older.read_text()), kept)  # consistent, but without the new arrays
    refused([older], 1, "its arrays lack 'frame_distances/t1' (written by an older sdmtool, or edited)")

    moved = result_copy(results, "nav", tmp_path / "moved")
    record = json.loads(moved.read_text())
    record["dataset"]["path"] = str(tmp_path / "no-dataset")
    rewrite(moved, record)
    refused([moved], 1, "no-dataset")


def test_a_bad_result_in_a_folder_stops_the_export_before_any_file_is_written(results, tmp_path):
    folder = tmp_path / "mixed"
    for case in ("nav", "arm"):
        result_copy(results, case, folder)
    (folder / "nav.npz").unlink()  # cases go in name order: arm is ready before nav is refused
    result = run_export(str(folder), "--out", str(tmp_path / "out"))
    assert result.exit_code == 1 and "nav.npz: missing" in result.output
    assert not (tmp_path / "out").exists()


def test_cli_info_lists_an_exported_files_topics(results, tmp_path):
    # `sdmtool info` reads a plain (non-ROS) MCAP from its summary and message indexes; that
    # reader (sdmtool/sources/index.py) is on its way from another branch.
    pytest.importorskip("sdmtool.sources.index", reason="info from the MCAP index has not landed yet")
    out = tmp_path / "nav.mcap"
    export_results([results / "nav.json"], out)
    result = CliRunner().invoke(main, ["info", str(out)])
    assert result.exit_code == 0, result.output
    assert "6 topic(s)" in result.output
    for run in ("t1", "t2"):
        assert any(line.split()[:3] == [f"/replay/{run}/test_view", "foxglove.RawImage", "12"] for line in result.output.splitlines())
        assert any(line.split()[:3] == [f"/replay/{run}/frame", "sdmtool.ReplayFrame", "12"] for line in result.output.splitlines())


# --- the Foxglove layout ----------------------------------------------------------------------

LAYOUT = Path(__file__).resolve().parent.parent / "docs" / "foxglove-layout.json"
# The layout names the reference runs (recipes/replay.toml, table4.toml); here they stand for the test's runs.
LAYOUT_RUNS = {"lizard_repeat1": "t1", "pa10_noisy": "noisy", "pa10_starts_near_0": "start-near_0",
               "pa10_starts_far_0": "start-near_1", "route-0": "a"}


def layout_references(node) -> list[str]:
    """Every topic or message path (`/topic.field.sub`) a layout's panels name."""
    found = []
    if isinstance(node, dict):
        for key, value in node.items():
            if key in ("imageTopic", "value") and isinstance(value, str):
                found.append(value)
            elif key == "topics" and isinstance(value, dict):
                found += list(value)
            else:
                found += layout_references(value)
    elif isinstance(node, list):
        for value in node:
            found += layout_references(value)
    return found


def panels_in(node) -> set[str]:
    if isinstance(node, str):
        return {node}
    return panels_in(node["first"]) | panels_in(node["second"])


def test_the_foxglove_layout_names_only_topics_and_fields_the_export_writes(results, tmp_path):
    export_results([results / "nav.json"], tmp_path / "nav.mcap")
    export_results([results / "arm.json"], tmp_path / "arm.mcap")
    empty = Dataset("navigation", [Sequence("learn", {})])
    drive_out = drive(ExportInput(tmp_path / "d.json", {}, hand_made_drive(), empty))
    (tmp_path / "drive.mcap").write_bytes(encode_mcap(drive_out.messages(), {}))
    first = {}
    for name in ("nav", "arm", "drive"):
        for topic, items in read_back(tmp_path / f"{name}.mcap")["messages"].items():
            first[topic] = items[0][1]
    layout = json.loads(LAYOUT.read_text())
    references = layout_references(layout["configById"])
    assert len(references) > 20
    recipes = LAYOUT.parent.parent / "recipes"
    table4 = (recipes / "table4.toml").read_text() + (recipes / "replay.toml").read_text()
    assert all(f'"{label}"' in table4 for label in ("lizard_repeat1", "pa10_noisy", "pa10_starts_near", "pa10_starts_far"))
    drive_recipe = (LAYOUT.parent.parent / "recipes" / "drive.toml").read_text()
    assert 'name = "route"' in drive_recipe  # the layout's drive, route-0, is the first from the route's own start
    for reference in references:
        topic, _, field_path = reference.partition(".")
        mapped = "/".join(LAYOUT_RUNS.get(p, p) for p in topic.split("/"))
        assert mapped in first, reference
        message = first[mapped]
        for name in filter(None, field_path.split(".")):
            message = message[name] if isinstance(message, dict) else getattr(message, name)
        assert isinstance(message, (int, float)) or not field_path, reference
    tabs = layout["configById"][layout["layout"]]["tabs"]
    used = set().union(*(panels_in(t["layout"]) for t in tabs)) | {layout["layout"]}
    assert used == set(layout["configById"])
