"""Check a recipe's cases against their datasets before anything runs, from the datasets' manifests.

What a case asks of its dataset: a protocol for the dataset's kind, runs the dataset has, and an
item layout built from (or fitting) the dataset's fields. The manipulation preset takes the
dataset's joints and tool pose: `resolve_layout` fills them into `layout.joints` and `layout.pose`,
so the resolved case (what a worker runs and a result records) says which item it used.
Only manifests are read here (no arrays), so checking a sweep of many cases stays cheap.
"""

from __future__ import annotations

from pathlib import Path

from sdmtool.dataset.model import Dataset, DatasetOutline, Sequence
from sdmtool.dataset.store import MANIFEST, read_manifest
from sdmtool.errors import DatasetError

# The dataset kind each protocol needs (the theory check needs no dataset).
PROTOCOL_KIND = {"navigation-replay": "navigation", "manipulation-closed-loop": "manipulation"}


class Outlines:
    """Dataset outlines by folder, each manifest read once per recipe; None where no dataset is there yet
    (the runner then says so when it loads the dataset)."""

    def __init__(self) -> None:
        self._cache: dict[Path, DatasetOutline | None | DatasetError] = {}

    def get(self, folder: Path) -> DatasetOutline | None:
        """The outline of the dataset in `folder`; raises DatasetError for a folder that is not a readable dataset."""
        if folder not in self._cache:
            try:
                found = DatasetOutline.from_manifest(read_manifest(folder), str(folder)) if (folder / MANIFEST).is_file() else None
            except DatasetError as exc:
                found = exc
            self._cache[folder] = found
        found = self._cache[folder]
        if isinstance(found, DatasetError):
            raise found
        return found


def check_runs(outline: DatasetOutline, dataset, protocol) -> list[str]:
    """Problems with the runs a case names (dataset.learn, dataset.test, protocol.starts, protocol.unknown)."""
    from sdmtool.dataset.runs import run_index  # the same wording as at run time

    # a Dataset of labels only: run_index reads nothing else
    labels_only = Dataset(outline.kind, [Sequence(label, {}) for label in outline.labels])
    refs = [("dataset.learn", dataset.learn)]
    refs += [("dataset.test", r) for r in (dataset.test if dataset.test != "rest" else [])]
    if protocol is not None:
        refs += [("protocol.starts", r) for r in protocol.starts] + [("protocol.unknown", r) for r in protocol.unknown]
    problems = []
    for key, ref in refs:
        try:
            run_index(labels_only, ref, key)
        except DatasetError as exc:
            problems.append(str(exc))
    # The closed-loop drive makes its own test runs in the simulator; the other protocols read some.
    reads_tests = protocol is None or protocol.name not in ("navigation-closed-loop", "navigation-autonomous")
    if reads_tests and dataset.test == "rest" and len(outline.labels) < 2:
        problems.append("dataset.test: no test runs; the dataset has only the learning run")
    return problems


def check_protocol(outline: DatasetOutline, protocol) -> list[str]:
    kind = PROTOCOL_KIND.get(protocol.name)
    if kind is None or kind == outline.kind:
        return []
    return [f"protocol.name: {protocol.name!r} needs a {kind} dataset; {outline.path} is a {outline.kind} dataset"]


def resolve_layout(layout, outline: DatasetOutline):
    """(the layout spec with the dataset's joints and pose filled in, problems of the layout against the dataset)."""
    if layout.preset == "navigation":
        return layout, _image_problems(layout, outline)
    if layout.preset == "manipulation":
        return _arm_layout(layout, outline)
    return layout, _field_problems(layout, outline)


def _image_problems(layout, outline: DatasetOutline) -> list[str]:
    width, height = layout.image_size
    image = outline.fields.get("image", ("", ()))[1]
    if outline.kind != "navigation" or tuple(image) == (height, width):
        return []
    return [f"layout.image_size: {width}x{height}, but the images of {outline.path} are {image[1]}x{image[0]} (width x height); expected [{image[1]}, {image[0]}]"]


def _arm_layout(layout, outline: DatasetOutline):
    if outline.kind != "manipulation":
        return layout, []  # the protocol check already says what is wrong
    names = list(outline.joint_names)
    problems = []
    if layout.joints is not None and layout.joints != names:
        problems.append(f"layout.joints: {', '.join(layout.joints)}, but the joints of {outline.path} are {', '.join(names)}")
    if layout.pose and not outline.has_pose:
        problems.append(f"layout.pose: true, but {outline.path} has joints only (no tool pose); expected false or no key")
    pose = outline.has_pose if layout.pose is None else layout.pose
    return layout.model_copy(update={"joints": names, "pose": pose}), problems


def _field_problems(layout, outline: DatasetOutline) -> list[str]:
    from sdmtool.recipe.case_layout import record_fields

    given = record_fields(outline)
    problems = []
    for k, field in enumerate(layout.fields or []):
        if field.name not in given:
            problems.append(f"layout.fields[{k}]: field {field.name!r} is not in the items of {outline.path}; expected one of {', '.join(given)}")
        elif tuple(field.shape) != given[field.name][1]:
            problems.append(
                f"layout.fields[{k}]: field {field.name!r} has shape {list(field.shape)}, but {outline.path} gives {list(given[field.name][1])}"
            )
    return problems


def check_layout_for_protocol(layout_names: list[str], protocol) -> list[str]:
    """The closed loop reads the joints back from each recalled item."""
    from sdmtool.recipe.case_layout import joint_fields

    if protocol.name == "manipulation-closed-loop" and not joint_fields(layout_names):
        return ["layout: the manipulation closed loop needs joint fields j1..jN in the item; the layout has none"]
    return []


def describe_layouts(cases) -> list[str]:
    """What `--dry-run` prints about the item layouts: one block per distinct layout (naming the cases
    that use it) with every field's dtype, unit, range, resolution, role and width per encoding."""
    from sdmtool.recipe.case_layout import build_codec

    groups: dict[str, list] = {}
    for case in cases:
        if case.layout is not None and case.encoding is not None:
            groups.setdefault(case.layout.model_dump_json(), []).append(case)
    lines = []
    for group in groups.values():
        codecs = {}
        for case in group:  # one codec per encoding (with its options) the cases use
            codecs.setdefault(f"{case.encoding.name}{_options(case.encoding.options)}", build_codec(case))
        layout = next(iter(codecs.values())).layout
        names = dict(zip([f"j{k}" for k in range(1, 33)], group[0].layout.joints or (), strict=False))
        counts: dict[str, int] = {}
        for f in layout.fields:
            counts[f.dtype] = counts.get(f.dtype, 0) + f.size
        sizes = " + ".join(f"{n} {dtype}" for dtype, n in counts.items())
        lines.append(f"layout {_layout_title(group[0].layout, layout)}: {len(layout.fields)} fields, {sizes} = {layout.nbytes * 8} bits"
                     f" (case{'s' if len(group) > 1 else ''} {', '.join(c.name for c in group)})")
        rows = [["field", "joint", "dtype", "shape", "unit", "range", "resolution", "role", *(f"{e} {'bits' if c.storage_kind == 'bits' else 'numbers'}" for e, c in codecs.items())]]
        for f in layout.fields:
            rng = "-" if f.is_float and f.low == -float("inf") else f"[{_num(f.low)}, {_num(f.high)}]"
            rows.append([f.name, names.get(f.name, ""), f.dtype, "x".join(map(str, f.shape)) or "1", _unit(f), rng,
                         _num(f.resolution) if f.resolution is not None else "-", f.role,
                         *(str(c.field_widths()[f.name]) for c in codecs.values())])
        rows.append(["total", "", "", "", "", "", "", "", *(str(c.width) for c in codecs.values())])
        widths = [max(len(r[k]) for r in rows) for k in range(len(rows[0]))]
        lines += ["  " + "  ".join(cell.ljust(w) for cell, w in zip(r, widths, strict=True)).rstrip() for r in rows]
        if group[0].layout.preset == "manipulation":
            lines.append("  (declared ranges; a run counts sum-code bits over the learning run's own ranges at 0.18 deg/mm a bit, "
                         "as vector_bits above: docs/encoding.md)")
    return lines


def _layout_title(spec, layout) -> str:
    if spec.preset == "manipulation":
        joints = len([f for f in layout.fields if f.quantity == "joints"])
        return f"manipulation preset, {joints} joint{'s' if joints != 1 else ''}" + (" + tool pose" if spec.pose is not False else ", joints only")
    return f"{spec.preset} preset" if spec.preset else f"{layout.name!r} (fields of the recipe)"


def _unit(field) -> str:
    from sdmtool.encoding.layout import QUANTITIES

    return QUANTITIES[field.quantity].unit if field.quantity in QUANTITIES else "-"


def _options(options: dict) -> str:
    return f" ({', '.join(f'{k}={v}' for k, v in sorted(options.items()))})" if options else ""


def _num(value: float) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)
