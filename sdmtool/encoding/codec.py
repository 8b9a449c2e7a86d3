"""Codec: a layout plus an encoding -> item vectors for the memory, and back to field values.

The memory never sees field names: it gets (n, width) vectors and ``address_selection``, the
sorted positions of the item that form the address.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from sdmtool.encoding.codes import (
    ByteNumbers,
    FieldCode,
    FloatNumbers,
    Gray,
    NaturalBinary,
    Optimised,
    SumCode,
)
from sdmtool.encoding.layout import Field, Layout
from sdmtool.errors import EncodingError

ENCODINGS = ("nbc", "gray", "optimised", "sum-code", "arithmetic")

# Options each encoding accepts, with their defaults.
_OPTIONS: dict[str, dict[str, Any]] = {
    "nbc": {},
    "gray": {"floats": "error"},
    "optimised": {"floats": "error", "seed": 0},
    "sum-code": {"unsorted": False, "seed": 0},
    "arithmetic": {"number_dtype": None},
}


def field_code(field: Field, encoding: str, options: Mapping[str, Any]) -> FieldCode:
    """The code one field gets under ``encoding`` (options already completed with defaults)."""
    if encoding == "nbc":
        return NaturalBinary(field)
    if encoding in ("gray", "optimised"):
        if field.is_float:
            if options["floats"] == "nbc":
                return NaturalBinary(field)
            raise EncodingError(
                f"field {field.name!r} is {field.dtype}: the {encoding} code applies to integer "
                "fields only (an IEEE 754 float cannot be reordered, paper section IV-A); "
                "pass floats='nbc' to keep float fields in natural binary"
            )
        if encoding == "gray":
            return Gray(field)
        return Optimised(field, seed=options["seed"])
    if encoding == "sum-code":
        if field.resolution is None:  # like the paper's overhead bytes
            return NaturalBinary(field)
        return SumCode(field, unsorted=options["unsorted"], seed=options["seed"])
    if encoding == "arithmetic":
        if options["number_dtype"] == np.float64:
            return FloatNumbers(field)
        return ByteNumbers(field)
    raise EncodingError(f"encoding must be one of {', '.join(ENCODINGS)}, got {encoding!r}")


def _complete_options(layout: Layout, encoding: str, options: Mapping[str, Any]) -> dict[str, Any]:
    if encoding not in ENCODINGS:
        raise EncodingError(f"encoding must be one of {', '.join(ENCODINGS)}, got {encoding!r}")
    allowed = _OPTIONS[encoding]
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        expected = ", ".join(allowed) or "none"
        raise EncodingError(
            f"encoding {encoding!r} got unknown option(s) {', '.join(unknown)}; expected: {expected}"
        )
    done = {**allowed, **options}
    if "floats" in done and done["floats"] not in ("error", "nbc"):
        raise EncodingError(f"option floats must be 'error' or 'nbc', got {done['floats']!r}")
    if encoding == "arithmetic":
        done["number_dtype"] = _number_dtype(layout, done["number_dtype"])
    return done


def _number_dtype(layout: Layout, requested: Any) -> np.dtype:
    """Arithmetic vectors are float64 ("arrays of doubles") when any field is a float, else
    uint8 ("arrays of bytes", multi-byte integers split into their bytes)."""
    has_float = any(f.is_float for f in layout.fields)
    if requested is None:
        return np.dtype(np.float64) if has_float else np.dtype(np.uint8)
    try:
        dt = np.dtype(requested)
    except TypeError:
        dt = None
    if dt not in (np.dtype(np.uint8), np.dtype(np.float64)):
        raise EncodingError(f"option number_dtype must be uint8 or float64, got {requested!r}")
    if dt == np.uint8 and has_float:
        floats = ", ".join(f.name for f in layout.fields if f.is_float)
        raise EncodingError(f"number_dtype uint8 cannot hold float field(s) {floats}")
    return dt


# The widest item a codec makes: 2**26 elements (64 MiB per encoded item), 800 times the paper's
# widest (82,024 bits); wider ones could not be stored in any memory anyway.
MAX_ITEM_WIDTH = 2**26


class Codec:
    """Item vectors of one layout under one encoding (see docs/ARCHITECTURE.md)."""

    def __init__(self, layout: Layout, encoding: str, *,
                 image_transform: Callable[[np.ndarray], np.ndarray] | None = None, **options: Any) -> None:
        self.layout = layout
        self.encoding = encoding
        # What the navigation image goes through before it is encoded (the recipe's
        # `layout.patch_normalise`); decoding gives the transformed image back. None: as stored.
        self.image_transform = image_transform
        self.options = _complete_options(layout, encoding, options)
        self.codes: dict[str, FieldCode] = {
            f.name: field_code(f, encoding, self.options) for f in layout.fields
        }
        self.slices: dict[str, slice] = {}
        start = 0
        for f in layout.fields:
            self.slices[f.name] = slice(start, start + self.codes[f.name].width)
            start += self.codes[f.name].width
        if start > MAX_ITEM_WIDTH:  # refused before any array of that size is made
            raise EncodingError(
                f"items of layout {layout.name!r} would be {start:,} {'numbers' if encoding == 'arithmetic' else 'bits'} "
                f"wide under {encoding}; at most {MAX_ITEM_WIDTH:,} fit (lower the image size or the field shapes)"
            )
        self.width: int = start
        self.storage_kind: str = "numbers" if encoding == "arithmetic" else "bits"
        self.number_dtype = self.options["number_dtype"].type if encoding == "arithmetic" else None
        address = [
            np.arange(self.slices[n].start, self.slices[n].stop) for n in layout.address_fields
        ]
        self.address_selection: np.ndarray = np.concatenate(address).astype(np.int64)

    def __repr__(self) -> str:
        return (
            f"Codec({self.layout.name!r}, {self.encoding!r}, width={self.width}, "
            f"address={len(self.address_selection)}, storage_kind={self.storage_kind!r})"
        )

    @property
    def vector_dtype(self) -> np.dtype:
        return np.dtype(self.number_dtype) if self.number_dtype is not None else np.dtype(np.uint8)

    def field_widths(self) -> dict[str, int]:
        return {name: s.stop - s.start for name, s in self.slices.items()}

    def encode(self, records: Mapping[str, Any]) -> np.ndarray:
        """(n, width) item vectors from field name -> array with a leading item axis."""
        if not isinstance(records, Mapping):
            raise EncodingError(
                f"records must map field names to arrays, got {type(records).__name__}"
            )
        missing = [n for n in self.layout.names if n not in records]
        if missing:
            raise EncodingError(
                f"records lack field(s) {', '.join(missing)} of layout {self.layout.name!r}"
            )
        if self.image_transform is not None and "image" in records:
            records = {**records, "image": self.image_transform(np.asarray(records["image"]))}
        values = {f.name: checked_values(f, records[f.name]) for f in self.layout.fields}
        counts = {len(v) for v in values.values()}
        if len(counts) != 1:
            sizes = ", ".join(f"{k}: {len(v)}" for k, v in values.items())
            raise EncodingError(
                f"records must have the same number of items per field, got {sizes}"
            )
        n = counts.pop()
        out = np.empty((n, self.width), dtype=self.vector_dtype)
        for f in self.layout.fields:
            out[:, self.slices[f.name]] = self.codes[f.name].encode(values[f.name])
        return out

    def decode(self, vectors: np.ndarray) -> dict[str, np.ndarray]:
        """Field values from (n, width) vectors, or one (width,) vector (then n = 1)."""
        v = np.asarray(vectors)
        if v.ndim == 1:
            v = v[None, :]
        if v.ndim != 2 or v.shape[1] != self.width:
            raise EncodingError(
                f"vectors for layout {self.layout.name!r} under {self.encoding} must have shape "
                f"(n, {self.width}), got {np.shape(vectors)}"
            )
        return {name: code.decode(v[:, self.slices[name]]) for name, code in self.codes.items()}


def make_codec(layout: Layout, encoding: str, *,
               image_transform: Callable[[np.ndarray], np.ndarray] | None = None, **options: Any) -> Codec:
    """The codec of ``layout`` under ``encoding`` (one of ENCODINGS).

    Options: gray/optimised ``floats`` ('error' or 'nbc'); optimised ``seed`` (of the 8-bit
    table search); sum-code ``unsorted`` (bool) and ``seed``; arithmetic ``number_dtype``
    (None for the automatic rule, 'uint8' or 'float64'). ``image_transform``: a step the image
    field goes through before it is encoded (as `Codec.image_transform`).
    """
    return Codec(layout, encoding, image_transform=image_transform, **options)


def checked_values(field: Field, raw: Any) -> np.ndarray:
    """The field's values as an array of its dtype, shape (n, *field.shape), range-checked."""
    arr = np.asarray(raw)
    if arr.dtype.kind == "S" and field.dtype == "char":  # b"F" style characters
        if arr.dtype.itemsize != 1:
            raise EncodingError(f"field {field.name!r} is one character per item, got {arr.dtype}")
        arr = arr.view(np.uint8)
    if arr.shape[1:] != field.shape or arr.ndim != len(field.shape) + 1:
        expected = "(n, " + ", ".join(map(str, field.shape)) + ")" if field.shape else "(n,)"
        raise EncodingError(
            f"field {field.name!r} must have shape {expected} with a leading item axis, "
            f"got {arr.shape}"
        )
    if arr.dtype.kind not in "biuf":
        raise EncodingError(f"field {field.name!r} must hold numbers, got dtype {arr.dtype}")
    if arr.dtype == field.numpy_dtype and field.has_full_range:
        return arr
    if arr.size:
        if arr.dtype.kind == "f":
            if not np.all(np.isfinite(arr)) and not field.is_float:
                raise EncodingError(f"field {field.name!r} holds NaN or infinite values")
            if np.isnan(arr).any():
                raise EncodingError(f"field {field.name!r} holds NaN values")
            if not field.is_float and np.any(arr != np.floor(arr)):
                raise EncodingError(f"field {field.name!r} is {field.dtype} but holds fractions")
        lo, hi = arr.min(), arr.max()
        if (lo < field.low or hi > field.high) and not field.saturates:
            raise EncodingError(
                f"field {field.name!r} must lie in [{field.low}, {field.high}], "
                f"got values in [{lo}, {hi}]"
            )
    return arr.astype(field.numpy_dtype, copy=False)
