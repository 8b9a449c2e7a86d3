"""The per-family kernel choice: measured once per CPU, saved in the cache folder, reused;
re-measured when the saved file is corrupt, old or for another CPU; forced by SDMTOOL_KERNELS.
No timings are asserted: only which path was taken, from where, and how often it was measured.
"""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sdmtool.memory import kernels
from sdmtool.memory.kernels import choice


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv(choice.CACHE_VARIABLE, str(tmp_path))
    return tmp_path


@pytest.fixture
def measurements(monkeypatch) -> list:
    """Counts the measurements; each returns a fixed, valid decision (no timing here)."""
    calls = []

    def fake_measure(found):
        calls.append(found)
        picks = {f: choice.candidates(found, f)[-1] for f in choice.FAMILIES}
        timings = {f: {p: 1.0 + i for i, p in enumerate(choice.candidates(found, f))}
                   for f in choice.FAMILIES}
        return choice.Decision(picks, "measured", timings)

    monkeypatch.setattr(choice, "measure", fake_measure)
    return calls


def test_the_cache_folder_follows_the_variable_then_xdg(tmp_path, monkeypatch):
    monkeypatch.setenv(choice.CACHE_VARIABLE, str(tmp_path / "here"))
    assert choice.cache_folder() == tmp_path / "here"
    monkeypatch.delenv(choice.CACHE_VARIABLE)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert choice.cache_folder() == tmp_path / "xdg" / "sdmtool"


def test_a_choice_is_measured_once_and_then_read_from_the_cache(cache, measurements):
    first = choice.decide(kernels.KERNELS, None)
    assert first.how == "measured" and len(measurements) == 1
    saved = list(cache.glob("kernels-*.json"))
    assert [str(p) for p in saved] == [first.file]
    again = choice.decide(kernels.KERNELS, "auto")
    assert again.how == "cache" and again.file == first.file
    assert again.choice == first.choice and again.timings_ms == first.timings_ms
    assert len(measurements) == 1  # reused, not measured again
    assert "measured before" in again.why("batched scan")


@pytest.mark.parametrize("damage", ["not json", "truncated", "other format", "other cpu",
                                    "unknown path", "missing family", "avx2 for a shared kernel"])
def test_a_corrupt_or_foreign_cache_file_is_measured_again(cache, measurements, damage):
    first = choice.decide(kernels.KERNELS, None)
    path = choice.cache_file(choice.cpu_key())
    text = path.read_text()
    record = json.loads(text)
    if damage == "not json":
        path.write_text("{ this is not json")
    elif damage == "truncated":
        path.write_text(text[: len(text) // 2])
    else:
        if damage == "other format":
            record["key"]["format"] = choice.CACHE_FORMAT - 1
        elif damage == "other cpu":
            record["key"]["cpu"] = "Some Other CPU"
        elif damage == "unknown path":
            record["choice"]["single scan"] = "turbo"
        elif damage == "missing family":
            del record["choice"]["L1 scan"]
        else:  # avx2 has no read-out of its own: not a candidate there
            record["choice"]["read-out"] = "avx2"
        path.write_text(json.dumps(record))
    again = choice.decide(kernels.KERNELS, None)
    assert again.how == "measured" and len(measurements) == 2
    assert again.choice == first.choice
    assert choice.decide(kernels.KERNELS, None).how == "cache"  # rewritten, valid again


def test_another_cpu_or_library_version_gets_a_file_of_its_own(cache, monkeypatch):
    key = choice.cpu_key()
    other = json.loads(json.dumps(key))
    other["versions"]["numba"] = "0.0.1"
    assert choice.cache_file(key) != choice.cache_file(other)
    assert choice.cache_file(key).parent == cache


def test_an_edited_kernel_source_is_measured_again_a_touched_one_is_not(tmp_path):
    # The digest follows the kernels' files by content: a developer's edit gets a new choice,
    # a fresh checkout (same bytes, other file times) keeps the one measured.
    folder = tmp_path / "kernels"
    shutil.copytree(Path(choice.__file__).parent, folder, ignore=shutil.ignore_patterns("__pycache__"))
    assert choice.kernel_sources_digest(folder) == choice.kernel_sources_digest()
    os.utime(folder / "avx2.py", (1, 1))
    assert choice.kernel_sources_digest(folder) == choice.kernel_sources_digest()
    (folder / "avx2.py").write_text((folder / "avx2.py").read_text() + "# edited\n")
    assert choice.kernel_sources_digest(folder) != choice.kernel_sources_digest()
    assert choice.cpu_key()["kernels"] == choice.kernel_sources_digest()


def test_the_variable_forces_every_family_without_measuring(cache, measurements):
    for path in choice.PATHS:
        forced = choice.decide(kernels.KERNELS, path.upper())
        assert forced.choice == dict.fromkeys(choice.FAMILIES, path)
        assert forced.how == "forced by SDMTOOL_KERNELS"
        assert "forced" in forced.why("single scan")
    assert measurements == [] and list(cache.iterdir()) == []


def test_an_unwritable_cache_folder_still_gives_a_choice(tmp_path, monkeypatch, measurements):
    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setenv(choice.CACHE_VARIABLE, str(blocker / "sub"))  # a folder under a file
    found = choice.decide(kernels.KERNELS, None)
    assert found.how == "measured" and found.file is None


def test_candidates_are_the_paths_with_code_of_their_own():
    assert choice.candidates(kernels.KERNELS, "batched scan") == ["scalar", "vector", "avx2"]
    assert choice.candidates(kernels.KERNELS, "read-out") == ["scalar", "vector"]


def test_the_real_measurement_picks_a_candidate_of_every_family(cache):
    # Which path wins depends on the CPU; that each family gets one of its candidates, timed
    # for every candidate, does not.
    found = choice.measure(kernels.KERNELS)
    for family in choice.FAMILIES:
        assert found.choice[family] in choice.candidates(kernels.KERNELS, family)
        assert set(found.timings_ms[family]) == set(choice.candidates(kernels.KERNELS, family))
        assert found.choice[family] == min(found.timings_ms[family],
                                           key=found.timings_ms[family].get)


def _python(code: str, **env) -> str:
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={**os.environ, **env}, check=True)
    return run.stdout.strip()


def test_first_use_in_a_fresh_process_binds_the_saved_choice(tmp_path):
    # Importing measures nothing; the first kernel used decides (here: measures and saves),
    # the next process reads the file. Both bind every kernel name to its family's path.
    code = ("from sdmtool.memory import kernels as k; before = dict(k.CHOICE); k.hamming_scan; "
            "d = k.decision(); bound = all(getattr(k, n) is getattr(k.KERNELS[k.CHOICE[f]], n) "
            "for f, names in k.FAMILIES.items() for n in names); "
            "print(before == {}, d.how, bound, sorted(k.CHOICE.items()))")
    env = {"SDMTOOL_CACHE_DIR": str(tmp_path), "SDMTOOL_KERNELS": "auto"}
    first = _python(code, **env)
    second = _python(code, **env)
    assert first.startswith("True measured True")
    assert second.startswith("True cache True")
    assert first.split(" ", 3)[3] == second.split(" ", 3)[3]
    assert len(list(tmp_path.glob("kernels-*.json"))) == 1


def test_factory_made_kernels_load_from_numbas_disk_cache(tmp_path):
    # A kernel made per path by a factory is a closure; numba's own cache key would pickle
    # its cells (dispatchers with a random id) and miss in every new process.
    code = ("import numpy as np; from sdmtool.memory import kernels as k; "
            "a = np.ones((3, 9), np.uint64); out = np.empty((2, 3), np.int64); "
            "f = k.KERNELS['avx2'].hamming_scan_many; f(a, a[:2], out); "
            "print(sum(f.stats.cache_hits.values()), sum(f.stats.cache_misses.values()))")
    env = {"NUMBA_CACHE_DIR": str(tmp_path / "numba"), "SDMTOOL_CACHE_DIR": str(tmp_path)}
    assert _python(code, **env) == "0 1"  # compiled and saved
    assert _python(code, **env) == "1 0"  # loaded from disk


def _every_kernel_output(k, seed: int) -> list[np.ndarray]:
    # Each kernel of one path's set on the same seeded inputs: rows with tails past every step
    # (words not a multiple of 4 or 8, a query count not a multiple of 4, an odd tile).
    rng = np.random.default_rng(seed)
    addresses = rng.integers(0, 2**63, (203, 131), dtype=np.uint64)
    queries = rng.integers(0, 2**63, (7, 131), dtype=np.uint64)
    outputs = []
    for scan in (k.hamming_scan, k.hamming_scan_parallel):
        out = np.empty(addresses.shape[0], np.int64)
        scan(addresses, queries[0], out)
        outputs.append(out)
    for scan in (k.hamming_scan_many, k.hamming_scan_many_parallel):
        out = np.empty((queries.shape[0], addresses.shape[0]), np.int64)
        scan(addresses, queries, out)
        outputs.append(out)
    numbers = rng.integers(0, 256, (50, 1001), dtype=np.uint8)
    for scan in (k.l1_scan_uint8, k.l1_scan_uint8_parallel):
        out = np.empty(numbers.shape[0], np.int64)
        scan(numbers, numbers[3], out)
        outputs.append(out)
    counters = rng.integers(-128, 128, (300, 1003), dtype=np.int8)
    rows = rng.choice(300, 290, replace=False).astype(np.int64)
    total = np.zeros(counters.shape[1], np.int32)
    k.sum_counter_rows(counters, rows, total)
    outputs.append(total)
    written = counters.copy()
    k.write_counters(written, rows[:40], rng.choice(np.array([-1, 1], np.int8), 1003), -5, 6)
    outputs.append(written)
    packed = rng.integers(0, 256, (300, 131), dtype=np.uint8)
    bit_total = np.zeros(8 * packed.shape[1], np.int32)
    k.sum_packed_bit_rows(packed, rows, bit_total)
    outputs.append(bit_total)
    # Read-outs of a block of 3 queries holding 1, 2 and 287 rows (past the 255-row flush).
    n_held = np.array([1, 2, 287], np.int64)
    starts = np.concatenate([[0], np.cumsum(n_held)[:-1]]).astype(np.int64)
    for data, read_outs in ((packed, (k.bits_read_outs, k.bits_read_outs_parallel)),
                            (counters, (k.counters_read_outs, k.counters_read_outs_parallel))):
        width = 8 * data.shape[1] if data.dtype == np.uint8 else data.shape[1]
        tie_bits = rng.integers(0, 2, width, dtype=np.uint8)
        for read_out in read_outs:
            data_out = np.empty((3, width), np.uint8)
            closest_out = np.empty_like(data_out)
            read_out(data, rows, starts, n_held, tie_bits, data_out, closest_out)
            outputs += [data_out, closest_out]
    return outputs


def test_every_path_gives_every_kernel_output_bit_for_bit():
    # The choice may change speed, never a result: every kernel of every path, threaded or not,
    # on the same inputs, equal to the scalar path's to the last bit.
    for seed in (0, 1):
        reference = _every_kernel_output(kernels.KERNELS["scalar"], seed)
        for path in set(kernels.PATHS) - {"scalar"}:
            outputs = _every_kernel_output(kernels.KERNELS[path], seed)
            assert len(outputs) == len(reference)
            for got, want in zip(outputs, reference, strict=True):
                assert got.dtype == want.dtype
                np.testing.assert_array_equal(got, want, err_msg=path)
