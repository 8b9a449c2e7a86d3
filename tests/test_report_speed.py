"""What keeps `sdmtool report` short (issue 36: a report of 6 cases in under 10 s on 2 cores),
held without timing anything: Table I's transitions are written without the numba hill climb,
whose count the report carries and this test recomputes, and a figure's PNG is laid out and
drawn once, into the bytes savefig alone writes."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
from matplotlib.figure import Figure
from matplotlib.layout_engine import ConstrainedLayoutEngine

from sdmtool.encoding.transitions import table_one
from sdmtool.report import plots, tables


def test_the_reported_8_bit_optimised_count_is_the_hill_climbs():
    assert tables.OPTIMISED_8BIT_TRANSITIONS == table_one("optimised", 8)[1]
    frame = tables.transitions_table()
    row = frame[(frame["code"] == "optimised") & (frame["bits"] == 8)]
    assert row["undesirable_transitions"].tolist() == [table_one("optimised", 8)[1]]


def test_the_transitions_table_loads_no_numba():
    code = ("import sys; from sdmtool.report.tables import transitions_table; "
            "print(transitions_table()['undesirable_transitions'].tolist()); print('numba' in sys.modules)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    counts, numba = done.stdout.split("\n")[:2]
    assert numba == "False"
    assert counts == str([table_one(c, b)[1] for b in (3, 8) for c in ("nbc", "gray", "optimised")])


def _figure():
    fig, axes = plots._grid(4)
    for k, ax in enumerate(axes[:4]):
        ax.plot(np.arange(10) * 10 ** k, label=f"run {k}")
        ax.set(title=f"a title {k}\non two lines", xlabel="test frame", ylabel="predicted index i")
    axes[3].set_aspect("equal")  # laid out differently at the PNG's 120 dpi and the PDF's 72
    plots._legend(axes[0], fontsize=7)
    return fig


def test_the_png_is_drawn_once_and_both_files_have_the_bytes_savefig_alone_writes(tmp_path, monkeypatch):
    expected = {}
    for fmt, metadata in (("png", plots._PNG_METADATA), ("pdf", plots._PDF_METADATA)):
        path = tmp_path / f"alone.{fmt}"
        _figure().savefig(path, format=fmt, dpi=120, metadata=metadata)
        expected[fmt] = path.read_bytes()
    plots.plt.close("all")
    layouts, draws = [], []
    execute, draw = ConstrainedLayoutEngine.execute, Figure.draw

    def counted_layout(self, fig):
        layouts.append(fig.dpi)
        return execute(self, fig)

    def counted_draw(self, renderer):
        draws.append(type(renderer).__name__)
        return draw(self, renderer)

    monkeypatch.setattr(ConstrainedLayoutEngine, "execute", counted_layout)
    monkeypatch.setattr(Figure, "draw", counted_draw)
    written = plots.save_figure(_figure(), tmp_path / "grid")
    assert [p.name for p in written] == ["grid.png", "grid.pdf"]
    assert {p.suffix[1:]: p.read_bytes() for p in written} == expected
    # The PNG laid out at its 120 dpi and drawn once (savefig alone draws it twice: once rendering
    # nothing, to lay it out); the PDF laid out and drawn by savefig, at 72 dpi.
    assert layouts == [120, 72]
    assert draws == ["RendererAgg", "MixedModeRenderer", "MixedModeRenderer"]
