"""Navigation frame preprocessing: grey (done by the converter), area resize, histogram equalisation.

Frames can go through in batches, as one (n, height, width) array, so that a worker thread makes
one resize call per batch where the size allows, not one per frame: each return from a GIL-free
call must win the GIL back from the thread decoding messages, and per frame that cost more than
the work (benchmarks/bench_ingest.py). Equalisation stays one call per frame (its own histogram). A batch gives the pixels of frame-by-frame calls: the
area resize of whole blocks never mixes frames stacked into one tall image (tested).
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace

import cv2
import numpy as np

DEFAULT_BOX = (80, 64)  # the paper's frame size: the default frames fit inside it


@dataclass(frozen=True)
class Preprocessing:
    """Parameters of the frame pipeline; recorded in the manifest.

    ``fit``: (width, height) are a box, not the size: a camera's frames are scaled to the largest
    size inside it that keeps their aspect, never enlarged (ingest's default; an explicit
    ``--size`` is the size itself). :meth:`for_frames` fixes the size for a camera, keeping the
    box that chose it (``box``) for the manifest."""

    width: int = DEFAULT_BOX[0]
    height: int = DEFAULT_BOX[1]
    equalise: bool = True
    fit: bool = False
    box: tuple[int, int] | None = None

    def size_for(self, width: int, height: int) -> tuple[int, int]:
        """The stored (width, height) of frames of this size."""
        if not self.fit:
            return self.width, self.height
        scale = min(self.width / width, self.height / height, 1.0)
        return max(1, round(width * scale)), max(1, round(height * scale))

    def for_frames(self, width: int, height: int) -> Preprocessing:
        """The fixed-size pipeline for frames of this size (itself when the size is given)."""
        if not self.fit:
            return self
        w, h = self.size_for(width, height)
        return replace(self, width=w, height=h, fit=False, box=(self.width, self.height))

    def describe(self) -> dict:
        facts = {"width": self.width, "height": self.height, "equalise": self.equalise}
        if self.box is not None:
            facts["size_rule"] = (f"the largest size within {self.box[0]}x{self.box[1]} that keeps the first "
                                  "run's aspect, never enlarged (ingest's default)")
        return {
            **facts,
            "grey": "OpenCV cvtColor / IMREAD_GRAYSCALE (ITU-R BT.601 weights); 16-bit / 257; 32FC1 [0, 1] * 255",
            "interpolation": "cv2.INTER_AREA",
            "equalisation": "cv2.equalizeHist per frame" if self.equalise else "none",
        }


def parse_size(text: str) -> tuple[int, int]:
    """'80x64' -> (80, 64) as width, height; ValueError on anything else."""
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.isdigit() and int(p) > 0 for p in parts):
        raise ValueError(f"size {text!r} is not WIDTHxHEIGHT with positive integers, e.g. 80x64")
    return int(parts[0]), int(parts[1])


def equalise_frames(frames: np.ndarray) -> np.ndarray:
    """cv2.equalizeHist of each frame of an (n, h, w) uint8 array (each frame its own histogram)."""
    out = np.empty(frames.shape, np.uint8)  # C order: OpenCV writes into its rows
    for k in range(len(frames)):
        cv2.equalizeHist(frames[k], dst=out[k])
    return out


def resize_frames(grey: np.ndarray, width: int, height: int) -> np.ndarray:
    """(n, H, W) uint8 -> (n, height, width) by area averaging, as cv2.resize INTER_AREA per frame."""
    n, h0, w0 = grey.shape
    if (h0, w0) == (height, width):
        return grey
    if h0 % height == 0 and w0 % width == 0:
        # whole blocks of pixels: resizing the frames stacked into one tall image never averages
        # across two frames, so one call gives the pixels of n calls
        tall = np.ascontiguousarray(grey).reshape(n * h0, w0)
        return cv2.resize(tall, (width, n * height), interpolation=cv2.INTER_AREA).reshape(n, height, width)
    out = np.empty((n, height, width), np.uint8)
    for k in range(n):
        out[k] = cv2.resize(grey[k], (width, height), interpolation=cv2.INTER_AREA)
    return out


def preprocess_frames(grey: np.ndarray, params: Preprocessing) -> np.ndarray:
    """(n, H, W) grey uint8 frames -> (n, height, width) uint8, resized by area and optionally equalised."""
    small = resize_frames(grey, *params.size_for(grey.shape[2], grey.shape[1]))
    return equalise_frames(small) if params.equalise else small


def preprocess_frame(grey: np.ndarray, params: Preprocessing) -> np.ndarray:
    """One grey uint8 frame -> (height, width) uint8; the same pipeline as a batch of one."""
    return preprocess_frames(grey[None], params)[0]


class _OpenCVThreads:
    """OpenCV's own worker threads off while at least one user is inside (restored when the last
    leaves): the thread count is one setting for the whole process, so ingests that overlap in
    threads of one process must share it. Ingest runs its frames in threads of its own; on a small
    frame OpenCV's parallel split then costs more CPU than it saves (cvtColor of 320x256 rgb8: 93 us
    of CPU with 2 threads, 60 us with 1, on the 2-core test machine)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.users = 0
        self.before = 0

    @contextmanager
    def single(self) -> Iterator[None]:
        with self.lock:
            if self.users == 0:
                self.before = cv2.getNumThreads()
                cv2.setNumThreads(1)
            self.users += 1
        try:
            yield
        finally:
            with self.lock:
                self.users -= 1
                if self.users == 0:
                    cv2.setNumThreads(self.before)


opencv_single_threaded = _OpenCVThreads().single


def patch_normalise(frames: np.ndarray, *, patch: int = 8) -> np.ndarray:
    """Each non-overlapping patch x patch patch to zero mean and unit variance (float32).

    The variance is the population one (ddof = 0), so each patch's values have variance exactly 1;
    a flat patch (standard deviation below 1e-6 grey levels) becomes zeros. When H or W is not a
    multiple of ``patch`` the leftover bottom rows / right columns form smaller patches of their
    own (e.g. 80 x 66 with patch 8 has a last column of 8 x 2 patches), normalised the same way.
    """
    a = np.asarray(frames)
    single = a.ndim == 2
    if single:
        a = a[None]
    if a.ndim != 3:
        raise ValueError(f"frames must be (n, H, W), got shape {a.shape}")
    if patch < 1:
        raise ValueError(f"patch must be >= 1, got {patch}")
    n, h, w = a.shape
    out = np.empty((n, h, w), dtype=np.float32)
    x = a.astype(np.float64, copy=False)
    # Four regions at most: the full patches and the bottom, right and corner leftovers; each is
    # reshaped to (n, rows, ph, cols, pw) so every patch is normalised in one numpy call.
    hf, wf = (h // patch) * patch, (w // patch) * patch
    for r0, r1, ph in ((0, hf, patch), (hf, h, h - hf)):
        for c0, c1, pw in ((0, wf, patch), (wf, w, w - wf)):
            if r1 <= r0 or c1 <= c0:
                continue
            block = x[:, r0:r1, c0:c1].reshape(n, (r1 - r0) // ph, ph, (c1 - c0) // pw, pw)
            mean = block.mean(axis=(2, 4), keepdims=True)
            std = block.std(axis=(2, 4), keepdims=True)
            flat = std < 1e-6
            z = np.where(flat, 0.0, (block - mean) / np.where(flat, 1.0, std))
            out[:, r0:r1, c0:c1] = z.reshape(n, r1 - r0, c1 - c0)
    return out[0] if single else out


# Patch-normalised frames as grey levels for the memory's address: PATCH_GREY_SCALE grey levels per
# standard deviation around mid grey, so +-3.2 sd fit in a byte (a patch's values lie within
# +-sqrt(patch**2 - 1) sd, and beyond 3.2 sd are few). SeqSLAM's patch normalisation (Milford and
# Wyeth 2012) takes out the light's level and contrast patch by patch.
PATCH_GREY_SCALE = 40.0


def patch_normalised_grey(frames: np.ndarray, patch: int = 8) -> np.ndarray:
    """`patch_normalise`d frames back as uint8 grey: 128 + PATCH_GREY_SCALE x z, clipped to 0..255."""
    z = patch_normalise(frames, patch=patch)
    return np.clip(np.round(z * PATCH_GREY_SCALE + 128.0), 0, 255).astype(np.uint8)
