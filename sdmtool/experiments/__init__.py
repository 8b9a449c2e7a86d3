"""Experiment protocols; `run_protocol` picks one by the case's protocol name."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from sdmtool.errors import DatasetError

if TYPE_CHECKING:  # the protocols (and their heavy imports) load only when a case runs
    import numpy as np

    from sdmtool.dataset import Dataset
    from sdmtool.recipe.model import Case


def run_protocol(case: Case, dataset: Dataset | None) -> tuple[dict, dict[str, np.ndarray]]:
    """Run the case's protocol; return (metrics, arrays)."""
    from sdmtool.experiments.drive import run_autonomous, run_drive
    from sdmtool.experiments.manipulation import run_manipulation
    from sdmtool.experiments.navigation import run_navigation
    from sdmtool.experiments.theory import run_theory

    protocols: dict[str, tuple[str | None, Callable]] = {
        "navigation-replay": ("navigation", run_navigation),
        "manipulation-closed-loop": ("manipulation", run_manipulation),
        "navigation-closed-loop": ("navigation", run_drive),
        "navigation-autonomous": ("navigation", run_autonomous),
        "theory-activation": (None, lambda c, _d: run_theory(c)),
    }
    kind, run = protocols[case.protocol.name]
    if kind is not None and (dataset is None or dataset.kind != kind):
        found = "no dataset" if dataset is None else f"a {dataset.kind} dataset"
        raise DatasetError(f"protocol {case.protocol.name!r} needs a {kind} dataset, got {found}")
    if dataset is not None and case.layout is not None:
        case = _resolved(case, dataset)
    return run(case, dataset)


def _resolved(case: Case, dataset: Dataset) -> Case:
    """The case with its layout fitted to the dataset (as the recipe check does when the dataset is
    there at load time; a case planned before its dataset existed gets it here)."""
    from sdmtool.recipe.check import resolve_layout

    layout, problems = resolve_layout(case.layout, dataset.outline())
    if problems:
        raise DatasetError(problems[0])
    return case.model_copy(update={"layout": layout})
