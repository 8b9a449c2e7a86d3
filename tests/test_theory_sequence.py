"""The theory protocol's sequence check (experiments/theory.py, ``sequence``): the k-fold sequence
read on a route of random places against ``sequence_accuracy``; it fails when either side is
broken on purpose (a velocity-1.2 read, a theory that drops the wrong places' votes), and the
theory report writes its table and figure."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from sdmtool.cli import main
from sdmtool.experiments import theory
from sdmtool.recipe.model import Case

# A small route whose curve still rises over 1..10 frames: one frame alone is right about 1 time
# in 10, ten frames together about 9 in 10 (width 256, r = 112 = cue noise, one copy).
SMALL = {"checks": ["sequence"], "sequence_lengths": list(range(1, 11)), "sequence_places": 120,
         "sequence_width": 256, "sequence_radius": 112, "sequence_cue_bits": 112, "sequence_copies": 1,
         "sequence_spread": 3, "sequence_runs": 20}


def _case(**theory_keys) -> Case:
    return Case(recipe="t", name="t", protocol={"name": "theory-activation", "seed": 5,
                                                "theory": {**SMALL, **theory_keys}})


def test_the_sequence_read_matches_the_theory_on_a_small_route() -> None:
    rows = theory.sequence_check(_case())
    assert [r["length"] for r in rows] == list(range(1, 11))
    assert all(r["within_tolerance"] for r in rows), [(r["length"], r["measured_accuracy"],
                                                        r["predicted_accuracy"]) for r in rows]
    measured = np.array([r["measured_accuracy"] for r in rows])
    # the curve the check is about: low for one frame, high for ten, rising on the way
    assert measured[0] < 0.3 and measured[-1] > 0.8
    assert np.all(np.diff(measured) > -0.02)
    # k-frame reads end every k places: many single-frame reads, fewer long ones
    assert rows[0]["reads"] == 20 * 120 and rows[-1]["reads"] >= 20 * 11
    for r in rows:
        assert r["measured_low"] <= r["measured_accuracy"] <= r["measured_high"]


def test_the_check_is_seeded() -> None:
    assert theory.sequence_check(_case(sequence_runs=3)) == theory.sequence_check(_case(sequence_runs=3))


def test_a_read_along_the_wrong_velocity_fails_the_check(monkeypatch: pytest.MonkeyPatch) -> None:
    # Broken on purpose: the route is replayed at speed 1 but read along 1.2 places per frame.
    monkeypatch.setattr(theory, "SEQUENCE_VELOCITIES", (1.2,))
    rows = theory.sequence_check(_case())
    failed = [r["length"] for r in rows if not r["within_tolerance"]]
    assert len(failed) >= 5 and 1 not in failed and 2 not in failed  # k = 1, 2 have no shift to miss


def test_a_theory_without_the_wrong_places_votes_fails_the_check(monkeypatch: pytest.MonkeyPatch) -> None:
    # Broken on purpose: the theory forgets that wrong places get votes too.
    real = theory.frame_vote_pmfs

    def no_wrong_votes(*args: int) -> tuple[np.ndarray, np.ndarray]:
        right, wrong = real(*args)
        return right, np.eye(len(wrong))[0]

    monkeypatch.setattr(theory, "frame_vote_pmfs", no_wrong_votes)
    rows = theory.sequence_check(_case())
    assert not rows[0]["within_tolerance"]
    assert sum(not r["within_tolerance"] for r in rows) >= 5


def test_unusable_sequence_keys_are_recipe_errors() -> None:
    with pytest.raises(ValueError, match="sequence_lengths"):
        _case(sequence_lengths=[1, 200])
    with pytest.raises(ValueError, match="sequence_cue_bits"):
        _case(sequence_cue_bits=300)


def test_sequence_keys_at_their_defaults_leave_the_digest_as_it_was() -> None:
    plain = Case(recipe="t", name="t", protocol={"name": "theory-activation"})
    spelt = Case(recipe="t", name="t", protocol={"name": "theory-activation", "theory": {
        "sequence_lengths": list(range(1, 31)), "sequence_places": 300, "sequence_runs": 40}})
    assert plain.digest() == spelt.digest()
    assert _case().digest() != _case(sequence_runs=21).digest()


RECIPE = """
name = "ths"
[protocol]
name = "theory-activation"
seed = 5
[protocol.theory]
checks = ["sequence"]
sequence_lengths = [1, 2, 3, 4, 5, 6, 7, 8]
sequence_places = 80
sequence_radius = 112
sequence_cue_bits = 112
sequence_copies = 1
sequence_spread = 3
sequence_runs = 6
"""


def test_the_theory_report_writes_the_sequence_table_and_figure(tmp_path) -> None:
    recipe = tmp_path / "ths.toml"
    recipe.write_text(RECIPE)
    cli = CliRunner()
    ran = cli.invoke(main, ["run", str(recipe), "--out", str(tmp_path / "r"), "-q", "-j", "1"])
    assert ran.exit_code == 0, ran.output
    rows = json.loads((tmp_path / "r" / "ths" / "ths.json").read_text())["metrics"]["sequence"]
    assert [r["length"] for r in rows] == list(range(1, 9))
    out = tmp_path / "rep"
    result = cli.invoke(main, ["report", str(tmp_path / "r" / "ths"), "--out", str(out), "--format", "md,csv"])
    assert result.exit_code == 0, result.output
    table = (out / "theory_sequence.md").read_text()
    assert "k-fold sequence read" in table and f"Within tolerance: {sum(r['within_tolerance'] for r in rows)} of 8" in table
    header = (out / "theory_sequence.csv").read_text().splitlines()[0].split(",")
    assert header[:4] == ["length", "reads", "predicted_accuracy", "measured_accuracy"]
    png, pdf = out / "theory_sequence.png", out / "theory_sequence.pdf"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and pdf.read_bytes()[:4] == b"%PDF"
