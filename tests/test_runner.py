"""Recipes run end to end on small in-test datasets: known answers, resume, failures, determinism."""

import json
from pathlib import Path

import numpy as np
from click.testing import CliRunner
from recipe_texts import START_NEAR, arm_variant, nav_variant, variants_text

from sdmtool.cli import main
from sdmtool.recipe.load import load_recipe
from sdmtool.runs import runner

# Two cases a dataset, swept over two encodings: the four cases most runner tests run.
RECIPE = variants_text(
    "mini",
    nav_variant("nav", None, 'copies = 1, radius = "dynamic"'),
    arm_variant("arm", None, "copies = 2, radius = 10", START_NEAR),
    shared='[sweep]\n"encoding.name" = ["nbc", "arithmetic"]',
)


def write_recipe(folder: Path, data_dir: Path, text: str = RECIPE, name: str = "mini.toml") -> Path:
    path = folder / name
    path.write_text(text.format(nav=data_dir / "nav", arm=data_dir / "arm"))
    return path


def test_run_writes_every_case_and_resumes(tmp_path, data_dir):
    recipe = load_recipe(write_recipe(tmp_path, data_dir))
    planned = runner.plan(recipe, tmp_path / "results")
    first = runner.run_planned(planned, progress=False)
    assert first.ok and sorted(first.ran) == sorted(c.name for c in recipe.cases) and len(first.ran) == 4
    for p in planned:
        record = json.loads(p.path.read_text())
        assert record["status"] == "ok" and record["hash"] == p.digest
        assert record["dataset"]["sha256"] == p.dataset_sha256
        assert record["versions"]["numpy"] == np.__version__
        assert p.path.with_suffix(".npz").exists()
    again = runner.run_planned(planned, progress=False)
    assert again.ran == [] and sorted(again.skipped) == sorted(first.ran)


def test_same_recipe_gives_the_same_numbers(tmp_path, data_dir):
    recipe = load_recipe(write_recipe(tmp_path, data_dir))
    out = []
    for folder in ("a", "b"):
        planned = runner.plan(recipe, tmp_path / folder)
        runner.run_planned(planned, progress=False)
        metrics = {p.case.name: json.loads(p.path.read_text())["metrics"] for p in planned}
        for m in metrics.values():
            m.pop("seconds")
        out.append(metrics)
    assert out[0] == out[1]


def test_process_pool_matches_inline(tmp_path, data_dir):
    recipe = load_recipe(write_recipe(tmp_path, data_dir))
    results = []
    for folder, jobs in (("inline", 1), ("pool", 2)):
        planned = runner.plan(recipe, tmp_path / folder)
        assert runner.run_planned(planned, jobs=jobs, progress=False).ok
        results.append({p.case.name: json.loads(p.path.read_text())["metrics"] for p in planned})
    for name in results[0]:
        results[0][name].pop("seconds"), results[1][name].pop("seconds")
    assert results[0] == results[1]


SELF_RECALL = """
name = "self"
[dataset]
path = "{arm}"
learn = "learn"
test = ["learn"]
[layout]
preset = "manipulation"
[encoding]
name = "arithmetic"
[memory]
copies = 1
radius = 0
spread = 0
alpha = 1.0
[protocol]
name = "manipulation-closed-loop"
"""


def test_closed_loop_from_the_learnt_start_follows_the_trajectory_exactly(tmp_path, data_dir):
    # Learnt with one copy and one-shot writes, started from the learnt first position, the loop
    # must recall items 1, 2, ..., n-1 in order: no errors, finished, and recalled = learnt joints.
    recipe = load_recipe(write_recipe(tmp_path, data_dir, SELF_RECALL, "self.toml"))
    (p,) = runner.plan(recipe, tmp_path / "r")
    metrics, arrays = runner.execute_case(p.payload())
    n = metrics["items_learnt"]
    np.testing.assert_array_equal(arrays["predicted_index/learn"], np.arange(1, n))
    np.testing.assert_allclose(arrays["recalled_joints/learn"], arrays["learnt_joints"][1:])
    assert metrics["errors"] == 0 and metrics["runs"][0]["finished"] and metrics["did_not_finish"] == 0
    # Table IV's queries are closed-loop predictions: each recalled position is the address of the
    # next item's location (spread 0), so every one sits on a hard location.
    assert np.all(arrays["query_distances"][:, 0] == 0) and metrics["dist_closest"] == 0
    # The test run's own readings: every learnt position but the last is an address.
    readings = arrays["noisy_reading_distances"][:, 0]
    assert np.all(readings[:-1] == 0) and readings[-1] > 0


NAV_SELF = """
name = "navself"
[dataset]
path = "{nav}"
learn = "learn"
test = ["learn"]
[layout]
preset = "navigation"
image_size = [20, 16]
[encoding]
name = "sum-code"
[memory]
copies = 1
radius = 0
spread = 0
[protocol]
name = "navigation-replay"
queries = 12
"""


def test_navigation_replay_of_the_learnt_run_predicts_every_index(tmp_path, data_dir):
    recipe = load_recipe(write_recipe(tmp_path, data_dir, NAV_SELF, "navself.toml"))
    (p,) = runner.plan(recipe, tmp_path / "r")
    metrics, arrays = runner.execute_case(p.payload())
    np.testing.assert_array_equal(arrays["predicted_index/learn"], np.arange(12))
    assert metrics["errors"] == 0 and metrics["dist_closest"] == 0
    # sum-code of 17 grey levels: 16 bits a pixel over the 20 x 16 image.
    assert metrics["address_width"] == 16 * 20 * 16


def test_a_run_the_dataset_lacks_is_a_recipe_error_before_anything_runs(tmp_path, data_dir):
    text = RECIPE.replace('test = ["noisy"]', 'test = ["no-such-run"]')
    result = CliRunner().invoke(main, ["run", str(write_recipe(tmp_path, data_dir, text)), "--out", str(tmp_path / "r"), "-j", "1", "-q"])
    assert result.exit_code == 2
    # one line for the problem both arm cases share, naming them
    assert "dataset.test: no run labelled 'no-such-run'" in result.output and "(in case arm_encoding=nbc, arm_encoding=arithmetic)" in result.output
    assert result.output.count("no-such-run") == 1
    assert not (tmp_path / "r").exists()


def test_a_failing_case_is_recorded_and_the_rest_go_on(tmp_path, data_dir, monkeypatch):
    from sdmtool.experiments import manipulation

    def broken(case, dataset):
        raise ValueError("the arm protocol broke")

    monkeypatch.setattr(manipulation, "run_manipulation", broken)
    result = CliRunner().invoke(main, ["run", str(write_recipe(tmp_path, data_dir)), "--out", str(tmp_path / "r"), "-j", "1", "-q"])
    assert result.exit_code == 1
    assert "2 ran, 0 already done, 2 failed" in result.output
    # One line per failed case in the tool's words; the exception's class and traceback go to the file.
    assert "error: case arm_encoding=nbc: stopped by an unexpected error inside sdmtool (the arm protocol broke)" in result.output
    assert "ValueError" not in result.output and "Traceback" not in result.output
    failed = json.loads((tmp_path / "r" / "mini" / "arm_encoding=nbc.json").read_text())
    assert failed["status"] == "failed" and "arm protocol broke" in failed["error"]
    assert failed["exception"]["type"] == "builtins.ValueError"
    assert "Traceback" in failed["exception"]["traceback"] and "in broken" in failed["exception"]["traceback"]


def test_cli_run_dry_run_and_summary(tmp_path, data_dir):
    recipe = write_recipe(tmp_path, data_dir)
    cli = CliRunner()
    dry = cli.invoke(main, ["run", str(recipe), "--dry-run", "--out", str(tmp_path / "r")])
    assert dry.exit_code == 0, dry.output
    assert "mini: 4 case(s)" in dry.output and "vector_bits" in dry.output and "footprint_mb" in dry.output
    assert "832" in dry.output  # manipulation items are 832 bits in natural binary
    assert not (tmp_path / "r").exists()
    done = cli.invoke(main, ["run", str(recipe), "--out", str(tmp_path / "r"), "-q", "-j", "1"])
    assert done.exit_code == 0, done.output
    assert "4 ran" in done.output and "dist_closest" in done.output


def test_cli_run_bad_recipe_is_exit_2(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text('[memory]\ncopies = "x"\n[protocol]\nname = "theory-activation"\n')
    result = CliRunner().invoke(main, ["run", str(path)])
    assert result.exit_code == 2
    assert "memory.copies: expected an integer, got 'x'" in result.output
    assert "Traceback" not in result.output


def test_report_tables_and_figures(tmp_path, data_dir):
    cli = CliRunner()
    recipe = write_recipe(tmp_path, data_dir)
    assert cli.invoke(main, ["run", str(recipe), "--out", str(tmp_path / "r"), "-q", "-j", "1"]).exit_code == 0
    out = tmp_path / "rep"
    result = cli.invoke(main, ["report", str(tmp_path / "r" / "mini"), "--out", str(out), "--format", "md,csv,tex"])
    assert result.exit_code == 0, result.output
    for name in ("table4.md", "table4.csv", "table4.tex", "findings.md", "manipulation_joints.png",
                 "navigation_predicted_index.pdf", "navigation_distances.png", "table1_hamming.png",
                 "manipulation_convergence.png"):
        assert (out / name).exists(), name
    table = (out / "table4.md").read_text()
    assert "| navigation | bitwise | 1 |" in table and "/ 6653 |" in table  # the paper's figure beside ours
    assert "Paper's findings hold" in table.splitlines()[0]
    first = {p.name: p.read_bytes() for p in out.iterdir()}
    assert cli.invoke(main, ["report", str(tmp_path / "r" / "mini"), "--out", str(out), "--format", "md,csv,tex"]).exit_code == 0
    assert first == {p.name: p.read_bytes() for p in out.iterdir()}  # identical on rerun


def test_report_error_paths(tmp_path):
    cli = CliRunner()
    missing = cli.invoke(main, ["report", str(tmp_path / "nothing")])
    assert missing.exit_code == 1 and "no such results file or folder" in missing.output
    (tmp_path / "x.json").write_text("{}")
    foreign = cli.invoke(main, ["report", str(tmp_path / "x.json")])
    assert foreign.exit_code == 1 and "not an sdmtool result" in foreign.output
    assert "Traceback" not in foreign.output


def test_report_refuses_unknown_format_and_empty_results(tmp_path, data_dir):
    cli = CliRunner()
    recipe = write_recipe(tmp_path, data_dir, NAV_SELF, "navself.toml")
    assert cli.invoke(main, ["run", str(recipe), "--out", str(tmp_path / "r"), "-q", "-j", "1"]).exit_code == 0
    bad = cli.invoke(main, ["report", str(tmp_path / "r"), "--out", str(tmp_path / "rep"), "--format", "md,docx"])
    assert bad.exit_code == 2 and "--format: unknown format(s) docx" in bad.output
    assert not (tmp_path / "rep").exists()
    # A folder holding only a failed case has nothing to report: refused, nothing written.
    failed = tmp_path / "failed"
    (failed / "x").mkdir(parents=True)
    from sdmtool.results.files import write_result

    record = json.loads(next((tmp_path / "r").rglob("*.json")).read_text())
    record.update(status="failed", error="boom")
    record.pop("metrics")
    write_result(failed / "x" / "c.json", record, {})
    empty = cli.invoke(main, ["report", str(failed), "--out", str(tmp_path / "rep2")])
    assert empty.exit_code == 1 and "no successful" in empty.output
    assert not (tmp_path / "rep2").exists()


def test_transition_counts_in_the_report(tmp_path, data_dir):
    from sdmtool.report.tables import transitions_table

    table = transitions_table().set_index(["code", "bits"])
    assert table.loc[("nbc", 3), "undesirable_transitions"] == 8  # the paper prints 9
    assert table.loc[("optimised", 3), "undesirable_transitions"] == 5


def test_uniform_placement_in_arithmetic_mode_draws_from_the_joint_range(tmp_path, data_dir):
    text = SELF_RECALL.replace("radius = 0", 'radius = 30\nplacement = "uniform"\nn_locations = 300')
    recipe = load_recipe(write_recipe(tmp_path, data_dir, text, "uniform.toml"))
    (p,) = runner.plan(recipe, tmp_path / "r")
    metrics, _ = runner.execute_case(p.payload())
    assert metrics["hard_locations"] == 300
    # Random joint vectors in +-255 degrees lie far from the trajectory on average.
    assert metrics["dist_mean_all"] > metrics["dist_closest"] > 0


def test_the_own_dataset_example_runs_on_a_manipulation_dataset(tmp_path, data_dir):
    example = Path(__file__).parent.parent / "recipes" / "examples" / "own-dataset.toml"
    text = example.read_text().replace("../../datasets/pa10", str(data_dir / "arm")).replace('"pa10_noisy"', '"noisy"')
    recipe = load_recipe(write_recipe(tmp_path, data_dir, text.replace("{", "{{").replace("}", "}}"), "own.toml"))
    (p,) = runner.plan(recipe, tmp_path / "r")
    metrics, _ = runner.execute_case(p.payload())
    # Six joints at 0.5 degree over +-255 address the memory: 6 x 1020 sum-code bits.
    assert metrics["address_width"] == 6 * 1020
    assert metrics["errors_per_run"] and metrics["items_learnt"] == 40


def test_a_run_not_in_memory_lies_further_than_the_replayed_run(tmp_path, data_dir):
    # Replaying the learnt run itself sits on the stored views; a noisier run lies further away.
    text = NAV_SELF.replace('queries = 12', 'queries = 12\nunknown = ["t2"]')
    recipe = load_recipe(write_recipe(tmp_path, data_dir, text, "unknown.toml"))
    (p,) = runner.plan(recipe, tmp_path / "r")
    metrics, _ = runner.execute_case(p.payload())
    (other,) = metrics["not_in_memory"]
    assert other["run"] == "t2" and other["dist_closest"] > 0 == metrics["dist_closest"]


def test_results_are_readable_by_others_and_never_pair_with_stale_arrays(tmp_path):
    import os
    import stat

    from sdmtool.results.files import write_result

    path = tmp_path / "r" / "case.json"
    write_result(path, {"case": {"name": "c", "recipe": "r"}, "status": "ok"}, {"a": np.arange(3)})
    assert path.with_suffix(".npz").exists()
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask
    write_result(path, {"case": {"name": "c", "recipe": "r"}, "status": "failed"}, {})
    assert not path.with_suffix(".npz").exists()


def test_run_into_an_unwritable_out_is_one_line(tmp_path, data_dir):
    (tmp_path / "afile").write_text("x")
    result = CliRunner().invoke(main, ["run", str(write_recipe(tmp_path, data_dir, NAV_SELF, "n.toml")), "--out", str(tmp_path / "afile" / "sub"), "-q", "-j", "1"])
    assert result.exit_code == 1
    assert "cannot write there" in result.output and "Traceback" not in result.output
