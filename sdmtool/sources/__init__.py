"""Recordings in, numpy out: the only package that imports rosbags, mcap and cv2 decoding."""

from sdmtool.sources.read import (
    Message,
    Recording,
    ServicesOnly,
    TopicSummary,
    open_recording,
    source_sha256,
)

__all__ = ["Message", "Recording", "ServicesOnly", "TopicSummary", "open_recording", "source_sha256"]
