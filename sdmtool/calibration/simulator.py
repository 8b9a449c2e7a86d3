"""Calibrate the simulated navigation runs on the figures the project fits to the paper.

The simulated recordings stand in for the paper's, and two of their parameters are unknown. Each
is fitted to ONE figure of Table IV's bitwise, one-copy navigation row, through the whole real
path (render, sensor, JPEG into recordings, `sdmtool ingest`, the recipe's case); every other cell
of Table IV is then a prediction (docs/simulation.md, "The calibrated figures"):

- `--testbed arena` (the default): the replayed repeat runs' sensor noise (`REPEAT_NOISE_DN`), on
  the distance to the closest hard location (6,653 bits), case `navigation-1copy_encoding=nbc` of
  `recipes/replay.toml`;
- `--testbed paper`: the paper testbed's camera range (`PAPER_CONTRAST`: how alike its views
  are), on the closest-to-mean increase (46.17 %) of its autonomous runs, the same case of
  `recipes/table4.toml`.

    python -m sdmtool.calibration.simulator [--testbed paper]     # or: make calibrate
    python -m sdmtool.calibration.simulator [--testbed paper] --check

`--check` reruns only the shipped value's figure, through the same path, and exits 1 when it lies
more than `CHECK_TOLERANCE` (2 %) from the target: the shipped calibration still holds.

The search is a bisection on a grid of the precision it states (`--precision`): every value it
tries is a multiple of it, and the result is the value, of all it tried, whose figure came closest
to the target. It prints each value tried with its figure; docs/simulation.md records the result.
The renders do not depend on the fitted parameter, so each run is rendered once and only the
sensor is applied again per value.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

from tqdm import tqdm

from sdmtool.dataset import ingest
from sdmtool.experiments import run_protocol
from sdmtool.recipe.load import load_recipe
from sdmtool.recipe.model import Case
from sdmtool.sim import navigation
from sdmtool.sim.recordings import NAVIGATION_FILES
from sdmtool.sources.write import write_recording

CASE = "navigation-1copy_encoding=nbc"  # Table IV, navigation, bitwise, 1 copy
CHECK_TOLERANCE = 0.02  # --check: the shipped value's figure within 2 % of the target


def calibrated_case(recipe_path: str, name: str = CASE) -> Case:
    """The case the calibration fits: it must be a bitwise (nbc), one-copy navigation case."""
    recipe = load_recipe(recipe_path)
    case = next((c for c in recipe.cases if c.name == name), None)
    if case is None:
        raise SystemExit(f"calibrate: --case: {recipe_path} has no case {name!r}")
    if case.encoding is None or case.encoding.name != "nbc" or case.memory.copies != 1:
        raise SystemExit(f"calibrate: --case: {name!r} is not the bitwise one-copy case (encoding nbc, copies 1)")
    return case


def _simulate(specs, arena, seed: int, workdir: Path, radiance: dict) -> list[Path]:
    """Write the runs `specs` into `workdir` as the shipped recordings are written."""
    paths = []
    for spec in specs:
        index = navigation.run_index(spec)
        run = navigation.simulate_run(spec, index, arena, seed, radiance=radiance[spec.name])
        name, fmt, _ = NAVIGATION_FILES[spec.name]
        paths.append(write_recording(workdir / name, navigation.run_messages(run, raw=False, compressed=True),
                                     fmt=fmt, overwrite=True))
    return paths


def _figure(case: Case, paths: list[Path], workdir: Path, metric: str) -> float:
    dataset = ingest([str(p) for p in paths], kind="navigation", out=str(workdir / "lizard"), force=True,
                     image_topic=navigation.COMPRESSED_TOPIC)
    metrics, _ = run_protocol(case, dataset)
    return float(metrics[metric])


def repeat_noise_figure(case: Case, seed: int, workdir: Path) -> Callable[[float], float]:
    """Arena: a function of the repeat runs' noise amplitude: the replay case's mean distance to
    the closest hard location, with the learning run and the repeat runs simulated at that noise."""
    arena = navigation.arena_for(seed)
    learn_spec = navigation.RUNS[0]
    repeats = [navigation.repeat_run(k) for k in range(1, navigation.N_REPEATS + 1)]
    # The renders come first and take a while: a bar over them, on a terminal only.
    radiance = {s.name: navigation.render_views(s, navigation.run_index(s), arena, seed)
                for s in tqdm([learn_spec, *repeats], desc="render", unit="run", disable=None, leave=False)}
    learn_path = _simulate([learn_spec], arena, seed, workdir, radiance)

    def figure(noise_dn: float) -> float:
        specs = [navigation.repeat_run(k, noise_dn) for k in range(1, navigation.N_REPEATS + 1)]
        return _figure(case, learn_path + _simulate(specs, arena, seed, workdir, radiance), workdir, "dist_closest")

    return figure


def paper_contrast_figure(case: Case, seed: int, workdir: Path) -> Callable[[float], float]:
    """Paper testbed: a function of its camera's range (contrast): the autonomous case's
    closest-to-mean increase, with the learning run recorded at that range (the drive sees it too)."""
    arena = navigation.arena_for(seed, "paper")
    learn_spec = navigation.testbed_runs("paper")[0]
    radiance = {learn_spec.name: navigation.render_views(learn_spec, 0, arena, seed)}

    def figure(contrast: float) -> float:
        learn = navigation.testbed_runs("paper", contrast=contrast)[0]
        saved, navigation.PAPER_CONTRAST = navigation.PAPER_CONTRAST, contrast  # the drive's camera
        try:
            return _figure(case, _simulate([learn], arena, seed, workdir, radiance), workdir, "inc_mean_pct")
        finally:
            navigation.PAPER_CONTRAST = saved

    return figure


def on_grid(x: float, precision: float) -> float:
    """x rounded to a multiple of `precision` (printed without float noise)."""
    return round(round(x / precision) * precision, 10)


def bisect(f: Callable[[float], float], target: float, low: float, high: float, precision: float,
           report: Callable[[float, float], None]) -> tuple[float, dict[float, float]]:
    """Search [low, high] for the x where the increasing f crosses target, on a grid of
    `precision`: each x tried is a multiple of it. Returns (the x tried whose f came closest to
    target, every x tried -> f(x)). Stops when the bracket is one grid step wide."""
    low, high = on_grid(low, precision), on_grid(high, precision)
    tried: dict[float, float] = {}

    def value(x: float) -> float:
        if x not in tried:
            tried[x] = f(x)
            report(x, tried[x])
        return tried[x]

    if not value(low) <= target <= value(high):
        raise SystemExit(f"calibrate: the target {target:g} is not between f({low:g}) = {tried[low]:.2f} and "
                         f"f({high:g}) = {tried[high]:.2f}; widen --low/--high")
    while high - low > precision * 1.5:
        mid = on_grid((low + high) / 2, precision)
        if value(mid) < target:
            low = mid
        else:
            high = mid
    return min(tried, key=lambda x: (abs(tried[x] - target), x)), tried


TESTBEDS = {
    # testbed -> (recipe, figure, target, what is fitted, default search range, precision, shipped value)
    "arena": ("recipes/replay.toml", repeat_noise_figure, 6653.0, "the repeat runs' sensor noise (grey levels)",
              "distance to closest", (0.5, 4.0), 0.01, lambda: navigation.REPEAT_NOISE_DN),
    "paper": ("recipes/table4.toml", paper_contrast_figure, 46.17, "the paper testbed's camera range (contrast)",
              "closest-to-mean increase %", (0.1, 1.0), 0.01, lambda: navigation.PAPER_CONTRAST),
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--testbed", choices=sorted(TESTBEDS), default="arena")
    parser.add_argument("--recipe", default=None, help="recipe with the calibrated case (default: the testbed's)")
    parser.add_argument("--case", default=CASE, help="the bitwise one-copy navigation case")
    parser.add_argument("--target", type=float, default=None, help="the figure to reach (default: the paper's)")
    parser.add_argument("--seed", type=int, default=0, help="simulation seed (the shipped recordings': 0)")
    # Arena: below about half a grey level the distance rises again: a cleaner repeat than the
    # learning run (noise 1) matches it less well. The search stays where it increases with the noise.
    parser.add_argument("--low", type=float, default=None)
    parser.add_argument("--high", type=float, default=None)
    parser.add_argument("--precision", type=float, default=None, help="grid of the values tried")
    parser.add_argument("--check", action="store_true",
                        help="rerun only the shipped value's figure; exit 1 when it is more than 2 %% off the target")
    args = parser.parse_args(argv)
    recipe, make_figure, target, fitted, what, (low, high), precision, shipped = TESTBEDS[args.testbed]
    case = calibrated_case(args.recipe or recipe, args.case)
    # Only the runs the figure needs are simulated: no run along another path.
    case = case.model_copy(update={"protocol": case.protocol.model_copy(update={"unknown": []})})
    target = target if args.target is None else args.target

    def report(x: float, value: float) -> None:
        print(f"  {x:7.4f} -> {what} {value:9.2f}", flush=True)

    with tempfile.TemporaryDirectory(prefix="sdmtool-calibrate-") as tmp:
        if not args.check:  # said before the renders, which take a while
            print(f"calibrating {fitted} on {args.case} ({args.testbed}): target {what} {target:g}", flush=True)
        figure = make_figure(case, args.seed, Path(tmp))
        if args.check:
            return _check(figure, shipped(), target, fitted, what)
        best, tried = bisect(figure, target, args.low if args.low is not None else low,
                             args.high if args.high is not None else high, args.precision or precision, report)
        print(f"calibrated: {best:g} ({what} {tried[best]:.2f}, target {target:g}, "
              f"{abs(tried[best] - target) / abs(target) * 100:.2f} % off)")
        current = shipped()
        value = tried[current] if current in tried else figure(current)
        print(f"shipped value {current:g} gives {value:.2f}")
    return 0


def _check(figure: Callable[[float], float], shipped: float, target: float, fitted: str, what: str) -> int:
    value = figure(shipped)
    off = abs(value - target) / abs(target)
    print(f"{fitted}: shipped value {shipped:g} gives {what} {value:.2f}, target {target:g}, {off * 100:.2f} % off")
    if off > CHECK_TOLERANCE:
        print(f"calibrate: --check: more than {CHECK_TOLERANCE * 100:g} % off: rerun make calibrate", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
