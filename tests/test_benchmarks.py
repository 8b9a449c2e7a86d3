"""The benchmark runner's options, bench_memory's verdicts and toy-size runs of the shards and scale benchmarks."""

import os

import pytest

from benchmarks import __main__ as runner
from benchmarks import bench_memory


def test_an_unknown_benchmark_is_one_error_line_and_exit_2(capsys):
    assert runner.main(["--quick", "nosuch"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: unknown benchmark 'nosuch'; choose from ")
    assert "memory" in err[0]


def test_quick_and_names_pick_the_run():
    assert runner.parse(["--quick", "memory"]) == (True, ["bench_memory"])
    assert runner.parse(["bench_memory", "libraries"]) == (False, ["bench_libraries",
                                                                   "bench_memory"])
    quick, everything = runner.parse([])
    assert not quick and "bench_memory" in everything and everything == sorted(everything)


def test_quick_keeps_every_size_a_target_names_but_the_largest():
    assert bench_memory.QUICK_SIZES == ((10_000, 41_064), (10_000, 82_024), (100_000, 41_064))
    assert set(bench_memory.SIZES) - set(bench_memory.QUICK_SIZES) == {(100_000, 82_024)}


def _size(faiss_single: float, ours_single: float, faiss_batch: float, ours_batch: float,
          share: float) -> dict:
    return {"faiss_range_single_default": faiss_single + 1, "faiss_knn_single_default": 9.0,
            "faiss_range_single_tuned": faiss_single, "faiss_knn_single_tuned": 9.0,
            "ours_scan_single_auto": ours_single, "faiss_knn_batch_tuned": faiss_batch,
            "ours_read_batch_auto": ours_batch, "ceiling_share_scan_batch_auto": share}


def test_targets_take_the_worst_size_and_say_met_or_missed():
    figures = {"cold_start_ms": 999.0, "first_use_measurement_s": 2.0, "sizes": {
        "N10000_D41064": _size(3.0, 1.0, 5.0, 1.0, 0.9),  # 3x, 5x, 90 %
        "N100000_D41064": _size(3.0, 2.5, 25.0, 10.0, 0.5),  # 1.2x, 2.5x, 50 %, 100/s
    }}
    found = bench_memory.targets(figures)
    by_start = {name.split(" (")[0].split(",")[0]: v for name, v in found.items()}
    assert by_start["single scans vs faiss's best single"] == (1.2, ">= 1.5", False)
    assert by_start["batched whole reads vs faiss knn"] == (2.5, ">= 2.5", True)
    assert by_start["batched scans"] == (0.5, ">= 0.6", False)
    assert found["highest share of the ceiling, any path's batched scans (above 1: no ceiling)"] == (0.9, "<= 1.0", True)
    # a path faster than the ceiling: the ceiling is no ceiling, and the target says missed
    figures["sizes"]["N10000_D41064"]["ceiling_share_scan_batch_vector"] = 1.37
    assert bench_memory.targets(figures)["highest share of the ceiling, any path's batched scans (above 1: no ceiling)"] == (1.37, "<= 1.0", False)
    assert by_start["cold start with the caches warm"][2] is True
    assert by_start["first-use measurement of the kernel paths"][2] is False
    rate = found["N100000_D41064 whole reads per second, batch of 64"]
    assert rate[0] == 100.0 and rate[1] in (">= 100", ">= 300")


def test_shards_is_a_benchmark_and_its_single_process_fits_a_worker():
    from benchmarks import bench_shards

    assert runner.parse(["shards"]) == (False, ["bench_shards"])
    assert "bench_shards" not in runner.parse([])[1]  # `make bench` leaves it out: it runs when named
    n, limit = bench_shards.FULL
    assert n >= 1_000_000 and n * bench_shards.location_bytes() > limit  # larger than a worker
    single = bench_shards.single_size(limit, n)
    assert single % 10_000 == 0 and 100_000 < single < n
    per = bench_shards.location_bytes() + 8 * 2 * 64 + 40
    assert single * per + 256 * 2**20 <= 0.95 * limit < (single + 10_000) * per + 256 * 2**20
    quick_n, quick_limit = bench_shards.QUICK
    assert quick_n * bench_shards.location_bytes() > quick_limit


def test_shards_benchmark_at_a_toy_size_learns_reads_and_agrees():
    # The whole benchmark at 3,000 locations: a real two-worker cluster, one process, memmap files.
    from benchmarks import bench_shards

    before = os.environ.get("NUMBA_NUM_THREADS")
    figures = bench_shards.measure(3_000, 2 * 2**30, single_n=2_000)
    # The workers' one-thread setting stays theirs: in this process numba would refuse every
    # later compile (the whole suite after this test failed in a fresh clone when it leaked).
    assert os.environ.get("NUMBA_NUM_THREADS") == before
    assert figures["cluster"]["shard_sizes"] == [1_500, 1_500]
    assert figures["cluster_equals_memmap"] is True  # the same read-outs, bit for bit
    for key in ("cluster", "single", "memmap"):
        f = figures[key]
        assert f["writes_per_s_median"] > 0 and len(f["reads_per_s_block"]) == bench_shards.READ_BLOCKS
        assert f["mean_activated"] == 1.0  # each cue's own location, nothing else
    assert figures["ratios"]["cluster_vs_single_reads_per_s"] > 0
    assert len(figures["cluster"]["worker_rss_bytes"]) == 2
    block = figures["cluster"]["block"]
    assert block["sent_to_each_shard_bytes"] == 64 * 642 * 8  # 64 queries x 642 address words
    # each cue activates its own location on one shard: that shard sends its sums, the other none
    assert len(block["reply_bytes"]) == 2 and block["client_reduce_ms"] > 0


def test_scale_is_run_when_named_and_full_is_an_option_not_a_name():
    assert runner.parse(["scale"]) == (False, ["bench_scale"])
    assert "bench_scale" not in runner.parse([])[1]  # whole jobs for minutes: only when named
    assert runner.parse(["--full", "--quick", "scale"]) == (True, ["bench_scale"])


def test_scale_sizes_default_quick_full_and_up_to_a_length():
    from benchmarks import bench_scale

    assert bench_scale.chosen_sizes(False, False, "") == (500, 1_000, 2_000)
    assert bench_scale.chosen_sizes(False, True, "0") == (500, 1_000)
    assert bench_scale.chosen_sizes(True, False, "") == bench_scale.chosen_sizes(False, False, "1") == (
        500, 1_000, 2_000, 5_000, 10_000)
    assert bench_scale.chosen_sizes(False, False, "5000") == (500, 1_000, 2_000, 5_000)


def test_scale_exponent_is_the_log_log_slope():
    from benchmarks import bench_scale

    assert bench_scale.exponent([500, 1_000, 2_000], [1.0, 4.0, 16.0]) == pytest.approx(2.0)
    assert bench_scale.exponent([500, 1_000], [3.0, 6.0]) == pytest.approx(1.0)
    assert bench_scale.exponent([500], [3.0]) is None


@pytest.mark.slow
def test_scale_benchmark_at_a_toy_size_reports_every_stage(tmp_path):
    # The whole job on one route of 40 frames of 32x24: simulate, ingest, run (6 cases), report,
    # each a real `sdmtool` process with its wall time, CPU time and peak RSS.
    from benchmarks import bench_scale

    figures = bench_scale.measure((40,), camera=(32, 24), keep=tmp_path)
    [route] = figures["routes"]
    assert route["frames"] == 40 and route["cases"] == 6 and route["test_frames"] == 40
    for stage in bench_scale.STAGES:
        f = route[stage]
        assert f["wall_s"] > 0 and f["cpu_s"] > 0 and f["peak_rss_mib"] > 50, stage
    assert route["total_wall_s"] >= sum(route[s]["wall_s"] for s in bench_scale.STAGES)
    assert all(s is not None and s > 0 for s in route["case_s"].values())
    assert (tmp_path / "n40" / "report").is_dir()
    table = bench_scale.table(figures)
    for stage in (*bench_scale.STAGES, "total"):
        assert f" {stage} " in table
    assert set(figures["exponents"]) == {*bench_scale.STAGES, "total"}


def test_sequence_benchmark_times_each_step_per_frame_on_a_toy_route():
    # The memory's scan, its sequence read's own step, the patch-SAD matrix and SeqSLAM's search,
    # and the SAD baseline's matrix, in milliseconds per test frame, on 60 frames; the table's
    # last two columns are the totals' ratio and the SAD matrix.
    from benchmarks import bench_sequence

    figures = bench_sequence.measure(60)
    keys = ("memory_scan_ms", "patch_sad_matrix_ms", "sequence_10_ms", "sequence_30_ms", "seqslam_10_ms", "seqslam_30_ms",
            "sad_matrix_ms")
    assert figures["frames"] == 60 and all(figures[k] > 0 for k in keys)
    row = bench_sequence.table([figures]).splitlines()[-1]
    ratio = (figures["memory_scan_ms"] + figures["sequence_10_ms"]) / (figures["patch_sad_matrix_ms"] + figures["seqslam_10_ms"])
    assert row.startswith("| 60 |") and row.endswith(f"| {ratio:.2f} | {figures['sad_matrix_ms']:.3f} |")
