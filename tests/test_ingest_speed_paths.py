"""The fast paths of ingest give the same results as the plain ones.

Frames are copied into reused batch buffers and preprocessed in worker threads, a batch at a time
with a bounded queue; the sources are hashed through a memory map in a thread; messages are
deserialised from a memoryview. Each is compared here with the straightforward computation, on
recordings long enough to fill the batches and the queue.
"""

import hashlib
import importlib
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np
import pytest
from fixtures_recordings import (
    T0,
    Msg,
    compressed_fields,
    image_fields,
    navigation_streams,
    pattern_frame,
    write_recording,
)

from sdmtool.dataset import ingest
from sdmtool.dataset.ingest import IngestOptions, _Notes, _RawImageCollector, ingest_recording
from sdmtool.dataset.preprocess import (
    Preprocessing,
    opencv_single_threaded,
    preprocess_frame,
    preprocess_frames,
    resize_frames,
)
from sdmtool.errors import RecordingError
from sdmtool.sources import convert
from sdmtool.sources.read import source_sha256

# the module (the package's `ingest` names the function), for monkeypatch
ingest_module = importlib.import_module("sdmtool.dataset.ingest")

# more frames than one batch times the queue bound, and not a multiple of the batch
N_FRAMES = _RawImageCollector.BATCH * (_RawImageCollector.IN_FLIGHT + 2) + 3

GREY_CODE = {"rgb8": cv2.COLOR_RGB2GRAY, "bgr8": cv2.COLOR_BGR2GRAY, "rgba8": cv2.COLOR_RGBA2GRAY, "bgra8": cv2.COLOR_BGRA2GRAY}


def _frame(i: int, encoding: str) -> np.ndarray:
    rgb = pattern_frame(i, height=32, width=40)
    if encoding in ("rgba8", "bgra8"):
        return np.concatenate([rgb, np.full(rgb.shape[:2] + (1,), 200, np.uint8)], axis=-1)
    if encoding == "mono8":
        return rgb[..., 1]
    return rgb


def _recording(tmp_path, encoding: str, fmt: str = "rosbag2-mcap", n: int = N_FRAMES, bad_at: int | None = None):
    msgs = []
    for i in range(n):
        t = T0 + i * 50_000_000
        frame = _frame(i, encoding)
        if i == bad_at:
            frame = frame[:16, :20]
        msgs.append(Msg("image", t, image_fields(t, frame, encoding, pad=3)))
    return write_recording(tmp_path, f"long_{encoding}", fmt, {"/camera/image": msgs})


def _expected(i: int, encoding: str, size=(20, 16)) -> np.ndarray:
    frame = _frame(i, encoding)
    grey = frame if frame.ndim == 2 else cv2.cvtColor(frame, GREY_CODE[encoding])
    return cv2.equalizeHist(cv2.resize(grey, size, interpolation=cv2.INTER_AREA))


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "rgba8", "bgra8", "mono8"])
def test_threaded_frames_equal_the_plain_pipeline(tmp_path, encoding):
    path = _recording(tmp_path, encoding)
    ds = ingest([path], kind="navigation", size=(20, 16), out=tmp_path / "ds")
    image = ds.sequences[0].fields["image"]
    np.testing.assert_array_equal(image, np.stack([_expected(i, encoding) for i in range(N_FRAMES)]))
    assert ds.sequences[0].fields["i"].tolist() == list(range(N_FRAMES))


@pytest.mark.parametrize("fmt", ["bag", "rosbag2-sqlite3"])
def test_threaded_and_synchronous_ingest_agree(tmp_path, fmt):
    path = _recording(tmp_path, "rgb8", fmt)
    opts = IngestOptions(kind="navigation", preprocessing=Preprocessing(20, 16, True))
    plain, _ = ingest_recording(path, "a", 0, opts, _Notes(lambda _t: None))
    with ThreadPoolExecutor(max_workers=2) as workers:
        threaded, _ = ingest_recording(path, "a", 0, opts, _Notes(lambda _t: None), workers)
    assert plain.fields.keys() == threaded.fields.keys()
    for name, values in plain.fields.items():
        np.testing.assert_array_equal(threaded.fields[name], values)


def test_bad_frame_after_many_queued_ones_is_reported_in_order(tmp_path):
    bad = N_FRAMES - 5  # well after the queue has filled
    path = _recording(tmp_path, "rgb8", bad_at=bad)
    out = tmp_path / "ds"
    with pytest.raises(RecordingError) as err:
        ingest([path], kind="navigation", out=out)
    assert f"topic /camera/image, message {bad}: image size changed from 40x32 to 20x16" in str(err.value)
    assert not out.exists() and list(tmp_path.iterdir()) == [path]


def test_source_hash_is_the_sha256_of_the_bytes(tmp_path):
    data = bytes(range(256)) * 5000 + b"tail"
    file = tmp_path / "a.mcap"
    file.write_bytes(data)
    assert source_sha256(file) == hashlib.sha256(data).hexdigest()
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    assert source_sha256(empty) == hashlib.sha256(b"").hexdigest()
    folder = tmp_path / "bag"
    folder.mkdir()
    (folder / "metadata.yaml").write_bytes(b"meta")
    (folder / "b_0.mcap").write_bytes(data)
    (folder / "c.db3").write_bytes(b"")
    by_hand = hashlib.sha256(b"b_0.mcap\0" + data + b"c.db3\0" + b"metadata.yaml\0meta").hexdigest()
    assert source_sha256(folder) == by_hand


def test_manifest_hash_matches_the_file(tmp_path):
    path = _recording(tmp_path, "mono8", fmt="mcap", n=12)
    ds = ingest([path], kind="navigation", out=tmp_path / "ds")
    assert ds.manifest["sources"][0]["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()


# ---- batches: one call over a stack of frames gives the pixels of one call per frame ----


@pytest.mark.parametrize(
    "src, dst",
    [
        ((320, 256), (80, 64)),  # 4x4 blocks
        ((160, 128), (80, 64)),  # 2x2, OpenCV's own fast path
        ((240, 192), (80, 64)),  # 3x3, the simulator's camera
        ((96, 64), (32, 32)),  # 3x2
        ((100, 70), (80, 64)),  # not whole blocks: frame by frame
        ((40, 32), (80, 64)),  # upscale
        ((80, 64), (80, 64)),  # already the size
    ],
)
def test_batched_resize_and_equalise_equal_frame_by_frame(src, dst):
    rng = np.random.default_rng(sum(src + dst))
    grey = rng.integers(0, 256, (5, src[1], src[0]), dtype=np.uint8)
    grey[1] //= 64  # few grey levels: many ties in the area means and a sparse histogram
    grey[2] = 77  # one grey: equalisation keeps it
    resized = resize_frames(grey, *dst)
    by_frame = np.stack([cv2.resize(g, dst, interpolation=cv2.INTER_AREA) for g in grey])
    np.testing.assert_array_equal(resized, by_frame)
    equalised = preprocess_frames(grey, Preprocessing(*dst, True))
    np.testing.assert_array_equal(equalised, np.stack([cv2.equalizeHist(f) for f in by_frame]))
    np.testing.assert_array_equal(preprocess_frame(grey[3], Preprocessing(*dst, True)), equalised[3])


@pytest.mark.parametrize("encoding", sorted(convert.PIXEL_FORMATS))
def test_stacked_grey_equals_frame_by_frame(encoding):
    fmt = convert.PIXEL_FORMATS[encoding]
    rng = np.random.default_rng(len(encoding))
    shape = (4, 6, 7, fmt.channels)
    if fmt.dtype == "<f4":
        pixels = rng.uniform(-0.2, 1.2, shape).astype(np.float32)
        pixels[0, 0, 0, 0] = np.nan
    else:
        pixels = rng.integers(0, np.iinfo(fmt.dtype).max, shape, endpoint=True).astype(fmt.dtype)
    stacked = convert.pixels_grey(pixels, encoding)
    assert stacked.shape == (4, 6, 7) and stacked.dtype == np.uint8
    np.testing.assert_array_equal(stacked, np.stack([convert.pixels_grey(p, encoding) for p in pixels]))


@pytest.mark.parametrize("encoding, pad", [("rgb8", 0), ("mono16", 0), ("mono16", 2)])
def test_frames_without_row_padding_take_the_view_path(tmp_path, encoding, pad):
    msgs = []
    for i in range(N_FRAMES):
        t = T0 + i * 50_000_000
        frame = pattern_frame(i, height=32, width=40)
        if encoding == "mono16":
            frame = frame[..., 0].astype(np.uint16) * 257
        msgs.append(Msg("image", t, image_fields(t, frame, encoding, pad=pad)))
    path = write_recording(tmp_path, "views", "rosbag2-mcap", {"/camera/image": msgs})
    image = ingest([path], kind="navigation", size=(20, 16)).sequences[0].fields["image"]
    assert len(image) == N_FRAMES
    for i in (0, N_FRAMES // 2, N_FRAMES - 1):
        rgb = pattern_frame(i, height=32, width=40)
        grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY) if encoding == "rgb8" else rgb[..., 0]
        np.testing.assert_array_equal(image[i], cv2.equalizeHist(cv2.resize(grey, (20, 16), interpolation=cv2.INTER_AREA)))


def test_encoding_changing_within_a_topic_starts_a_new_batch(tmp_path):
    msgs = []
    encodings = ["rgb8"] * 5 + ["bgr8"] * 20 + ["rgb8"] * (N_FRAMES - 25)
    for i, encoding in enumerate(encodings):
        t = T0 + i * 50_000_000
        frame = _frame(i, "rgb8")
        msgs.append(Msg("image", t, image_fields(t, frame if encoding == "rgb8" else frame[..., ::-1], encoding)))
    path = write_recording(tmp_path, "mixed", "rosbag2-mcap", {"/camera/image": msgs})
    image = ingest([path], kind="navigation", size=(20, 16)).sequences[0].fields["image"]
    np.testing.assert_array_equal(image, np.stack([_expected(i, "rgb8") for i in range(N_FRAMES)]))


def test_frames_kept_at_their_size_do_not_share_the_reused_buffers(tmp_path):
    # mono8 at the output size and no equalisation: the worker's result would be a view of the
    # batch buffer, which is refilled with later frames
    msgs = [Msg("image", T0 + i * 50_000_000, image_fields(T0 + i * 50_000_000, _frame(i, "mono8"), "mono8")) for i in range(N_FRAMES)]
    path = write_recording(tmp_path, "same_size", "rosbag2-mcap", {"/camera/image": msgs})
    image = ingest([path], kind="navigation", size=(40, 32), equalise=False).sequences[0].fields["image"]
    np.testing.assert_array_equal(image, np.stack([_frame(i, "mono8") for i in range(N_FRAMES)]))


def test_batch_buffers_hold_at_most_batch_bytes():
    collector = _RawImageCollector(None, "/camera/image", convert.IMAGE, Preprocessing(), None)
    small = collector._take_buffer(np.zeros((32, 40, 3), np.uint8))
    assert small.shape == (_RawImageCollector.BATCH, 32, 40, 3)
    big = collector._take_buffer(np.zeros((1080, 1920, 3), np.uint8))  # 6 MB, above BATCH_BYTES on its own
    assert big.shape == (1, 1080, 1920, 3)
    collector.spare.append(small)
    assert collector._take_buffer(np.zeros((32, 40, 3), np.uint8)) is small and not collector.spare


def test_opencv_threads_are_restored_after_ingest(tmp_path):
    before = cv2.getNumThreads()
    (tmp_path / "good").mkdir()
    ingest([_recording(tmp_path / "good", "rgb8", n=3)], kind="navigation", size=(20, 16))
    assert cv2.getNumThreads() == before
    with pytest.raises(RecordingError):
        ingest([_recording(tmp_path, "rgb8", n=20, bad_at=10)], kind="navigation")
    assert cv2.getNumThreads() == before


# ---- compressed frames: decoded by the workers, errors reported for the right message ----


def _compressed_recording(tmp_path, fmt: str, n: int = N_FRAMES, bad_at: int | None = None, small_at: int | None = None):
    msgs = []
    for i in range(n):
        t = T0 + i * 50_000_000
        bgr = _frame(i, "bgr8")
        if i == small_at:
            bgr = bgr[:16, :20]
        fields = compressed_fields(t, np.ascontiguousarray(bgr), fmt)
        if i == bad_at:
            fields["data"] = b"\xff\xd8\xff\xe0 not really an image"
        msgs.append(Msg("compressed", t, fields))
    return write_recording(tmp_path, f"long_{fmt}", "rosbag2-mcap", {"/camera/image/compressed": msgs})


@pytest.mark.parametrize("fmt", ["jpeg", "png"])
def test_threaded_compressed_frames_equal_the_plain_decoding(tmp_path, fmt):
    path = _compressed_recording(tmp_path, fmt)
    opts = IngestOptions(kind="navigation", preprocessing=Preprocessing(20, 16, True))
    plain, _ = ingest_recording(path, "a", 0, opts, _Notes(lambda _t: None))
    with ThreadPoolExecutor(max_workers=3) as workers:
        threaded, _ = ingest_recording(path, "a", 0, opts, _Notes(lambda _t: None), workers)
    np.testing.assert_array_equal(threaded.fields["image"], plain.fields["image"])
    assert len(plain.fields["image"]) == N_FRAMES
    if fmt == "png":  # lossless: the plain decoding is the test frame itself
        np.testing.assert_array_equal(plain.fields["image"][7], _expected(7, "bgr8"))


@pytest.mark.parametrize("bad", ["corrupt", "size"])
def test_bad_compressed_frame_after_many_queued_ones_names_its_message(tmp_path, bad):
    at = N_FRAMES - 5
    path = _compressed_recording(tmp_path, "jpeg", bad_at=at if bad == "corrupt" else None, small_at=at if bad == "size" else None)
    out = tmp_path / "ds"
    with pytest.raises(RecordingError) as err:
        ingest([path], kind="navigation", out=out)
    expected = "is not a decodable jpeg" if bad == "corrupt" else "image size changed from 40x32 to 20x16"
    assert f"topic /camera/image/compressed, message {at}: " in str(err.value) and expected in str(err.value)
    assert not out.exists() and list(tmp_path.iterdir()) == [path]


def _first_error(path, workers: int | None) -> str:
    opts = IngestOptions(kind="navigation", preprocessing=Preprocessing(20, 16, True))
    with pytest.raises(RecordingError) as err:
        if workers is None:
            ingest_recording(path, "a", 0, opts, _Notes(lambda _t: None))
        else:
            with ThreadPoolExecutor(max_workers=workers) as pool:
                ingest_recording(path, "a", 0, opts, _Notes(lambda _t: None), pool)
    return str(err.value)


@pytest.mark.parametrize("second", ["format", "pose"])
def test_the_first_bad_message_is_reported_even_when_its_frame_is_still_queued(tmp_path, second):
    streams = navigation_streams(n=30, image_kind="jpeg")
    streams["/camera/image"][3].fields["data"] = b"\xff\xd8\xff\xe0 not really a jpeg"  # decoded by a worker, later
    if second == "format":
        streams["/camera/image"][10].fields["format"] = "bmp"  # refused at once on the reading thread
    else:
        streams["/ground_truth"][20].fields["orientation"] = (0.0, 0.0, 0.0, 0.0)  # another topic
    path = write_recording(tmp_path, "two_faults", "rosbag2-mcap", streams)
    plain = _first_error(path, None)
    assert "topic /camera/image, message 3: field data (" in plain
    assert _first_error(path, 3) == plain


def test_an_unexpected_worker_failure_is_not_blamed_on_the_message_being_read(tmp_path, monkeypatch):
    # an encoding change makes the reading thread submit a batch from inside a message's own
    # conversion; collecting a failed earlier batch there must not word its error as that message's
    works = ingest_module._preprocess_batch
    calls = []

    def broken(pixels, encoding, params):  # only the first batch fails
        calls.append(1)
        if len(calls) == 1:
            raise ValueError("worker broke")
        return works(pixels, encoding, params)

    monkeypatch.setattr(ingest_module, "_preprocess_batch", broken)
    frames = [Msg("image", T0 + i, image_fields(T0 + i, _frame(i, "rgb8"), "rgb8" if i < 40 else "bgr8")) for i in range(60)]
    path = write_recording(tmp_path, "broken", "rosbag2-mcap", {"/camera/image": frames})
    with pytest.raises(ValueError, match="worker broke"):
        ingest([path], kind="navigation", size=(20, 16))


def test_overlapping_ingests_restore_opencv_threads_when_the_last_one_ends():
    before = cv2.getNumThreads()
    outer, inner = opencv_single_threaded(), opencv_single_threaded()
    outer.__enter__()
    inner.__enter__()
    outer.__exit__(None, None, None)  # the first to start ends first
    assert cv2.getNumThreads() == 1  # the other is still running
    inner.__exit__(None, None, None)
    assert cv2.getNumThreads() == before


def test_preprocessing_accepts_fortran_ordered_frames():
    grey = np.asfortranarray(np.random.default_rng(0).integers(0, 256, (64, 80), dtype=np.uint8))
    np.testing.assert_array_equal(preprocess_frame(grey, Preprocessing(80, 64, True)), cv2.equalizeHist(np.ascontiguousarray(grey)))
