"""Folders of frames and the benchmark layout as recordings, the navigation pose field, and the
frames report (size from -> to, aspect, equalisation). Everything is written in tmp_path from tiny
generated images (cv2.imwrite) and recordings (tests/fixtures_recordings.py)."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from fixtures_recordings import T0, Msg, navigation_streams, quaternion_from_rpy, write_recording

from sdmtool.cli import main
from sdmtool.dataset import ingest, load_dataset
from sdmtool.sources.frames import natural_key

ROOT = Path(__file__).resolve().parents[1]


def _tree(root):
    return sorted(p.relative_to(root) for p in root.rglob("*"))


def run_cli(*args):
    return CliRunner().invoke(main, ["ingest", *map(str, args)])


def one_error_line(result) -> str:
    assert "Traceback" not in result.output, result.output
    errors = [line for line in result.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, result.stderr
    assert result.stderr.rstrip("\n").splitlines()[-1] == errors[0]
    return errors[0]


def frame(k: int, height: int = 24, width: int = 32) -> np.ndarray:
    """A BGR frame that differs from frame to frame."""
    y, x = np.mgrid[0:height, 0:width]
    return np.stack([(x * 7 + 11 * k) % 256, (y * 9 + 5 * k) % 256, (x + y + 23 * k) % 256], axis=-1).astype(np.uint8)


def write_frames(folder: Path, names, *, height: int = 24, width: int = 32) -> dict[str, np.ndarray]:
    """One image file per name (its content from the name's position), returned by name."""
    folder.mkdir(parents=True, exist_ok=True)
    written = {}
    for k, name in enumerate(names):
        img = frame(k, height, width)
        if name.endswith(".pgm"):
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        assert cv2.imwrite(str(folder / name), img)
        written[name] = img
    return written


def expected(img: np.ndarray, size=None, equalise=True) -> np.ndarray:
    # size None: ingest's default, which keeps these small frames as they are (within 80x64)
    grey = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    small = grey if size is None else cv2.resize(grey, size, interpolation=cv2.INTER_AREA)
    return cv2.equalizeHist(small) if equalise else small


# ---- a folder of frames ----


def test_natural_order_key():
    names = ["frame10.png", "frame2.png", "frame1.png", "Frame3.png", "frame002.png", "a.png"]
    assert sorted(names, key=natural_key) == ["a.png", "frame1.png", "frame002.png", "frame2.png", "Frame3.png", "frame10.png"]


def test_folder_is_read_in_natural_order_with_a_nominal_clock(tmp_path):
    names = ["frame10.png", "frame2.png", "frame1.jpg", "frame3.bmp", "frame11.pgm"]
    written = write_frames(tmp_path / "run", names)
    (tmp_path / "run" / "notes.txt").write_text("not a frame")
    out = tmp_path / "ds"
    result = run_cli(tmp_path / "run", "--kind", "navigation", "--out", out)
    assert result.exit_code == 0, (result.output, result.exception)
    order = ["frame1.jpg", "frame2.png", "frame3.bmp", "frame10.png", "frame11.pgm"]
    ds = load_dataset(out)
    f = ds.sequences[0].fields
    assert [s.label for s in ds.sequences] == ["run"]
    for k, name in enumerate(order):
        if name.endswith(".jpg"):  # lossy: the decoded file, not the array written, is the frame
            want = expected(cv2.imread(str(tmp_path / "run" / name)))
        else:
            want = expected(written[name])
        np.testing.assert_array_equal(f["image"][k], want, err_msg=name)
    assert f["stamp_ns"].tolist() == [k * 100_000_000 for k in range(5)] == f["log_time_ns"].tolist()
    assert bytes(f["motion"]) == b"UUUUU" and "pose" not in f
    assert f["i"].tolist() == list(range(5))
    assert f"{tmp_path / 'run'}: 5 frames, frame1.jpg .. frame11.pgm in natural order" in result.stderr
    assert "frame times: nominal 10 Hz clock from 0 s (no times.csv, timestamps.csv or poses.csv in the folder)" in result.stderr
    entry = ds.manifest["sequences"][0]
    assert entry["input"] == "folder of frames" and entry["motion_source"] == "none (a folder of frames): all U"


def test_poses_csv_gives_times_and_the_pose_field(tmp_path):
    names = [f"img{k}.png" for k in (1, 2, 3, 10)]
    write_frames(tmp_path / "run", names)
    # rows in another order than the files': they are matched by name
    (tmp_path / "run" / "poses.csv").write_text(
        "file,timestamp,x,y,yaw,comment\n"
        "img10.png,1700000001.75,3.0,0.5,30,d\n"
        "img1.png,1700000000.25,0.0,0.0,0,a\n"
        "img3.png,1700000001.125,2.0,0.25,20,c\n"
        "img2.png,1700000000.5,1.0,0.0,-10,b\n"
    )
    lines = []
    ds = ingest([tmp_path / "run"], kind="navigation", out=tmp_path / "ds", notify=lines.append)
    f = load_dataset(tmp_path / "ds").sequences[0].fields
    assert f["stamp_ns"].tolist() == [1700000000_250000000, 1700000000_500000000, 1700000001_125000000, 1700000001_750000000]
    assert f["pose"].dtype == np.float64 and f["pose"].shape == (4, 6)
    np.testing.assert_array_equal(f["pose"], [[0, 0, 0, 0, 0, 0], [1, 0, 0, 0, 0, -10], [2, 0.25, 0, 0, 0, 20], [3, 0.5, 0, 0, 0, 30]])
    assert bytes(f["motion"]) == b"UUUU"
    assert any(line.endswith("frame times: from poses.csv, column timestamp (seconds)") for line in lines)
    assert any(line.endswith("pose from poses.csv, columns x, y, yaw; z, roll, pitch 0") for line in lines)
    assert any("columns comment of poses.csv ignored" in line for line in lines)
    assert ds.manifest["sequences"][0]["times"]["file"] == "poses.csv"


def test_times_csv_by_index_in_nanoseconds_with_six_pose_columns(tmp_path):
    write_frames(tmp_path / "run", ["b2.png", "b1.png", "b10.png"])
    (tmp_path / "run" / "times.csv").write_text(
        "#index,timestamp [ns],x,y,z,roll,pitch,yaw\n2,300,7,8,9,1,2,3\n0,100,1,2,3,4,5,6\n1,200,,,,,,\n"
    )
    ds = ingest([tmp_path / "run"], kind="navigation")
    f = ds.sequences[0].fields
    assert f["stamp_ns"].tolist() == [100, 200, 300]
    np.testing.assert_array_equal(f["pose"][[0, 2]], [[1, 2, 3, 4, 5, 6], [7, 8, 9, 1, 2, 3]])
    assert np.isnan(f["pose"][1]).all()  # a row without a pose: NaN, as an unmatched pose


def test_pose_topic_none_skips_the_csv_pose(tmp_path):
    write_frames(tmp_path / "run", ["1.png", "2.png"])
    (tmp_path / "run" / "poses.csv").write_text("x,y,yaw\n0,0,0\n1,1,90\n")
    ds = ingest([tmp_path / "run"], kind="navigation", pose_topic="none")
    assert "pose" not in ds.sequences[0].fields
    assert ds.sequences[0].fields["stamp_ns"].tolist() == [0, 100_000_000]  # no time column: nominal clock


def test_folders_and_a_bag_make_one_dataset_in_input_order(tmp_path):
    write_frames(tmp_path / "learn", ["1.png", "2.png", "3.png"])
    bag = write_recording(tmp_path, "replay", "bag", navigation_streams(n=4))
    write_frames(tmp_path / "other", ["x1.png", "x2.png"], height=48, width=64)
    ds = ingest([tmp_path / "learn", bag, tmp_path / "other"], kind="navigation", out=tmp_path / "ds")
    loaded = load_dataset(tmp_path / "ds")
    assert [s.label for s in loaded.sequences] == ["learn", "replay", "other"]
    assert [len(s) for s in loaded.sequences] == [3, 4, 2]
    assert [int(s.fields["seq_id"][0]) for s in loaded.sequences] == [0, 1, 2]
    assert loaded.sha256 == ds.sha256
    assert [s["path"] for s in loaded.manifest["sources"]] == [str(tmp_path / "learn"), str(bag), str(tmp_path / "other")]


@pytest.mark.parametrize(
    ("make", "says"),
    [
        (lambda d: (d / "3.png").write_bytes(b"\x89PNG not really"), "3.png: not a decodable image (15 bytes); expected a PNG, JPEG"),
        (lambda d: cv2.imwrite(str(d / "3.png"), frame(3, 12, 16)), "3.png: image size 16x12 differs from 32x24 of 1.png; expected one size per folder"),
        (lambda d: (d / "times.csv").write_text("timestamp\n1\n1\n2\n"), "times.csv, line 3: time of 2.png is not after that of 1.png (line 2)"),
        (lambda d: (d / "times.csv").write_text("timestamp\n1700000000000000000\n2\n3\n"), "times.csv, line 2: time 1700000000000000000 is too large for seconds"),
        (lambda d: (d / "times.csv").write_text("file,timestamp\n1.png,1\n9.png,2\n"), "times.csv, line 3: file '9.png' is not a frame of"),
        (lambda d: (d / "times.csv").write_text("file,timestamp\n1.png,1\n2.png,2\n"), "times.csv: no time for 1 frame(s) (3.png); expected one row per frame"),
    ],
)
def test_bad_folder_inputs_are_one_line_and_write_nothing(tmp_path, make, says):
    folder = tmp_path / "run"
    write_frames(folder, ["1.png", "2.png", "3.png"])
    make(folder)
    before = _tree(tmp_path)
    result = run_cli(folder, "--kind", "navigation", "--out", tmp_path / "ds")
    assert result.exit_code == 1, (result.output, result.exception)
    line = one_error_line(result)
    assert line.startswith(f"error: {folder}") and says in line, line
    assert _tree(tmp_path) == before


def test_a_folder_of_nothing_is_refused_as_before(tmp_path):
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "a.txt").write_text("x")
    result = run_cli(tmp_path / "docs", "--kind", "navigation", "--out", tmp_path / "ds")
    assert result.exit_code == 1
    line = one_error_line(result)
    assert f"{tmp_path / 'docs'}: folder is not a bag (no metadata.yaml), nor a folder of frames" in line
    assert not (tmp_path / "ds").exists()


def test_frames_need_kind_navigation(tmp_path):
    write_frames(tmp_path / "run", ["1.png"])
    result = run_cli(tmp_path / "run", "--kind", "manipulation", "--out", tmp_path / "ds")
    assert result.exit_code == 2
    assert one_error_line(result) == f"error: {tmp_path / 'run'}: a folder of frames is a navigation run; expected --kind navigation"


# ---- the benchmark layout ----

REF, QUERY = 6, 4


def make_bench(root: Path, ref="reference", query="query") -> Path:
    write_frames(root / ref, [f"r{k}.png" for k in range(REF)])
    write_frames(root / query, [f"q{k}.jpg" for k in range(QUERY)], height=48, width=64)
    return root


def object_rows(rows) -> np.ndarray:
    arr = np.empty(len(rows), dtype=object)
    for k, row in enumerate(rows):
        arr[k] = row
    return arr


def test_benchmark_with_npy_rows(tmp_path):
    bench = make_bench(tmp_path / "bench", "ref", "queries")
    # VPR-Bench style: (query, [references]) rows; numpy ints and arrays inside; query 2 absent
    np.save(bench / "gt.npy", object_rows([(0, [1, 0]), (np.int64(1), np.array([3])), (3, [5, 2, 4])]), allow_pickle=True)
    out = tmp_path / "ds"
    result = run_cli(bench, "--kind", "navigation", "--out", out)
    assert result.exit_code == 0, (result.output, result.exception)
    ds = load_dataset(out)
    assert [s.label for s in ds.sequences] == ["ref", "queries"]
    assert [len(s) for s in ds.sequences] == [REF, QUERY]
    assert "truth" not in ds.sequences[0].fields
    truth = ds.sequences[1].fields["truth"]
    assert truth.dtype == np.int64 and truth.shape == (QUERY, 3)
    assert truth.tolist() == [[0, 1, -1], [3, -1, -1], [-1, -1, -1], [2, 4, 5]]
    note = ds.manifest["sequences"][1]["truth"]
    assert note["reference"] == "ref" and note["file"] == str(bench / "gt.npy") and note["layout"] == "npy rows"
    assert note["queries_with_truth"] == 3 and note["max_references"] == 3
    assert [e["role"] for e in ds.manifest["sequences"]] == ["reference", "query"]
    assert ds.manifest["sources"][-1]["path"] == str(bench / "gt.npy")
    assert (f"{bench}: benchmark: reference ref/ ({REF} frames), query queries/ ({QUERY} frames), truth gt.npy "
            "(npy rows: 3 of 4 queries with a true place, up to 3 each)") in result.stderr
    # the query frames keep their own size in the report, and go to the reference's 32x24
    assert f"{bench / 'queries'}: frames 64x48 (4:3) -> 32x24 (4:3): aspect kept" in result.stderr


def test_benchmark_with_a_boolean_matrix(tmp_path):
    bench = make_bench(tmp_path / "bench", "database", "query")
    matrix = np.zeros((QUERY, REF), bool)
    matrix[0, [2, 3]] = matrix[3, 5] = True
    np.save(bench / "ground_truth.npy", matrix)
    ds = ingest([bench], kind="navigation")
    assert ds.sequences[1].fields["truth"].tolist() == [[2, 3], [-1, -1], [-1, -1], [5, -1]]
    assert ds.manifest["sequences"][1]["truth"]["layout"] == "npy boolean matrix"


def test_benchmark_with_csv_truth(tmp_path):
    bench = make_bench(tmp_path / "bench")
    (bench / "gt.csv").write_text("query,references\n# a comment\n0,1 2\n1,3;4;5\n\n2,\n3,0\n")
    out = tmp_path / "ds"
    assert run_cli(bench, "--kind", "navigation", "--out", out).exit_code == 0
    ds = load_dataset(out)
    assert [s.label for s in ds.sequences] == ["reference", "query"]
    assert ds.sequences[1].fields["truth"].tolist() == [[1, 2, -1], [3, 4, 5], [-1, -1, -1], [0, -1, -1]]
    assert ds.manifest["sequences"][1]["truth"]["reference"] == "reference"


def test_truth_with_no_references_anywhere_has_one_column(tmp_path):
    bench = make_bench(tmp_path / "bench")
    (bench / "gt.csv").write_text("0,\n")
    ds = ingest([bench], kind="navigation")
    assert ds.sequences[1].fields["truth"].tolist() == [[-1]] * QUERY


def _evil_pickle(path):
    class Boom:
        def __reduce__(self):
            return (Path.touch, (path.parent / "pwned",))

    np.save(path, object_rows([(0, Boom())]), allow_pickle=True)


@pytest.mark.parametrize(
    ("name", "write", "says"),
    [
        ("gt.npy", lambda p: np.save(p, object_rows([(0, [1]), (1, [REF])]), allow_pickle=True),
         f"gt.npy, row 1: reference index {REF} is out of range; expected 0 to {REF - 1} ({REF} frames in"),
        ("gt.csv", lambda p: p.write_text("0,1\n4,2\n"),
         f"gt.csv, line 2: query index {QUERY} is out of range; expected 0 to {QUERY - 1} ({QUERY} frames in"),
        ("gt.csv", lambda p: p.write_text("0,1\n0,2\n"), "gt.csv, line 2: query index 0 is repeated; expected one row per query"),
        ("gt.csv", lambda p: p.write_text("0,-1\n"), "gt.csv, line 1: reference index -1 is out of range"),
        ("gt.npy", lambda p: p.write_bytes(b"\x93NUMPY garbage"), "gt.npy: not a readable .npy file ("),
        ("gt.npy", lambda p: p.write_bytes(b""), "gt.npy: file is empty (0 bytes)"),
        ("gt.npy", lambda p: np.save(p, np.zeros((3, 3), np.int32)), "gt.npy: int32 array of shape (3, 3); expected an object array"),
        ("gt.npy", lambda p: np.save(p, np.zeros((QUERY, REF + 1), bool)), f"gt.npy: boolean matrix of shape ({QUERY}, {REF + 1}); expected ({QUERY}, {REF})"),
        ("gt.npy", _evil_pickle, "gt.npy: not a readable .npy file (it would load"),
        ("gt.csv", lambda p: p.write_bytes(b"\xff\xfe\x00bad"), "gt.csv: cannot be read as UTF-8 text"),
        ("gt.csv", lambda p: p.write_text("0,1,2\n"), "gt.csv, line 1: 3 fields; expected two, query,references"),
    ],
)
def test_bad_truth_is_one_line_and_writes_nothing(tmp_path, name, write, says):
    bench = make_bench(tmp_path / "bench")
    write(bench / name)
    before = _tree(tmp_path)
    result = run_cli(bench, "--kind", "navigation", "--out", tmp_path / "datasets" / "ds")
    assert result.exit_code == 1, (result.output, result.exception)
    line = one_error_line(result)
    assert line.startswith(f"error: {bench / name}") and says in line, line
    assert _tree(tmp_path) == before  # no output folder, no staging, and the pickle ran nothing
    assert "natural order" not in result.stderr  # the truth is checked before any folder is read


@pytest.mark.parametrize(
    ("arrange", "says"),
    [
        (lambda b: None, "0 ground-truth files (none); expected exactly one"),
        (lambda b: [(b / "gt.csv").write_text("0,1\n"), (b / "gt.npy").write_bytes(b"x")], "2 ground-truth files (gt.npy, gt.csv)"),
        (lambda b: (b / "query").rename(b / "elsewhere"), "0 query folders (none); expected exactly one"),
    ],
)
def test_incomplete_benchmark_layout(tmp_path, arrange, says):
    bench = make_bench(tmp_path / "bench")
    arrange(bench)
    result = run_cli(bench, "--kind", "navigation", "--out", tmp_path / "ds")
    assert result.exit_code == 1
    assert says in one_error_line(result)
    assert not (tmp_path / "ds").exists()


def test_benchmark_is_the_only_path_and_takes_no_rate(tmp_path):
    bench = make_bench(tmp_path / "bench")
    (bench / "gt.csv").write_text("0,1\n")
    write_frames(tmp_path / "more", ["1.png"])
    result = run_cli(bench, tmp_path / "more", "--kind", "navigation", "--out", tmp_path / "ds")
    assert result.exit_code == 2 and "a benchmark folder is a whole dataset" in one_error_line(result)
    result = run_cli(bench, "--kind", "navigation", "--out", tmp_path / "ds", "--rate", "5")
    assert result.exit_code == 2 and "--rate does not apply to the benchmark" in one_error_line(result)
    result = run_cli(bench, "--kind", "navigation", "--out", tmp_path / "ds", "--label", "one")
    assert result.exit_code == 2 and "--label given 1 time(s) for 2 run(s)" in one_error_line(result)
    result = run_cli(bench, "--kind", "navigation", "--out", tmp_path / "ds", "--label", "map", "--label", "live")
    assert result.exit_code == 0, result.output
    ds = load_dataset(tmp_path / "ds")
    assert [s.label for s in ds.sequences] == ["map", "live"] and ds.manifest["sequences"][1]["truth"]["reference"] == "map"


# ---- navigation recordings: the pose field, aligned to the frames ----


def _poses_at(stamps_ns):
    """PoseStamped-like fields at the given stamps; x is the stamp in seconds from T0, yaw 2 deg per step."""
    out = []
    for k, t in enumerate(stamps_ns):
        q = quaternion_from_rpy(0.0, 0.0, np.radians(2.0 * k))
        out.append({"stamp_ns": int(t), "position": ((t - T0) / 1e9, 1.0, 0.0), "orientation": q})
    return out


@pytest.mark.parametrize("pose_kind", ["pose", "odometry"])
def test_navigation_pose_is_the_nearest_pose_in_time(tmp_path, pose_kind):
    streams = navigation_streams(n=6, period_ns=500_000_000)  # frames at 2 Hz
    del streams["/cmd_vel"]
    pose_stamps = T0 + np.arange(30) * 100_000_000 + 30_000_000  # 10 Hz, 30 ms after each tick
    streams["/ground_truth"] = [Msg("pose", int(t), f) for t, f in zip(pose_stamps, _poses_at(pose_stamps), strict=True)]
    streams["/odom"] = [Msg("odometry", int(t), {**f, "position": (0.0, 0.0, 0.0)}) for t, f in zip(pose_stamps, _poses_at(pose_stamps), strict=True)]
    topic = "/ground_truth" if pose_kind == "pose" else "/odom"
    path = write_recording(tmp_path, "run", "bag", streams)
    out = tmp_path / "ds"
    result = run_cli(path, "--kind", "navigation", "--out", out, "--pose-topic", topic)
    assert result.exit_code == 0, (result.output, result.exception)
    f = load_dataset(out).sequences[0].fields
    assert f["pose"].dtype == np.float64 and f["pose"].shape == (6, 6)
    frames = f["stamp_ns"]
    nearest = np.abs(pose_stamps[None, :] - frames[:, None]).argmin(axis=1)
    assert nearest.tolist() == [5 * k for k in range(6)]
    want_x = (pose_stamps[nearest] - T0) / 1e9 if pose_kind == "pose" else np.zeros(6)
    np.testing.assert_allclose(f["pose"][:, 0], want_x, atol=1e-12)
    np.testing.assert_allclose(f["pose"][:, 5], 2.0 * nearest, atol=1e-9)
    assert f"pose {topic} -> /camera/image: matched 6 of 6 (max dt 30.0 ms" in result.stderr
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["sequences"][0]["topics"]["pose"]["name"] == topic


def test_shipped_navigation_recording_keeps_its_pose_aligned(tmp_path):
    bag = ROOT / "datasets/recordings/navigation/lizard_repeat1.bag"
    if not bag.is_file():
        pytest.skip("shipped recordings not generated")
    from sdmtool.sources.convert import pose6
    from sdmtool.sources.read import Recording

    ds = ingest([bag], kind="navigation", image_topic="/camera/image_raw/compressed")
    f = ds.sequences[0].fields
    with Recording(bag) as rec:
        messages = list(rec.messages(["/ground_truth/pose"]))
    stamps = np.array([m.stamp_ns for m in messages])
    poses = np.stack([pose6(m.msg, m.msgtype) for m in messages])
    nearest = np.abs(stamps[None, :] - f["stamp_ns"][:, None]).argmin(axis=1)
    assert np.abs(stamps[nearest] - f["stamp_ns"]).max() <= 100_000_000
    np.testing.assert_array_equal(f["pose"], poses[nearest])


# ---- the frames report ----


@pytest.mark.parametrize(
    ("extra", "line", "facts"),
    [
        # the default keeps the camera's aspect and never enlarges: 32x24 fits within 80x64 as it is
        ([], "frames 32x24 (4:3) -> 32x24 (4:3): aspect kept; histogram equalised (cv2.equalizeHist per frame)",
         {"from": [32, 24], "from_aspect": "4:3", "to": [32, 24], "to_aspect": "4:3", "aspect": "kept", "equalised": True}),
        (["--size", "80x64"], "frames 32x24 (4:3) -> 80x64 (5:4): aspect changed; histogram equalised (cv2.equalizeHist per frame)",
         {"from": [32, 24], "from_aspect": "4:3", "to": [80, 64], "to_aspect": "5:4", "aspect": "changed", "equalised": True}),
        (["--size", "64x48", "--no-equalise"], "frames 32x24 (4:3) -> 64x48 (4:3): aspect kept; not histogram equalised (--no-equalise)",
         {"from": [32, 24], "from_aspect": "4:3", "to": [64, 48], "to_aspect": "4:3", "aspect": "kept", "equalised": False}),
    ],
)
@pytest.mark.parametrize("image_kind", ["image", "jpeg"])
def test_frames_report_says_size_aspect_and_equalisation(tmp_path, extra, line, facts, image_kind):
    path = write_recording(tmp_path, "run", "mcap", navigation_streams(n=3, image_kind=image_kind))
    out = tmp_path / "ds"
    result = run_cli(path, "--kind", "navigation", "--out", out, *extra)
    assert result.exit_code == 0, (result.output, result.exception)
    assert f"{path}: {line}" in result.stderr.splitlines()
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["sequences"][0]["frame_preprocessing"] == facts
    assert f"{path}: {line}" in manifest["report"]


def test_frames_report_of_a_folder_and_without_worker_threads(tmp_path):
    write_frames(tmp_path / "run", ["1.png", "2.png"], height=32, width=64)
    lines = []
    ingest([tmp_path / "run"], kind="navigation", notify=lines.append, size=(80, 64))
    assert f"{tmp_path / 'run'}: frames 64x32 (2:1) -> 80x64 (5:4): aspect changed; histogram equalised (cv2.equalizeHist per frame)" in lines
    # a recording read frame by frame (no worker pool) reports its size too
    from sdmtool.dataset.ingest import IngestOptions, _Notes, ingest_recording

    path = write_recording(tmp_path, "bag", "bag", navigation_streams(n=2))
    notes = _Notes(lambda _text: None)
    _seq, entry = ingest_recording(path, "bag", 0, IngestOptions(kind="navigation"), notes)
    assert entry["frame_preprocessing"]["from"] == [32, 24]
    assert f"{path}: frames 32x24 (4:3) -> 80x64 (5:4): aspect changed; histogram equalised (cv2.equalizeHist per frame)" in notes.lines


def test_the_default_size_keeps_the_first_runs_aspect_within_80x64_and_never_enlarges(tmp_path):
    from sdmtool.dataset.preprocess import Preprocessing

    box = Preprocessing(fit=True)
    assert box.size_for(240, 192) == (80, 64)  # the paper's camera: the paper's size
    assert box.size_for(640, 480) == (80, 60) and box.size_for(160, 120) == (80, 60)
    assert box.size_for(1241, 376) == (80, 24) and box.size_for(96, 48) == (80, 40)
    assert box.size_for(64, 32) == (64, 32) and box.size_for(60, 200) == (19, 64)
    assert Preprocessing(80, 64).size_for(640, 480) == (80, 64)  # a given size is the size
    # ingest: the first run fixes the size; a later run of another camera is stretched to it, said
    write_frames(tmp_path / "wide", ["1.png", "2.png"], height=61, width=97)
    write_frames(tmp_path / "square", ["1.png", "2.png"], height=50, width=50)
    lines = []
    ds = ingest([tmp_path / "wide", tmp_path / "square"], kind="navigation", notify=lines.append)
    assert [s.fields["image"].shape for s in ds.sequences] == [(2, 50, 80), (2, 50, 80)]
    assert f"{tmp_path / 'wide'}: frames 97x61 (97:61) -> 80x50 (8:5): aspect kept to the nearest pixel; histogram equalised (cv2.equalizeHist per frame)" in lines
    assert f"{tmp_path / 'square'}: frames 50x50 (1:1) -> 80x50 (8:5): aspect changed; histogram equalised (cv2.equalizeHist per frame)" in lines
    pre = ds.manifest["preprocessing"]
    assert (pre["width"], pre["height"]) == (80, 50) and "within 80x64" in pre["size_rule"]
    assert "size_rule" not in ingest([tmp_path / "wide"], kind="navigation", size=(80, 64)).manifest["preprocessing"]


def test_a_manipulation_ingest_has_no_frames_report(tmp_path):
    from fixtures_recordings import manipulation_streams

    path = write_recording(tmp_path, "arm", "mcap", manipulation_streams(n=3))
    lines = []
    ds = ingest([path], kind="manipulation", notify=lines.append)
    assert not any(": frames " in line for line in lines) and "frame_preprocessing" not in ds.manifest["sequences"][0]
