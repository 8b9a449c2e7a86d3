"""Pictures saved beside the reference recordings: contact sheets of runs, a Fig.-4-style plot.

Contact sheets are assembled with numpy and written with OpenCV (fast, byte-stable); the joint
plot uses matplotlib's Agg backend and never opens a window. PNGs are written to a temporary name
and renamed.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Sequence
from pathlib import Path

import cv2
import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen first)

from sdmtool.atomic import signals_held  # noqa: E402
from sdmtool.errors import RecordingError  # noqa: E402
from sdmtool.sim import scalar_math as libm  # noqa: E402
from sdmtool.sim.pa10 import FIG4_LABELS, joint_positions  # noqa: E402


def _write_atomically(path: Path, writer: Callable[[Path], None]) -> Path:
    """Run `writer` on a temporary name beside `path`, then rename; on any failure drop the temp file."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}.png")
    try:
        writer(tmp)
        os.replace(tmp, path)
    except BaseException as err:
        with signals_held(), contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        if isinstance(err, (OSError, cv2.error)):
            reason = err.strerror if isinstance(err, OSError) and err.strerror else str(err).strip().splitlines()[-1]
            raise RecordingError(f"{path}: cannot write there ({reason})") from None
        raise
    return path


def _imwrite(path: Path, image_bgr: np.ndarray) -> Callable[[Path], None]:
    """A writer for `_write_atomically` that saves `image_bgr` as the PNG `path` (via a temp name)."""
    def write(tmp: Path) -> None:
        if not cv2.imwrite(str(tmp), image_bgr):  # OpenCV reports failure by a flag, not an exception
            raise RecordingError(f"{path}: cannot write there (OpenCV could not write the PNG)")
    return write


def contact_sheet(images: np.ndarray, path: Path, *, columns: int = 11, scale: float = 0.4,
                  title: str = "") -> Path:
    """A grid of thumbnails (index in each corner) of rgb images (n, H, W, 3) as a PNG."""
    n, h, w, _ = images.shape
    th, tw = int(round(h * scale)), int(round(w * scale))
    rows = int(np.ceil(n / columns))
    pad, head = 4, 28 if title else 0
    sheet = np.full((head + rows * (th + pad) + pad, columns * (tw + pad) + pad, 3), 255, np.uint8)
    for i, img in enumerate(images):
        r, c = divmod(i, columns)
        thumb = cv2.resize(img, (tw, th), interpolation=cv2.INTER_AREA)
        cv2.putText(thumb, str(i), (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 0), 1,
                    cv2.LINE_AA)
        y, x = head + pad + r * (th + pad), pad + c * (tw + pad)
        sheet[y:y + th, x:x + tw] = thumb
    if title:
        cv2.putText(sheet, title, (pad, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1,
                    cv2.LINE_AA)
    return _write_atomically(path, _imwrite(path, cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR)))


def joint_plot(joints_deg: np.ndarray, path: Path, *, title: str = "", labels: Sequence[str] = FIG4_LABELS,
               positions: Callable[[np.ndarray], np.ndarray] = joint_positions, ylim: tuple[float, float] = (-110, 210)) -> Path:
    """Fig.-4-style joint angles over the samples, beside a side view of the arm along the motion.

    `labels` name the joints (default: the PA10's Fig. 4 names) and `positions` gives the arm's
    frame positions (n, frames, 3) for the side view (default: the PA10's kinematics)."""
    fig, (ax, side) = plt.subplots(1, 2, figsize=(11, 4.2), gridspec_kw={"width_ratios": [1.5, 1]})
    for j, label in enumerate(labels):
        ax.plot(np.arange(len(joints_deg)), joints_deg[:, j], label=label, linewidth=1.4)
    ax.set_xlabel("Progress [samples]")
    ax.set_ylabel("Angle [deg]")
    ax.set_ylim(*ylim)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    ax.set_title(title or "PA10-6C trajectory (cf. paper Fig. 4)", fontsize=10)

    # Side view in the arm's own vertical plane (turned with the first joint, about the vertical).
    links = positions(joints_deg)
    q1 = np.radians(joints_deg[:, 0])[:, None]
    reach = links[:, :, 0] * libm.cos(q1) + links[:, :, 1] * libm.sin(q1)
    for k in np.linspace(0, len(joints_deg) - 1, 8).astype(int):
        side.plot(reach[k], links[k, :, 2], "-o", markersize=2, linewidth=1.2,
                  alpha=0.35 + 0.65 * k / len(joints_deg))
    side.plot(reach[:, -1], links[:, -1, 2], "k:", linewidth=1, label="tool path")
    side.set_aspect("equal")
    side.set_xlabel("reach in the arm plane [m]")
    side.set_ylabel("height above the arm base [m]")
    side.set_title("arm at 8 instants (side view)", fontsize=10)
    side.grid(True, alpha=0.3)
    side.legend(fontsize=8)
    fig.tight_layout()
    try:
        return _write_atomically(path, lambda tmp: fig.savefig(tmp, format="png", dpi=100, metadata={"Software": None}))
    finally:
        plt.close(fig)
