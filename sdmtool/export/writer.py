"""Write messages into one MCAP file that Foxglove opens as it is: chunked (zstd) with message
indexes and a summary, each channel's schema embedded (a protobuf FileDescriptorSet or a JSON
schema), messages in log-time order, the case's provenance as metadata records; atomically.

The same messages give the same bytes: no wall clock, channels in the order topics first appear.
"""

from __future__ import annotations

import io
from collections.abc import Iterable
from pathlib import Path

from google.protobuf.descriptor import FileDescriptor
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from sdmtool.atomic import atomic_write_bytes
from sdmtool.export.messages import JsonMessage, Out


def descriptor_set(message_class: type) -> bytes:
    """The FileDescriptorSet of a protobuf message type: its .proto file and every file it
    imports, dependencies first (what an MCAP reader needs to decode it without our code)."""
    files = FileDescriptorSet()
    seen: set[str] = set()

    def add(file: FileDescriptor) -> None:
        if file.name in seen:
            return
        seen.add(file.name)
        for dependency in file.dependencies:
            add(dependency)
        file.CopyToProto(files.file.add())

    add(message_class.DESCRIPTOR.file)
    return files.SerializeToString()


def encode_mcap(messages: Iterable[Out], metadata: dict[str, dict[str, str]]) -> bytes:
    """The MCAP file's bytes. One channel per topic; a topic keeps one message type."""
    outs = list(messages)
    buffer = io.BytesIO()
    writer = Writer(buffer, compression=CompressionType.ZSTD)
    writer.start(profile="", library="sdmtool export")
    schemas: dict[tuple[str, str, bytes], int] = {}  # (name, encoding, data) -> schema id
    channels: dict[str, tuple[int, str]] = {}  # topic -> (channel id, type name)
    for out in outs:  # channels first, in the order topics first appear
        type_name = _type_name(out.message)
        if out.topic in channels:
            if channels[out.topic][1] != type_name:
                raise ValueError(f"topic {out.topic} carries {channels[out.topic][1]}, not {type_name}")
            continue
        schema = _schema(out.message)
        if schema not in schemas:
            schemas[schema] = writer.register_schema(*schema)
        encoding = MessageEncoding.JSON if isinstance(out.message, JsonMessage) else MessageEncoding.Protobuf
        channels[out.topic] = (writer.register_channel(out.topic, encoding, schemas[schema]), type_name)
    order = sorted(range(len(outs)), key=lambda k: (outs[k].log_time_ns, channels[outs[k].topic][0], k))
    sequence: dict[str, int] = {}
    for k in order:
        out = outs[k]
        sequence[out.topic] = sequence.get(out.topic, -1) + 1
        data = out.message.encode() if isinstance(out.message, JsonMessage) else out.message.SerializeToString()
        writer.add_message(channels[out.topic][0], log_time=out.log_time_ns, data=data,
                           publish_time=out.publish_time_ns, sequence=sequence[out.topic])
    for name, record in metadata.items():
        writer.add_metadata(name, record)
    writer.finish()
    return buffer.getvalue()


def write_mcap(path: Path, messages: Iterable[Out], metadata: dict[str, dict[str, str]]) -> None:
    """Write the file atomically: `path` appears whole or not at all."""
    atomic_write_bytes(path, encode_mcap(messages, metadata))


def _type_name(message: object) -> str:
    if isinstance(message, JsonMessage):
        return message.kind.name
    return type(message).DESCRIPTOR.full_name


def _schema(message: object) -> tuple[str, str, bytes]:
    """(name, encoding, data) of the message's schema record."""
    if isinstance(message, JsonMessage):
        return message.kind.name, SchemaEncoding.JSONSchema, message.kind.schema()
    return type(message).DESCRIPTOR.full_name, SchemaEncoding.Protobuf, descriptor_set(type(message))
