"""Dataset store: manifest + arrays round trip, schema and hash checks, atomic writes."""

import json

import numpy as np
import pytest
from click.testing import CliRunner

from sdmtool.cli import main
from sdmtool.dataset import Dataset, Sequence, load_dataset, save_dataset
from sdmtool.errors import DatasetError


def small_dataset() -> Dataset:
    rng = np.random.default_rng(3)
    seqs = [
        Sequence(label, {
            "joints": rng.normal(size=(n, 6)),
            "pose": rng.normal(size=(n, 6)),
            "log_time_ns": np.arange(n, dtype=np.int64) * 10**8,
            "stamp_ns": np.arange(n, dtype=np.int64) * 10**8 + 5,
        })
        for label, n in (("learn", 5), ("test", 3))
    ]
    return Dataset("manipulation", seqs, {"sources": []})


def test_round_trip_keeps_arrays_order_and_hash(tmp_path):
    ds = small_dataset()
    save_dataset(ds, tmp_path / "ds")
    loaded = load_dataset(tmp_path / "ds")
    assert loaded.kind == "manipulation" and [s.label for s in loaded.sequences] == ["learn", "test"]
    for a, b in zip(ds.sequences, loaded.sequences, strict=True):
        for name in a.fields:
            np.testing.assert_array_equal(a.fields[name], b.fields[name])
            assert a.fields[name].dtype == b.fields[name].dtype
    assert loaded.sha256 == ds.sha256 and len(ds.sha256) == 64
    manifest = json.loads((tmp_path / "ds" / "manifest.json").read_text())
    assert manifest["schema_version"] == 1 and manifest["content_sha256"] == ds.sha256
    assert manifest["fields"] == ["joints", "log_time_ns", "pose", "stamp_ns"]
    assert manifest["units"]["joints"] == "degrees"
    assert manifest["sequences"][0]["fields"]["joints"] == {"dtype": "<f8", "shape": [5, 6]}


def test_hash_depends_on_content_not_on_saving(tmp_path):
    a, b = small_dataset(), small_dataset()
    assert a.sha256 == b.sha256
    b.sequences[1].fields["joints"][0, 0] += 1e-9
    assert a.sha256 != b.sha256


def test_schema_version_and_tampering_are_refused(tmp_path):
    out = save_dataset(small_dataset(), tmp_path / "ds")
    manifest_path = out / "manifest.json"
    manifest = json.loads(manifest_path.read_text())
    manifest_path.write_text(json.dumps({**manifest, "schema_version": 99}))
    with pytest.raises(DatasetError, match="field schema_version is 99; expected 1"):
        load_dataset(out)
    manifest_path.write_text(json.dumps({**manifest, "content_sha256": "0" * 64}))
    with pytest.raises(DatasetError, match="does not match field content_sha256"):
        load_dataset(out)
    with pytest.raises(DatasetError, match="not a dataset folder"):
        load_dataset(tmp_path)


def test_wrong_field_shape_is_refused(tmp_path):
    ds = small_dataset()
    ds.sequences[0].fields["pose"] = ds.sequences[0].fields["pose"][:, :5]
    out = save_dataset(ds, tmp_path / "ds")
    with pytest.raises(DatasetError, match="field 'pose' is float64\\(5, 5\\); expected float64 \\(n, 6\\)"):
        load_dataset(out)


@pytest.mark.parametrize(("joints", "message"), [(0, "has 0 joints; expected 1 to 32"), (33, "has 33 joints; expected 1 to 32")])
def test_joint_count_must_be_1_to_32(tmp_path, joints, message):
    ds = small_dataset()
    for seq in ds.sequences:
        seq.fields["joints"] = np.zeros((len(seq), joints))
    with pytest.raises(DatasetError, match=message):
        load_dataset(save_dataset(ds, tmp_path / "ds"))


def test_any_joint_count_round_trips_with_its_names(tmp_path):
    ds = small_dataset()
    for seq in ds.sequences:
        seq.fields["joints"] = np.zeros((len(seq), 7))
        del seq.fields["pose"]
    loaded = load_dataset(save_dataset(ds, tmp_path / "ds"))
    assert loaded.manifest["joint_names"] == ["j1", "j2", "j3", "j4", "j5", "j6", "j7"]  # nobody named them
    outline = loaded.outline()
    assert outline.joint_names == tuple(f"j{k}" for k in range(1, 8)) and not outline.has_pose
    assert outline.fields["joints"] == ("float64", (7,))


def test_sequences_with_other_joints_are_refused(tmp_path):
    ds = small_dataset()
    ds.sequences[1].fields["joints"] = np.zeros((3, 7))
    with pytest.raises(DatasetError, match="sequence 'test' has fields joints\\[7\\], pose\\[6\\]; expected those of 'learn': joints\\[6\\]"):
        load_dataset(save_dataset(ds, tmp_path / "ds"))


def test_existing_output_refused_and_force_replaces_atomically(tmp_path):
    out = save_dataset(small_dataset(), tmp_path / "ds")
    with pytest.raises(DatasetError, match="output folder exists already"):
        save_dataset(small_dataset(), out)
    ds = small_dataset()
    ds.sequences = ds.sequences[:1]
    save_dataset(ds, out, force=True)
    assert len(load_dataset(out).sequences) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]
    (tmp_path / "other").mkdir()
    with pytest.raises(DatasetError, match="is not a dataset folder"):
        save_dataset(small_dataset(), tmp_path / "other", force=True)


def test_info_on_a_broken_dataset_is_one_line(tmp_path):
    out = save_dataset(small_dataset(), tmp_path / "ds")
    (out / "arrays.npz").write_bytes(b"garbage")
    result = CliRunner().invoke(main, ["info", str(out)])
    assert result.exit_code == 1 and "Traceback" not in result.output
    assert result.stderr.startswith(f"error: {out / 'arrays.npz'}: unreadable")
