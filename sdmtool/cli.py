"""Command-line entry point. It only wires library calls; it is the one place errors become exit codes."""

from __future__ import annotations

import contextlib
import signal
import sys
import threading

import click

from sdmtool import __version__
from sdmtool.errors import SdmtoolError


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the program is, so that every writer cleans up as for Ctrl-C."""


def _raise_terminated(signum: int, frame: object) -> None:
    raise Terminated()


@contextlib.contextmanager
def _sigterm_as_interrupt():
    """While a command runs, SIGTERM unwinds like Ctrl-C (the default would end the process on the
    spot, leaving temporary files); the previous handler comes back afterwards."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


class _Group(click.Group):
    """A click group that reports SdmtoolError as one line and its exit code, never a traceback;
    an interrupt (Ctrl-C, SIGTERM) is one line too, after the writers have cleaned up."""

    def invoke(self, ctx: click.Context):
        try:
            with _sigterm_as_interrupt():
                return super().invoke(ctx)
        except SdmtoolError as exc:
            click.echo(f"error: {exc}", err=True)
            sys.exit(exc.exit_code)
        except KeyboardInterrupt as exc:
            signum = signal.SIGTERM if isinstance(exc, Terminated) else signal.SIGINT
            click.echo(f"error: stopped by {signum.name}; nothing half-written is left (what was finished is kept)", err=True)
            sys.exit(128 + signum)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="sdmtool")
def main() -> None:
    """Sparse Distributed Memory experiments on robot recordings (Jockel, Mendes et al., ICDL 2009)."""


# Commands are added below, one section per stage.


# --- run and report -------------------------------------------------------------------------


@main.command(short_help="Run a recipe's cases (or some of them: --case).")
@click.argument("recipe", type=click.Path(dir_okay=False, path_type=str))
@click.option("--dry-run", is_flag=True, help="Print the expanded cases and their sizes; run nothing.")
@click.option("--case", "patterns", multiple=True, metavar="PATTERN",
              help="Only the cases whose names match PATTERN (shell-style: 'nav*', '*5copies*'); repeatable. Their results are the full run's.")
@click.option("--list", "list_cases", is_flag=True, help="Print the recipe's case names, one a line; run nothing (no dataset needed).")
@click.option("--jobs", "-j", type=click.IntRange(min=1), default=None, help="Cases run at once (default: as many as fit in memory, at most the CPU count).")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=str), default="results", show_default=True)
@click.option("--force", is_flag=True, help="Rerun cases whose results already exist.")
@click.option("--quiet", "-q", is_flag=True, help="No progress bar.")
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="Run on Dask: tcp://HOST:PORT (a running `dask scheduler`), local:N (N local worker processes) or local:N:SIZE (each limited to SIZE, e.g. local:2:4GiB).")
def run(recipe: str, dry_run: bool, patterns: tuple[str, ...], list_cases: bool, jobs: int | None, out_dir: str, force: bool,
        quiet: bool, scheduler: str | None) -> None:
    """Run the experiment(s) a RECIPE declares; results go to OUT/<recipe>/<case>.json.

    A second run on the same OUT computes only the cases no other run holds, and waits for those.
    """
    from pathlib import Path

    from sdmtool.errors import UsageError
    from sdmtool.recipe.load import load_recipe
    from sdmtool.runs import runner
    from sdmtool.runs.summary import format_rows, summary_rows

    if scheduler is not None:
        from sdmtool.cluster import scheduler as cluster

        where = cluster.parse_scheduler(scheduler)  # a bad address fails before any planning
        if jobs is not None:
            raise UsageError("--jobs does not apply with --scheduler: the cluster's workers decide how many cases run at once")
    loaded = load_recipe(recipe).selected(list(patterns))
    if list_cases:
        for case in loaded.cases:
            click.echo(case.name)
        return
    planned = runner.plan(loaded, Path(out_dir))
    if dry_run:
        from sdmtool.recipe.check import describe_layouts

        rows = runner.describe(planned)
        click.echo(f"{loaded.name}: {len(rows)} case(s)")
        click.echo(format_rows(rows))
        for line in describe_layouts(loaded.cases):
            click.echo(line)
        if scheduler is not None:
            click.echo(cluster.check_memory(where, planned))
        else:
            fit, available = runner.fitting_jobs(planned, jobs)
            if available is not None:
                click.echo(f"memory: {available} available; {fit} case(s) at once fit" + ("" if jobs else " (the default --jobs)"))
        return
    notify = lambda text: click.echo(text, err=True)  # noqa: E731
    if scheduler is not None:
        factory = cluster.dask_executor_factory(where, planned, notify=notify)
        outcome = runner.run_planned(planned, jobs=None, executor_factory=factory, force=force, progress=not quiet, notify=notify)
    else:
        outcome = runner.run_planned(planned, jobs=jobs, force=force, progress=not quiet, notify=notify)
    elsewhere = f", {len(outcome.elsewhere)} done by another run" if outcome.elsewhere else ""
    click.echo(
        f"{loaded.name}: {len(outcome.ran)} ran, {len(outcome.skipped)} already done{elsewhere}, {len(outcome.failed)} failed"
        f" -> {Path(out_dir) / loaded.name}"
    )
    rows, warnings = summary_rows(planned)
    if rows:
        click.echo(format_rows(rows))
    for line in warnings:
        click.echo(line, err=True)
    for error in outcome.failed.values():
        click.echo(f"error: {error}", err=True)
    if not outcome.ok:
        sys.exit(1)


@main.command(short_help="Tables beside the paper's, findings and figures from results.")
@click.argument("results", nargs=-1, required=True, type=click.Path(path_type=str))
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=str), default=None,
              help="Report folder (default: reports/<recipe>, a folder of the reported recipe's own).")
@click.option("--format", "formats", default="md,csv", show_default=True, help="Comma-separated: md, csv, tex.")
@click.option("--no-plots", is_flag=True, help="Tables only.")
@click.option("--force", is_flag=True, help="Replace a report of other recipes (or files no report wrote) in --out.")
@click.option("--quiet", "-q", is_flag=True, help="No progress bar.")
def report(results: tuple[str, ...], out_dir: str | None, formats: str, no_plots: bool, force: bool, quiet: bool) -> None:
    """Write Table IV beside the paper's, the findings and the figures from RESULTS files or folders.

    The folder is replaced whole at the end: an interrupted report leaves the previous one as it was;
    a README or subfolders holding other reports stay.
    """
    from pathlib import Path

    from sdmtool.report import build_report

    fmts = [f.strip() for f in formats.split(",") if f.strip()]
    written, failed = build_report(list(results), None if out_dir is None else Path(out_dir), fmts, plots=not no_plots, force=force,
                                   progress=not quiet)
    for path in written:
        click.echo(str(path))
    if failed:
        click.echo(f"warning: {len(failed)} failed case(s) left out: {', '.join(failed)}", err=True)


@main.group(short_help="Write a recipe that fits a dataset (recipe new).")
def recipe() -> None:
    """Write recipes."""


@recipe.command("new")
@click.option("--dataset", "dataset_dir", required=True, type=click.Path(file_okay=False, path_type=str), help="Dataset folder written by `sdmtool ingest`.")
@click.option("--out", required=True, type=click.Path(dir_okay=False, path_type=str), help="Recipe file to write, e.g. recipes/mine.toml.")
@click.option("--force", is_flag=True, help="Replace an existing recipe file.")
@click.option("--learn", default=None, metavar="LABEL", help="The learning run, by label (default: the dataset's first run).")
@click.option("--test", "tests", multiple=True, metavar="LABEL",
              help="A test run, by label; once per run (default: every run but the learning run).")
def recipe_new(dataset_dir: str, out: str, force: bool, learn: str | None, tests: tuple[str, ...]) -> None:
    """Write a commented recipe that fits a dataset: protocol from its kind, layout from its fields,
    the three modes with 1 and 5 copies, the runs chosen with --learn / --test (default: the first
    run learns, the others are test runs). Says on stderr which run is which and what it chose;
    prints the recipe's path."""
    from sdmtool.experiments.manipulation import loops_reaching_end
    from sdmtool.recipe.new import write_recipe

    path, written = write_recipe(dataset_dir, out, force=force, learn=learn, tests=list(tests) or None,
                                 loops=loops_reaching_end)
    for line in written.notes:  # which run is which, and the choices: stdout stays the path alone
        click.echo(line, err=True)
    click.echo(str(path))


# --- info and ingest (recordings -> datasets) ----------------------------------------------


@main.command(short_help="Topics of recordings, or the content of dataset folders.")
@click.argument("paths", nargs=-1, required=True, type=click.Path(path_type=str))
@click.option("--typestore", default=None, help="Typestore for recordings without type definitions (e.g. ros2_humble, ros1_noetic).")
@click.option("--scan", is_flag=True, help="Count every message in a full pass instead of reading the recording's index.")
def info(paths: tuple[str, ...], typestore: str | None, scan: bool) -> None:
    """Topics of recordings (.bag, .mcap, .db3, rosbag2 folder) or the content of dataset folders."""
    from pathlib import Path

    from sdmtool.dataset.store import MANIFEST, load_dataset
    from sdmtool.sources import ServicesOnly, open_recording
    from sdmtool.sources.index import foreign_mcap, read_index
    from sdmtool.sources.peek import PEEKS
    from sdmtool.sources.read import resolve_typestore

    if typestore is not None:
        resolve_typestore(typestore, "ros1")  # a bad name is refused even where the index needs no typestore
    for text in paths:
        path = Path(text)
        if path.is_dir() and (path / MANIFEST).is_file():
            ds = load_dataset(path)
            # load_dataset verified the manifest's hash against the arrays: no second pass over them
            click.echo(f"{path}: {ds.kind} dataset, {len(ds.sequences)} sequence(s), {ds.n_frames} frames, sha256 {ds.manifest['content_sha256']}")
            outline = ds.outline()
            if ds.kind == "manipulation":
                pose = "tool pose x, y, z m, roll, pitch, yaw deg" if outline.has_pose else "no tool pose (joints only)"
                click.echo(f"  joints (deg): {', '.join(outline.joint_names)}; {pose}")
            for seq in ds.sequences:
                shapes = ", ".join(f"{n} {a.dtype}{list(a.shape)}" for n, a in seq.fields.items())
                click.echo(f"  {seq.label}: {len(seq)} frames: {shapes}")
            for src in ds.manifest.get("sources", []):
                click.echo(f"  source {src['path']} ({src['bytes']} bytes) sha256 {src['sha256']}")
            continue
        try:
            foreign = foreign_mcap(path, scan=scan)  # an MCAP file of other messages (an export)
            indexed = foreign or (None if scan else read_index(path))
            if indexed is not None:
                label, summaries, details = indexed.label, indexed.topics, indexed.details
                source = "full pass" if scan else "from the index"
            else:
                with open_recording(path, typestore=typestore) as rec:
                    label, summaries = f"{rec.kind} recording", rec.summaries()
                    details = rec.first_message_details(s.name for s in summaries if s.msgtype in PEEKS and s.count)
                source = "full pass" if scan else "full pass: the recording has no index"
        except ServicesOnly as only:
            click.echo(f"{path}: ros2 recording with services only, no topics; {len(only.services)} service(s):")
            for s in only.services:
                click.echo(f"  {s.service} ({s.service_type}): {s.count} event(s)")
            continue
        click.echo(f"{path}: {label}, {len(summaries)} topic(s) ({source})")
        width = max((len(s.name) for s in summaries), default=5)
        types = max((len(s.msgtype) for s in summaries), default=4)
        click.echo(f"  {'topic':<{width}}  {'type':<{types}}  {'count':>7} {'rate Hz':>8} {'duration s':>10}  first message")
        for s in summaries:
            click.echo(f"  {s.name:<{width}}  {s.msgtype:<{types}}  {s.count:>7} {s.rate_hz:>8.2f} {s.duration_s:>10.3f}  {details.get(s.name, '')}".rstrip())


@main.command(short_help="Recordings or frame folders into a dataset folder, one run each.")
@click.argument("paths", nargs=-1, required=True, type=click.Path(path_type=str))
@click.option("--kind", required=True, type=click.Choice(["navigation", "manipulation"]))
@click.option("--out", required=True, type=click.Path(path_type=str), help="Dataset folder to create, e.g. datasets/NAME.")
@click.option("--label", "labels", multiple=True, help="Sequence label, once per run in order (a benchmark folder is two runs; default: file or folder name).")
@click.option("--image-topic", default=None, help="navigation: the Image or CompressedImage topic (default: the only one; needed when there are several).")
@click.option("--joint-topic", default=None, help="manipulation: the JointState topic (default: the only one; needed when there are several).")
@click.option("--joints", default=None, help="Joint names (1 to 32), comma-separated, in the order to store (default: every joint, in message order).")
@click.option("--pose-topic", default=None, help="PoseStamped or Odometry topic; 'none' to skip it (manipulation: joints only; a folder of frames: its CSV's pose columns).")
@click.option("--motion-topic", default=None, help="Twist, TwistStamped or Odometry topic ('none' to skip).")
@click.option("--size", default=None, help="Navigation frame size WIDTHxHEIGHT (default: the largest within 80x64 that keeps the first run's aspect, never enlarged).")
@click.option("--no-equalise", is_flag=True, help="Skip histogram equalisation of navigation frames.")
@click.option("--rate", type=float, default=None, help="Resample to this rate in Hz (nearest frame per tick).")
@click.option("--tolerance", type=float, default=0.1, show_default=True, help="Pairing tolerance in seconds.")
@click.option("--typestore", default=None, help="Typestore for recordings without type definitions.")
@click.option("--force", is_flag=True, help="Replace an existing output dataset.")
@click.option("--quiet", "-q", is_flag=True, help="No progress bar.")
def ingest(paths, kind, out, labels, image_topic, joint_topic, joints, pose_topic, motion_topic, size, no_equalise, rate, tolerance, typestore, force, quiet) -> None:
    """Read recordings (one sequence each, first = learning run) into a dataset folder.

    A PATH may also be a folder of image files (navigation: one run, frames in natural order,
    times and poses from a times.csv / timestamps.csv / poses.csv beside them, else a nominal 10 Hz
    clock), or, as the only PATH, a benchmark folder: reference/ (learning run), query/ and a
    ground-truth file (gt.npy or gt.csv), stored as the query run's field `truth`.
    """
    from sdmtool.dataset import ingest as ingest_recordings
    from sdmtool.dataset.preprocess import parse_size
    from sdmtool.errors import UsageError

    try:
        width_height = None if size is None else parse_size(size)
    except ValueError as err:
        raise UsageError(f"--size: {err}") from None
    ds = ingest_recordings(
        list(paths), kind=kind, out=out, force=force, labels=list(labels) or None,
        image_topic=image_topic, joint_topic=joint_topic,
        joints=[j.strip() for j in joints.split(",")] if joints else None,
        pose_topic=pose_topic, motion_topic=motion_topic, size=width_height, equalise=not no_equalise,
        rate_hz=rate, typestore=typestore, tolerance_s=tolerance,
        notify=lambda text: click.echo(text, err=True), progress=not quiet,
    )
    # save_dataset put the content hash in the manifest: no second pass over the arrays
    click.echo(f"{out}: {kind} dataset, {len(ds.sequences)} sequence(s), {ds.n_frames} frames, sha256 {ds.manifest['content_sha256']}")


@main.command(short_help="Write the reference recordings (Lizard, PA10-6C, Panda).")
@click.argument("domain", type=click.Choice(["navigation", "manipulation"]))
@click.option("--out", required=True, type=click.Path(path_type=str), help="Folder for the recordings, e.g. datasets/recordings/navigation.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True, help="Seed of every random choice (same seed, same bytes).")
@click.option("--force", is_flag=True, help="Replace recordings already in the folder.")
@click.option("--arm", type=click.Choice(["pa10", "panda"]), default=None,
              help="manipulation: the PA10-6C with its tool pose (default) or a Franka Panda demonstration, joint states only.")
@click.option("--testbed", type=click.Choice(["arena", "paper"]), default=None,
              help="navigation: our textured arena with objects, every run (default), or the paper's testbed (an empty white sheet, a dim camera), the learning and repeat runs.")
@click.option("--conditions", type=click.Choice(["same", "other"]), default=None,
              help="navigation: instead of the shipped set, a learning and a test traversal of one route, the test under the same conditions or another season, light and speed.")
@click.option("--frames", type=click.IntRange(min=10), default=None,
              help="navigation: the traversal pair along a serpentine route of this many views through a hall built for it (conditions default: same).")
@click.option("--camera", "camera_size", default=None, metavar="WxH",
              help="navigation traversal pair: the camera's image size (default 240x192; smaller renders faster).")
@click.option("--quiet", "-q", is_flag=True, help="No progress bar.")
def simulate(domain, out, seed, force, arm, testbed, conditions, frames, camera_size, quiet) -> None:
    """Write the reference recordings of DOMAIN (Lizard arena, PA10-6C or Panda arm) as MCAP and bag
    files, or (--conditions, --frames) a learning and a test traversal with their true poses."""
    from sdmtool.dataset.preprocess import parse_size
    from sdmtool.errors import UsageError
    from sdmtool.sim.recordings import SIMULATORS, simulate_traversals

    if arm is not None and domain != "manipulation":
        raise UsageError(f"--arm applies to the manipulation domain; got domain {domain!r}")
    pair = conditions is not None or frames is not None
    for given, name in ((testbed, "--testbed"), (conditions, "--conditions"), (frames, "--frames"), (camera_size, "--camera")):
        if given is not None and domain != "navigation":
            raise UsageError(f"{name} applies to the navigation domain; got domain {domain!r}")
    if pair and testbed is not None:
        raise UsageError("--testbed writes the shipped set; --conditions and --frames write a traversal pair in the arena or a hall: give one or the other")
    if camera_size is not None and not pair:
        raise UsageError("--camera applies to a traversal pair (--conditions or --frames)")
    if pair:
        from sdmtool.sim.camera import Camera

        try:
            camera = Camera(*parse_size(camera_size)) if camera_size else None
        except ValueError as err:
            raise UsageError(f"--camera: {err}") from None
        paths = simulate_traversals(out, seed, overwrite=force, condition=conditions or "same", frames=frames, camera=camera,
                                    progress=not quiet)
    else:
        options = {"arm": arm} if arm else {"testbed": testbed} if testbed else {}
        paths = SIMULATORS[domain](out, seed, overwrite=force, progress=not quiet, **options)
    for path in paths:
        click.echo(str(path))


# --- export (results -> Foxglove) -----------------------------------------------------------


@main.command(short_help="Results as MCAP files that Foxglove opens.")
@click.argument("results", nargs=-1, required=True, type=click.Path(path_type=str))
@click.option("--out", default="exports", show_default=True, type=click.Path(path_type=str), help="FILE.mcap for one result, else a folder: OUT/<recipe>/<case>.mcap.")
@click.option("--force", is_flag=True, help="Replace exported files that exist already.")
def export(results: tuple[str, ...], out: str, force: bool) -> None:
    """Write RESULTS files or folders as MCAP files that Foxglove opens (layout: docs/foxglove-layout.json)."""
    from sdmtool.export import export_results

    summary = export_results(list(results), out, force=force)
    for path in summary.written:
        click.echo(str(path))
    for line in summary.skipped:
        click.echo(f"skipped: {line}", err=True)
