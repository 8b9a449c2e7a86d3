"""What ingest did to a run's frames, said once per run and kept in its manifest entry: the size
from -> to, whether the aspect ratio was kept, and whether the frames were histogram equalised.

By default ingest keeps the camera's aspect (the largest size within 80x64, the paper's, never
enlarged: preprocess.Preprocessing); an explicit `--size` of another aspect stretches the frames,
and the user should see that.
"""

from __future__ import annotations

from math import gcd

from sdmtool.dataset.preprocess import Preprocessing


def aspect(width: int, height: int) -> str:
    """'5:4' for 240x192, '2:1' for 64x32 (the ratio in lowest terms)."""
    g = gcd(width, height) or 1
    return f"{width // g}:{height // g}"


def frames_report(where: str, source: tuple[int, int], params: Preprocessing) -> tuple[str, dict]:
    """The line for the terminal and the manifest facts, for frames of `source` (width, height)."""
    w0, h0 = source
    w, h = params.size_for(w0, h0)
    if w0 * h == w * h0:  # exact: a ratio that is off by a pixel is not exactly kept
        kept = "kept"
    elif params.fit or (params.box is not None and (w, h) == Preprocessing(*params.box, fit=True).size_for(w0, h0)):
        kept = "kept to the nearest pixel"  # the default rule rounded the height or width
    else:
        kept = "changed"
    equalised = "histogram equalised (cv2.equalizeHist per frame)" if params.equalise else "not histogram equalised (--no-equalise)"
    line = f"{where}: frames {w0}x{h0} ({aspect(w0, h0)}) -> {w}x{h} ({aspect(w, h)}): aspect {kept}; {equalised}"
    facts = {
        "from": [w0, h0],
        "from_aspect": aspect(w0, h0),
        "to": [w, h],
        "to_aspect": aspect(w, h),
        "aspect": kept,
        "equalised": params.equalise,
    }
    return line, facts
