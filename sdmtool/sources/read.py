"""Open any recording (.bag, .mcap, .db3, rosbag2 folder) through rosbags' AnyReader.

One decode path for every format. Every failure of the underlying readers is turned into a
`RecordingError` that names the file (and topic) and says what was expected.
"""

from __future__ import annotations

import hashlib
import mmap
import os
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

from rosbags.highlevel import AnyReader
from rosbags.interfaces import MessageDefinitionFormat
from rosbags.typesys import Stores, get_typestore

from sdmtool.errors import RecordingError, UsageError
from sdmtool.sources.peek import message_detail

TYPESTORE_NAMES = tuple(s.value for s in Stores if s is not Stores.EMPTY)
DEFAULT_TYPESTORE = {"ros1": "ros1_noetic", "ros2": "ros2_humble"}
EXPECTED = "expected a .bag, .mcap or .db3 file or a rosbag2 folder with metadata.yaml"


@dataclass(frozen=True)
class TopicSummary:
    """What one topic holds: type, message count and the span of its log times (ns)."""

    name: str
    msgtype: str
    count: int
    start_ns: int
    end_ns: int

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9

    @property
    def rate_hz(self) -> float:
        """Mean message rate; 0 when there are fewer than two messages or no time span."""
        span = self.end_ns - self.start_ns
        return (self.count - 1) * 1e9 / span if self.count > 1 and span > 0 else 0.0


class Message(NamedTuple):
    """One decoded message with its log time and, where it has a header, its header stamp (ns).
    A named tuple: one is made per message, and a tuple is several times cheaper than a frozen dataclass."""

    topic: str
    msgtype: str
    index: int  # position within its topic, in log-time order
    log_time_ns: int
    stamp_ns: int | None
    msg: object


def recording_kind(path: Path) -> str:
    """'ros1' or 'ros2' for a path that looks like a recording; RecordingError otherwise."""
    if not path.exists():
        raise RecordingError(f"{path}: no such file or folder; {EXPECTED}")
    if path.is_dir():
        if not (path / "metadata.yaml").is_file():
            raise RecordingError(f"{path}: folder is not a bag (no metadata.yaml); {EXPECTED}")
        return "ros2"
    if path.stat().st_size == 0:
        raise RecordingError(f"{path}: file is empty (0 bytes); {EXPECTED}")
    kinds = {".bag": "ros1", ".mcap": "ros2", ".db3": "ros2"}
    if path.suffix not in kinds:
        raise RecordingError(f"{path}: unknown storage format {path.suffix or '(no suffix)'!r}; {EXPECTED}")
    return kinds[path.suffix]


def resolve_typestore(name: str | None, kind: str):
    """The typestore used when a recording carries no type definitions."""
    name = name or DEFAULT_TYPESTORE[kind]
    if name not in TYPESTORE_NAMES:
        raise UsageError(f"--typestore {name!r} is unknown; expected one of {', '.join(TYPESTORE_NAMES)}")
    return name, get_typestore(Stores(name))


def _hash_file(digest, file: Path) -> None:
    # one update over a read-only map: no copy into Python bytes, and hashlib drops the GIL for it,
    # so a hash running in a thread overlaps the decoding (see ingest)
    with file.open("rb") as f:
        if os.fstat(f.fileno()).st_size == 0:
            return  # an empty file cannot be mapped and adds nothing
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as view:
            digest.update(view)


def source_sha256(path: Path) -> str:
    """sha256 of a recording file, or of a rosbag2 folder's files (relative names and contents)."""
    digest = hashlib.sha256()
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    for file in files:
        if path.is_dir():
            digest.update(file.relative_to(path).as_posix().encode() + b"\0")
        _hash_file(digest, file)
    return digest.hexdigest()


def _stamp_ns(msg: object) -> int | None:
    header = getattr(msg, "header", None)
    if header is None:
        return None
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


class Recording:
    """An open recording. Use as a context manager: `with Recording(path) as rec: ...`."""

    def __init__(self, path: Path | str, *, typestore: str | None = None) -> None:
        self.path = Path(path)
        self.kind = recording_kind(self.path)
        self.typestore_name, self._default_typestore = resolve_typestore(typestore, self.kind)
        self._reader: AnyReader | None = None
        self.has_type_definitions = True

    def _failure(self, what: str, topic: str | None, err: Exception) -> RecordingError:
        """One RecordingError naming the file (and topic) for any reader failure."""
        where = f"{self.path}" + (f", topic {topic}" if topic else "")
        detail = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        if what.startswith("decode") and not self.has_type_definitions:
            hint = (
                f"the recording carries no type definitions and was decoded with typestore "
                f"{self.typestore_name!r}; choose the one it was recorded with: --typestore NAME "
                f"({', '.join(TYPESTORE_NAMES)})"
            )
        else:
            hint = f"{EXPECTED}, complete and uncorrupted"
        return RecordingError(f"{where}: cannot {what} ({detail}); {hint}")

    @contextmanager
    def _boundary(self, what: str, topic: str | None = None):
        """Turn any reader failure into one RecordingError naming the file (and topic)."""
        try:
            yield
        except (RecordingError, UsageError):
            raise
        except Exception as err:  # the readers raise many types on corrupt input; all mean the same here
            raise self._failure(what, topic, err) from None

    def __enter__(self) -> Recording:
        try:
            with self._boundary("open the recording"):
                reader = AnyReader([self.path], default_typestore=self._default_typestore)
                reader.open()
        except RecordingError as err:
            # rosbags cannot parse the service definitions rosbag2 stores for service channels
            channels = channel_list(self.path) if self.kind == "ros2" else []
            services = [c for c in channels if c.is_service_event]
            if services and len(services) == len(channels):
                raise ServicesOnly(self.path, services) from None
            if services:
                raise RecordingError(f"{err} (its service channel(s) {', '.join(s.topic for s in services)} carry definitions rosbags cannot read)") from None
            raise
        self.has_type_definitions = any(
            c.msgdef.format != MessageDefinitionFormat.NONE for c in reader.connections
        )
        for conn in reader.connections:
            fmt = getattr(conn.ext, "serialization_format", "cdr")
            if self.kind == "ros2" and fmt != "cdr":
                # __exit__ does not run when __enter__ raises: close the reader here
                with self._boundary("close the recording"):
                    reader.close()
                raise RecordingError(
                    f"{self.path}, topic {conn.topic}: unknown serialisation format {fmt!r}; expected 'cdr'"
                )
        self._reader = reader
        return self

    def __exit__(self, *exc) -> None:
        if self._reader is not None:
            reader, self._reader = self._reader, None
            with self._boundary("close the recording"):
                reader.close()

    @property
    def reader(self) -> AnyReader:
        if self._reader is None:
            raise RuntimeError("Recording is not open; use it as a context manager")
        return self._reader

    def topic_types(self) -> dict[str, str]:
        """Topic name -> message type, without reading any message."""
        return {c.topic: c.msgtype for c in self.reader.connections}

    def find_topic(self, name: str) -> str:
        """The topic as the recording spells it, accepting a name with or without the leading slash."""
        types = self.topic_types()
        for topic in types:
            if topic.lstrip("/") == name.lstrip("/"):
                return topic
        listing = ", ".join(f"{t} ({m})" for t, m in sorted(types.items())) or "none"
        raise RecordingError(f"{self.path}: topic {name!r} is missing; topics there: {listing}")

    def first_message_details(self, topics: Iterable[str]) -> dict[str, str]:
        """Topic -> what its first message says (image size and encoding, joint names; see
        `peek.message_detail`); only the first message of each topic is read, none is decoded."""
        wanted, details = set(topics), {}
        for conn in self.reader.connections:
            if conn.topic in wanted and conn.topic not in details:
                with self._boundary("read the messages", conn.topic):
                    first = next(iter(self.reader.messages([conn])), None)
                if first is not None:
                    details[conn.topic] = message_detail(first[2], conn.msgtype, self.kind)
        return details

    def summaries(self) -> list[TopicSummary]:
        """Every topic with type, count, first and last log time by a full pass (reads the records, decodes none)."""
        spans: dict[str, list[int]] = {}
        with self._boundary("read the messages"):
            for conn, t, _raw in self.reader.messages():
                span = spans.setdefault(conn.topic, [t, t, 0])
                span[0], span[1], span[2] = min(span[0], t), max(span[1], t), span[2] + 1
        types = self.topic_types()
        return [
            TopicSummary(name, types[name], spans.get(name, [0, 0, 0])[2], *spans.get(name, [0, 0, 0])[:2])
            for name in sorted(types)
        ]

    def message_count(self, topics: Iterable[str]) -> int:
        """How many messages the given topics hold, from the container's index (no pass over them)."""
        wanted = set(topics)
        return int(sum(c.msgcount for c in self.reader.connections if c.topic in wanted))

    def messages(self, topics: Iterable[str]) -> Iterator[Message]:
        """Decoded messages of the given topics (names as in the recording), in log-time order."""
        wanted = set(topics)
        connections = [c for c in self.reader.connections if c.topic in wanted]
        if not connections:
            return  # rosbags reads every topic for an empty filter
        known = self.reader.typestore.fielddefs
        for conn in connections:
            if conn.msgtype not in known:
                hint = (
                    f"the recording carries no type definitions and typestore {self.typestore_name!r} "
                    f"lacks it; choose one with --typestore NAME ({', '.join(TYPESTORE_NAMES)})"
                    if not self.has_type_definitions
                    else "its type definition is missing from the recording"
                )
                raise RecordingError(f"{self.path}, topic {conn.topic}: cannot decode {conn.msgtype}: {hint}")
        counters = dict.fromkeys(wanted, 0)
        raw_iter = self.reader.messages(connections)
        deserialize = self.reader.deserialize
        while True:
            # plain try blocks (free in 3.11) instead of two context managers per message
            try:
                item = next(raw_iter, None)
            except Exception as err:  # as in _boundary: every reader failure means the same here
                raise self._failure("read the messages", None, err) from None
            if item is None:
                return
            conn, log_time, raw = item
            try:
                # a memoryview lets the deserialiser slice without copying; arrays become views of `raw`
                msg = deserialize(memoryview(raw), conn.msgtype)
            except Exception as err:
                raise self._failure(f"decode a {conn.msgtype} message", conn.topic, err) from None
            index = counters[conn.topic]
            counters[conn.topic] = index + 1
            yield Message(conn.topic, conn.msgtype, index, int(log_time), _stamp_ns(msg), msg)



class Channel(NamedTuple):
    """A channel as the container lists it; rosbag2 records a service as `<service>/_service_event`."""

    topic: str
    msgtype: str
    count: int

    @property
    def is_service_event(self) -> bool:
        return self.topic.endswith(SERVICE_EVENT_SUFFIX) or ("/srv/" in self.msgtype and self.msgtype.endswith("_Event"))

    @property
    def service(self) -> str:
        return self.topic.removesuffix(SERVICE_EVENT_SUFFIX)

    @property
    def service_type(self) -> str:
        return self.msgtype.removesuffix("_Event")


SERVICE_EVENT_SUFFIX = "/_service_event"


class ServicesOnly(RecordingError):
    """A recording whose every channel records a service: there is no topic to read."""

    def __init__(self, path: Path, services: list[Channel]) -> None:
        self.path, self.services = path, services
        names = ", ".join(f"{s.service} ({s.service_type})" for s in services)
        super().__init__(f"{path}: holds services only, no topics ({len(services)} service(s): {names}); expected a recording with topics")


def channel_list(path: Path) -> list[Channel]:
    """(topic, type, count) of every channel of a ROS 2 recording, read without parsing any type definition."""
    from rosbags.rosbag2 import Reader as Reader2

    try:
        with Reader2(path) as bag:
            return [Channel(c.topic, c.msgtype, c.msgcount) for c in bag.connections]
    except Exception:  # noqa: BLE001 - unreadable here too: the caller keeps its own error
        return []


def open_recording(path: Path | str, *, typestore: str | None = None) -> Recording:
    """A `Recording` for `path` (checked now; opened by `with`)."""
    return Recording(path, typestore=typestore)
