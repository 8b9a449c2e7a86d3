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
from dataclasses import asdict, dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class Preprocessing:
    """Parameters of the frame pipeline; recorded verbatim in the manifest."""

    width: int = 80
    height: int = 64
    equalise: bool = True

    def describe(self) -> dict:
        return {
            **asdict(self),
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
    small = resize_frames(grey, params.width, params.height)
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
