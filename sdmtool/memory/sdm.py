"""The Sparse Distributed Memory: hard locations, storage kinds, activation, placement.

See docs/memory.md for the model and every documented choice (counter bounds, tie rule, the
learning radius and the spread of reallocated copies, reading when nothing is activated).
"""

from __future__ import annotations

import os
import zlib
from dataclasses import dataclass

import numpy as np

from sdmtool.errors import MemoryFileError, SdmtoolError, UsageError
from sdmtool.memory import activation, kernels, placement
from sdmtool.memory.activation_kernels import masked_scan
from sdmtool.memory.store import load_arrays, save_arrays

STORAGE_KINDS = ("bits", "counters", "numbers")
PLACEMENTS = ("uniform", "reallocation")
NUMBER_DTYPES = {"uint8": np.dtype(np.uint8), "float64": np.dtype(np.float64)}
# Batches scanned at once in read_many / write_many: enough to reuse each address row many
# times, small enough that the (batch, N) distance block stays modest.
SCAN_BATCH = 64
# Default spread of reallocated copies: this share of the largest possible address distance
# (bits: of the address bits; numbers: of the summed value ranges). Small against the address,
# and independent of both radii.
DEFAULT_SPREAD_SHARE = 0.01


class MemoryParameterError(UsageError, ValueError):
    """A memory parameter or an item/cue that does not fit the memory."""


class EmptyMemoryError(SdmtoolError):
    """A read from a memory that holds no data yet."""


@dataclass(frozen=True)
class Recall:
    """What one read returns.

    data: the read-out item (item width): bits/counters 0/1 uint8, numbers in the number dtype
        (mean of the locations, rounded to nearest for uint8).
    closest: the item held by the nearest location that holds data.
    indices, distances: the locations the read-out came from (activated and holding data),
        nearest first (ties: lower index first).
    n_activated: how many locations were within the radius (or the k nearest), empty or not.
    fallback: True when no activated location held data, so ``data`` is the nearest location
        that holds data (k = 1) and ``indices`` holds just that location.
    """

    data: np.ndarray
    closest: np.ndarray
    indices: np.ndarray
    distances: np.ndarray
    closest_index: int
    closest_distance: float
    n_activated: int
    fallback: bool


def _fail(message: str) -> None:
    raise MemoryParameterError(message)


def address_key(address: np.ndarray) -> int:
    """A short digest of a stored address (CRC-32: the same in every process), for exact-match
    indices; a match is always confirmed on the address itself."""
    return zlib.crc32(np.ascontiguousarray(address).data)


class SDM:
    """A Sparse Distributed Memory (scikit-learn style: keyword-only parameters, learned state
    with a trailing underscore).

    Parameters
    ----------
    storage: "bits" (one bit per bit, writes overwrite), "counters" (Kanerva's saturating
        up/down counters) or "numbers" (arithmetic mode).
    item_width: length of items and cues (bits, or numbers in arithmetic mode).
    address_selection: sorted indices into the item that form the address (None: all of it).
    radius: access (reading) radius; activated locations are those at distance <= radius.
    learn_radius: at write time, an existing location within this distance of the datum's
        address counts as holding it and is written; fewer than ``copies`` such locations: with
        reallocation the missing ones are allocated, with uniform placement the nearest
        locations make up the number. 0: each datum gets ``copies`` locations of its own. None:
        the access radius (Kanerva's and Ratitch and Precup's one radius for both).
    copies: each datum lands in at least this many distinct hard locations.
    placement: "uniform" (n_locations random hard locations) or "reallocation" (Ratitch and
        Precup's Randomised Reallocation; n_locations is then a cap, None for none).
    n_locations: number of hard locations (uniform) or the most there may be (reallocation).
    seed: seeds every random choice (placement, tie rule, reallocation).
    alpha: arithmetic-mode learning rate, h <- h + alpha (x - h), in [0, 1].
    number_dtype: "uint8" or "float64" for numbers storage.
    counter_bounds: (low, high) saturation bounds of the counters, within [-128, 127].
    spread: the distance, in the memory's own metric, of each reallocated location from the
        address of the datum that caused it: bits: exactly that many address bits flipped (a
        whole number); numbers: that sum of absolute differences, spread over the components at
        random. Never clamped by either radius. Default: 1 % of the largest possible address
        distance (``DEFAULT_SPREAD_SHARE``).
    value_range: (low, high) of numeric address components: uniform placement draws from it,
        reallocation keeps new locations inside it and the default spread is taken from it
        (uint8 default (0, 255); float64 needs it for uniform placement or a default spread).
    k: when set, reads activate the k nearest locations instead of those within the radius.
    activation: the design that says which locations a cue fires (``sdmtool.memory.activation``):
        "hamming" (Kanerva: full addresses, Hamming distance), "selected-coordinates" (Jaeckel:
        k selected coordinates with values; distance = mismatched coordinates) or "hyperplane"
        (Jaeckel: k coordinates that must be 1; distance = those the cue has at 0) or
        "karlsson" (random masks of k coordinates, each with all 2^k value patterns as
        locations; Jaeckel's distance; uniform placement only). Every radius, the learning
        radius and the spread are then in that design's distance.
    activation_k: the selected coordinates per location (default 10 for selected coordinates
        and Karlsson's masks, 3 for the hyperplane, Jaeckel's examples).
    """

    def __init__(self, *, storage: str, item_width: int,
                 address_selection: np.ndarray | list[int] | None = None, radius: float,
                 learn_radius: float | None = None, copies: int = 1, placement: str = "uniform", n_locations: int | None = None,
                 seed: int = 0, alpha: float = 1.0, number_dtype: str | type | None = None,
                 counter_bounds: tuple[int, int] = (-127, 127), spread: float | None = None,
                 value_range: tuple[float, float] | None = None, k: int | None = None,
                 activation: str = "hamming", activation_k: int | None = None) -> None:
        self.storage = storage
        self.item_width = item_width
        self.address_selection = address_selection
        self.radius = radius
        self.learn_radius = learn_radius
        self.copies = copies
        self.placement = placement
        self.n_locations = n_locations
        self.seed = seed
        self.alpha = alpha
        self.number_dtype = number_dtype
        self.counter_bounds = counter_bounds
        self.spread = spread
        self.value_range = value_range
        self.k = k
        self.activation = activation
        self.activation_k = activation_k
        self._validate()
        self._allocate_state()

    # ----------------------------------------------------------------------------- set-up

    def _validate(self) -> None:
        if self.storage not in STORAGE_KINDS:
            _fail(f"memory storage must be one of {STORAGE_KINDS}, got {self.storage!r}.")
        if self.placement not in PLACEMENTS:
            _fail(f"memory placement must be one of {PLACEMENTS}, got {self.placement!r}.")
        if not isinstance(self.item_width, int | np.integer) or self.item_width < 1:
            _fail(f"memory item_width must be a positive integer, got {self.item_width!r}.")
        width = int(self.item_width)
        if self.address_selection is None:
            selection = np.arange(width, dtype=np.int64)
        else:
            selection = np.asarray(self.address_selection, dtype=np.int64).ravel()
            if (selection.size == 0 or np.any(np.diff(selection) <= 0) or selection[0] < 0
                    or selection[-1] >= width):
                _fail(f"memory address_selection must be sorted, distinct indices in "
                      f"[0, {width}), got {selection.size} indices.")
        self.address_selection_ = selection
        self.address_width_ = int(selection.size)
        if not np.isfinite(self.radius) or self.radius < 0:
            _fail(f"memory radius must be a number >= 0, got {self.radius!r}.")
        if self.learn_radius is not None and not (np.isfinite(self.learn_radius)
                                                  and self.learn_radius >= 0):
            _fail(f"memory learn_radius must be a number >= 0 or None, got {self.learn_radius!r}.")
        if not isinstance(self.copies, int | np.integer) or self.copies < 1:
            _fail(f"memory copies must be an integer >= 1, got {self.copies!r}.")
        if self.placement == "uniform" and (self.n_locations is None or self.n_locations < 1):
            _fail(f"memory n_locations must be >= 1 for uniform placement, got "
                  f"{self.n_locations!r}.")
        if self.n_locations is not None and self.n_locations < 0:
            _fail(f"memory n_locations must be >= 0 or None, got {self.n_locations!r}.")
        if not 0.0 <= self.alpha <= 1.0:
            _fail(f"memory alpha must be in [0, 1], got {self.alpha!r}.")
        low, high = self.counter_bounds
        if not -128 <= low < 0 < high <= 127:
            _fail(f"memory counter_bounds must satisfy -128 <= low < 0 < high <= 127, got "
                  f"{self.counter_bounds!r}.")
        if self.k is not None and self.k < 1:
            _fail(f"memory k must be >= 1 or None, got {self.k!r}.")
        if self.storage == "numbers":
            name = np.dtype(self.number_dtype or "float64").name
            if name not in NUMBER_DTYPES:
                _fail(f"memory number_dtype must be uint8 or float64, got {self.number_dtype!r}.")
            self.number_dtype_ = NUMBER_DTYPES[name]
            value_range = self.value_range
            if value_range is None and self.number_dtype_ == np.uint8:
                value_range = (0, 255)
            if value_range is None and self.placement == "uniform":
                _fail("memory value_range (low, high) is needed for uniform placement of "
                      "float64 numbers.")
            self.value_range_ = None if value_range is None else tuple(value_range)
        else:
            if self.number_dtype is not None:
                _fail(f"memory number_dtype applies to numbers storage only, got "
                      f"{self.number_dtype!r} with {self.storage!r}.")
            self.number_dtype_ = None
            self.value_range_ = None
        problem = activation.design_problem(self.activation, self.activation_k, self.storage,
                                            self.address_width_, self.placement, self.n_locations)
        if problem:
            _fail(problem)
        self.activation_k_ = activation.resolved_k(self.activation, self.activation_k)
        if self.spread is not None:
            if not np.isfinite(self.spread) or self.spread < 0:
                _fail(f"memory spread must be a number >= 0, got {self.spread!r}.")
            if self.storage != "numbers" and self.spread != int(self.spread):
                _fail(f"memory spread counts flipped address bits: expected a whole number, got "
                      f"{self.spread!r}.")
            if self.activation_k_ is not None and self.spread > self.activation_k_:
                _fail(f"memory spread counts mismatched selected coordinates with activation "
                      f"{self.activation!r}: expected at most activation_k = {self.activation_k_}, "
                      f"got {self.spread!r}.")
            if self.storage != "numbers" and self.spread > self.address_width_:
                _fail(f"memory spread must be at most the {self.address_width_} address bits, "
                      f"got {self.spread!r}.")
        elif (self.placement == "reallocation" and self.storage == "numbers"
              and self.value_range_ is None):
            _fail("memory spread (or value_range, to derive it) is needed for reallocation of "
                  "float64 numbers.")

    @property
    def learn_radius_(self) -> float:
        """The learning radius in use: the given one, or the access radius when None."""
        return self.radius if self.learn_radius is None else self.learn_radius

    @property
    def spread_(self) -> float:
        """The distance of reallocated copies from their datum's address: the given one, or 1 % of
        the largest possible address distance (bits: of the address bits, rounded; numbers: of
        the address components' summed value ranges, whole units for uint8)."""
        if self.spread is not None:
            return self.spread
        if self.storage == "numbers":
            low, high = self.value_range_
            share = DEFAULT_SPREAD_SHARE * self.address_width_ * (high - low)
            return float(round(share)) if self.number_dtype_ == np.uint8 else share
        if self.activation_k_ is not None:  # Jaeckel's designs: new copies fire for their datum
            return 0.0
        return float(round(DEFAULT_SPREAD_SHARE * self.address_width_))

    def _allocate_state(self) -> None:
        streams = np.random.SeedSequence(self.seed).spawn(3)
        placement_rng = np.random.default_rng(streams[0])
        self.tie_bits_ = np.random.default_rng(streams[1]).integers(
            0, 2, size=int(self.item_width), dtype=np.uint8)
        self._rng = np.random.default_rng(streams[2])  # reallocation draws
        n = self.n_locations if self.placement == "uniform" else 0
        if self.placement == "uniform" and self.storage == "numbers":
            addresses = placement.uniform_numbers(placement_rng, n, self.address_width_,
                                                  self.number_dtype_, self.value_range_)
        elif self.placement == "uniform" and self.activation_k_ is not None:
            addresses, self._masks = activation.uniform_masks(
                placement_rng, self.activation, n, self.address_width_, self.activation_k_)
        elif self.placement == "uniform":
            addresses = placement.uniform_bit_words(placement_rng, n, self.address_width_)
        else:
            addresses = np.zeros((0,) + self._address_row_shape(), dtype=self._address_dtype())
        if self.activation_k_ is not None and self.placement != "uniform":
            self._masks = np.zeros_like(addresses)
        self._addresses = addresses
        self._data = np.zeros((n,) + self._data_row_shape(), dtype=self._data_dtype())
        self._writes = np.zeros(n, dtype=np.int64)
        self.n_locations_ = n
        self._exact_index: dict[int, list[int]] | None = None  # see _same_address

    def _address_row_shape(self) -> tuple[int]:
        if self.storage == "numbers":
            return (self.address_width_,)
        return ((self.address_width_ + 63) // 64,)

    def _address_dtype(self) -> np.dtype:
        return self.number_dtype_ if self.storage == "numbers" else np.dtype(np.uint64)

    def _data_row_shape(self) -> tuple[int]:
        if self.storage == "bits":
            return ((int(self.item_width) + 7) // 8,)
        return (int(self.item_width),)

    def _data_dtype(self) -> np.dtype:
        return {"bits": np.dtype(np.uint8), "counters": np.dtype(np.int8)}.get(
            self.storage, self.number_dtype_)

    # ----------------------------------------------------------------------- learned state

    @property
    def packed_addresses_(self) -> np.ndarray:
        """Hard-location addresses as stored: uint64 words for bits, numbers otherwise."""
        return self._addresses[: self.n_locations_]

    @property
    def addresses_(self) -> np.ndarray:
        """Hard-location addresses, unpacked: (n_locations_, address width) 0/1 uint8 or numbers."""
        stored = self.packed_addresses_
        if self.storage == "numbers":
            return stored.copy()
        as_bytes = stored.view(np.uint8).reshape(stored.shape[0], -1)
        return np.unpackbits(as_bytes, axis=1, count=self.address_width_, bitorder="little")

    @property
    def masks_(self) -> np.ndarray | None:
        """Jaeckel's designs: each location's selected coordinates, unpacked (n_locations_,
        address width) 0/1 (its values are ``addresses_`` there); None for Hamming."""
        if self.activation_k_ is None:
            return None
        stored = self._masks[: self.n_locations_]
        as_bytes = stored.view(np.uint8).reshape(stored.shape[0], -1)
        return np.unpackbits(as_bytes, axis=1, count=self.address_width_, bitorder="little")

    @property
    def contents_(self) -> np.ndarray:
        """What each location holds, item-wide: bits 0/1, counters int8, numbers."""
        stored = self._data[: self.n_locations_]
        if self.storage == "bits":
            return np.unpackbits(stored, axis=1, count=int(self.item_width), bitorder="little")
        return stored.copy()

    @property
    def writes_(self) -> np.ndarray:
        """How many writes each location has received."""
        return self._writes[: self.n_locations_].copy()

    # ------------------------------------------------------------------------ conversions

    def _as_vectors(self, values, name: str) -> np.ndarray:
        """Items or cues as a (n, item_width) array of the memory's element type."""
        array = np.asarray(values)
        if array.ndim not in (1, 2) or array.shape[-1] != self.item_width:
            _fail(f"memory {name} must be item-width vectors of {self.item_width} values, got "
                  f"shape {array.shape}.")
        array = array.reshape(-1, int(self.item_width))
        if self.storage == "numbers":
            if self.number_dtype_ == np.uint8 and array.dtype != np.uint8:
                if array.size and (np.nanmin(array) < 0 or np.nanmax(array) > 255
                                   or np.any(array != np.round(array))):
                    _fail(f"memory {name} must be whole numbers in [0, 255] for uint8 storage.")
            return array.astype(self.number_dtype_, copy=False)
        if array.dtype != np.uint8:
            if array.size and not np.all((array == 0) | (array == 1)):
                _fail(f"memory {name} must hold only 0 and 1 for {self.storage} storage.")
            return array.astype(np.uint8)
        if array.size and array.max() > 1:
            _fail(f"memory {name} must hold only 0 and 1 for {self.storage} storage.")
        return array

    def _addresses_of(self, vectors: np.ndarray) -> np.ndarray:
        """The address part of (n, item_width) vectors, in stored form (packed for bits)."""
        if self.address_width_ == self.item_width:
            selected = vectors  # the whole item addresses: no copy
        else:
            selected = vectors[:, self.address_selection_]
        if self.storage == "numbers":
            return np.ascontiguousarray(selected)
        return self._pack_words(selected)

    def _pack_words(self, bits: np.ndarray) -> np.ndarray:
        packed = np.packbits(bits, axis=1, bitorder="little")
        words = self._address_row_shape()[0]
        padded = np.zeros((bits.shape[0], words * 8), dtype=np.uint8)
        padded[:, : packed.shape[1]] = packed
        return padded.view(np.uint64)

    # -------------------------------------------------------------------------- distances

    def _scan(self, queries: np.ndarray) -> np.ndarray:
        """(n_queries, n_locations_) distances from stored-form query addresses."""
        stored = self.packed_addresses_
        n, m = stored.shape[0], queries.shape[0]
        if self.storage == "numbers":
            dtype = np.float64 if self.number_dtype_ == np.float64 else np.int64
            out = np.empty((m, n), dtype=dtype)
            if self.number_dtype_ != np.float64 and m > 1:  # uint8: tiles of rows, every query
                kernels.l1_scan_many(stored, queries, out)
                return out
            threads = kernels.use_threads(stored.size // 8)
            if self.number_dtype_ == np.float64:
                scan = kernels.l1_scan_float_parallel if threads else kernels.l1_scan_float
            else:
                scan = kernels.l1_scan_uint8_parallel if threads else kernels.l1_scan_uint8
            for j in range(m):
                scan(stored, queries[j], out[j])
            return out
        if self.activation_k_ is not None:  # Jaeckel's designs: selected coordinates only
            return masked_scan(stored, self._masks[:n], queries)
        out = np.empty((m, n), dtype=np.int64)
        if n == 0:
            return out
        threads = kernels.use_threads(stored.size * m)
        if m == 1:
            scan = kernels.hamming_scan_parallel if threads else kernels.hamming_scan
            scan(stored, queries[0], out[0])
        else:
            scan = kernels.hamming_scan_many_parallel if threads else kernels.hamming_scan_many
            scan(stored, queries, out)
        return out

    def distances(self, cue) -> np.ndarray:
        """Distance from the cue's address to every hard location (address part only)."""
        vectors = self._as_vectors(cue, "cue")
        if vectors.shape[0] != 1:
            _fail("memory distances() takes one cue; use distances_many() for several.")
        return self._scan(self._addresses_of(vectors))[0]

    def distances_many(self, cues) -> np.ndarray:
        """(n_cues, n_locations_) distances, one row per cue, scanned in blocked batches."""
        vectors = self._as_vectors(cues, "cues")
        # Filled block by block: a list of blocks then one concatenate held the matrix twice
        # (8 GB at its peak for 10,000 frames over 50,000 locations).
        out = np.empty((vectors.shape[0], self.n_locations_), dtype=self._scan_dtype())
        for s in range(0, vectors.shape[0], SCAN_BATCH):
            out[s: s + SCAN_BATCH] = self._scan(self._addresses_of(vectors[s: s + SCAN_BATCH]))
        return out

    def _scan_dtype(self) -> np.dtype:
        return np.dtype(np.float64 if self.number_dtype_ == np.float64 else np.int64)

    # ------------------------------------------------------------------------- activation

    @staticmethod
    def _within(d: np.ndarray, radius: float) -> np.ndarray:
        idx = np.flatnonzero(d <= radius)
        return idx[np.argsort(d[idx], kind="stable")]

    @staticmethod
    def _nearest(d: np.ndarray, k: int) -> np.ndarray:
        if d.size == 0:
            return np.empty(0, dtype=np.int64)
        k = min(k, d.size)
        kth = np.partition(d, k - 1)[k - 1]
        idx = np.flatnonzero(d <= kth)
        return idx[np.argsort(d[idx], kind="stable")][:k]

    def activate(self, cue, radius: float | None = None,
                 k: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Indices and distances of the locations within ``radius`` (default: the memory's),
        or of the ``k`` nearest; nearest first, ties by lower index."""
        if radius is not None and k is not None:
            _fail("memory activate() takes a radius or k, not both.")
        d = self.distances(cue)
        idx = self._nearest(d, k) if k is not None else self._within(
            d, self.radius if radius is None else radius)
        return idx, d[idx]

    # ----------------------------------------------------------------------------- writing

    def write(self, item, cue=None) -> np.ndarray:
        """Store ``item`` at the locations activated by ``cue``'s address (default: the item's).
        Returns the indices of the locations written."""
        items = self._as_vectors(item, "item")
        if items.shape[0] != 1:
            _fail("memory write() takes one item; use write_many() for several.")
        cues = items if cue is None else self._as_vectors(cue, "cue")
        address = self._addresses_of(cues)
        d = None if self._appends() else self._scan(address)[0]
        return self._write_one(items[0], address[0], cues[0], d)

    def write_many(self, items, cues=None) -> None:
        """Write items one after another (the same as calling write for each, in order)."""
        items = self._as_vectors(items, "items")
        cues = items if cues is None else self._as_vectors(cues, "cues")
        if cues.shape[0] != items.shape[0]:
            _fail(f"memory write_many() needs one cue per item, got {cues.shape[0]} cues for "
                  f"{items.shape[0]} items.")
        for s in range(0, items.shape[0], SCAN_BATCH):
            block = slice(s, s + SCAN_BATCH)
            address = self._addresses_of(cues[block])
            if self.placement == "uniform":
                # Addresses never move, so one batched scan serves the whole block.
                d = self._scan(address)
                for j, row in enumerate(range(s, min(s + SCAN_BATCH, items.shape[0]))):
                    self._write_one(items[row], address[j], cues[row], d[j])
            else:
                for j, row in enumerate(range(s, min(s + SCAN_BATCH, items.shape[0]))):
                    if self._appends():  # no scan: the exact-address index answers
                        self._write_one(items[row], address[j], cues[row], None)
                        continue
                    d = self._scan(address[j: j + 1])[0]
                    self._write_one(items[row], address[j], cues[row], d)

    def _appends(self) -> bool:
        """Whether the next write needs no scan: with reallocation and learning radius 0 the
        locations "within" it are those at distance 0, which for Hamming bit addresses are those
        with the very same address words (found in an index of them), and the missing copies are
        allocated; only when the cap may stop an allocation are the nearest (a scan) needed."""
        return (self.placement == "reallocation" and self.learn_radius_ == 0
                and self.storage != "numbers" and self.activation_k_ is None
                and (self.n_locations is None or self.n_locations - self.n_locations_ >= self.copies))

    def _same_address(self, address: np.ndarray) -> np.ndarray:
        """Ascending indices of the locations whose stored address equals ``address`` (stored
        form): those at distance 0, as a scan would find them."""
        index = self._exact_index
        if index is None:  # built once, then kept up to date by _allocate
            index = self._exact_index = {}
            for row in range(self.n_locations_):
                index.setdefault(address_key(self._addresses[row]), []).append(row)
        rows = [r for r in index.get(address_key(address), ())
                if np.array_equal(self._addresses[r], address)]
        return np.array(rows, dtype=np.int64)

    def reserve(self, n: int) -> None:
        """Room for ``n`` locations up front (reallocation), so that growing never copies the
        arrays (untouched room costs no RAM: numpy's zeros are mapped lazily)."""
        self._addresses = placement.grown(self._addresses, n)
        self._data = placement.grown(self._data, n)
        self._writes = placement.grown(self._writes, n)
        if self.activation_k_ is not None:
            self._masks = placement.grown(self._masks, n)

    def _write_one(self, item: np.ndarray, address: np.ndarray, cue: np.ndarray,
                   d: np.ndarray | None) -> np.ndarray:
        # d None: see _appends (the same rows a scan gives; the nearest are then never needed)
        rows = self._same_address(address) if d is None else self._within(d, self.learn_radius_)
        new = np.empty(0, dtype=np.int64)
        if rows.size < self.copies and self.placement == "reallocation":
            new = self._allocate(cue, self.copies - rows.size, address)
        if rows.size + new.size < self.copies:
            # Too few in reach (uniform placement, or the reallocation cap was hit): the nearest
            # existing locations (those within the radius come first) make up the number.
            rows = self._nearest(d, self.copies - new.size)
        rows = np.concatenate([rows, new])
        self._store(item, rows)
        return rows

    def _allocate(self, cue: np.ndarray, count: int, address: np.ndarray | None = None) -> np.ndarray:
        """Add up to ``count`` locations in the neighbourhood of ``cue``'s address (``address``:
        the same, in stored form, when the caller has it)."""
        if self.n_locations is not None:
            count = min(count, self.n_locations - self.n_locations_)
        if count <= 0:
            return np.empty(0, dtype=np.int64)
        packed = address is not None and self.storage != "numbers" and self.activation_k_ is None
        centre = None if packed else cue[self.address_selection_]
        if self.storage == "numbers":
            new = placement.numbers_neighbours(self._rng, centre, count, self.spread_,
                                               self.number_dtype_, self.value_range_)
        elif self.activation_k_ is not None:
            new, masks = activation.neighbour_masks(self._rng, self.activation, centre, count,
                                                    self.activation_k_, int(self.spread_))
            self._masks = placement.grown(self._masks, self.n_locations_ + count)
            self._masks[self.n_locations_: self.n_locations_ + count] = masks
        elif packed:  # the same draws and bits as bits_neighbours, on the packed address
            new = placement.bits_neighbour_words(self._rng, address, self.address_width_, count,
                                                 int(self.spread_))
        else:
            new = self._pack_words(placement.bits_neighbours(self._rng, centre, count,
                                                             int(self.spread_)))
        start = self.n_locations_
        stop = start + count
        self._addresses = placement.grown(self._addresses, stop)
        self._data = placement.grown(self._data, stop)
        self._writes = placement.grown(self._writes, stop)
        self._addresses[start:stop] = new
        self.n_locations_ = stop
        index = self._exact_index
        if index is not None:
            for row in range(start, stop):
                index.setdefault(address_key(self._addresses[row]), []).append(row)
        return np.arange(start, stop, dtype=np.int64)

    def _store(self, item: np.ndarray, rows: np.ndarray) -> None:
        if self.storage == "bits":
            self._data[rows] = np.packbits(item, bitorder="little")
        elif self.storage == "counters":
            signs = (item.astype(np.int8) * 2 - 1).astype(np.int8)
            low, high = self.counter_bounds
            kernels.write_counters(self._data, rows.astype(np.int64), signs, low, high)
        else:
            fresh = rows[self._writes[rows] == 0]
            seen = rows[self._writes[rows] > 0]
            # A location's first write takes the item as it is; later ones blend with alpha.
            self._data[fresh] = item
            if seen.size:
                old = self._data[seen].astype(np.float64)
                new = old + self.alpha * (item.astype(np.float64) - old)
                self._data[seen] = self._to_number_dtype(new)
        self._writes[rows] += 1

    def _to_number_dtype(self, values: np.ndarray) -> np.ndarray:
        if self.number_dtype_ == np.uint8:
            return np.clip(np.rint(values), 0, 255).astype(np.uint8)
        return values

    # ----------------------------------------------------------------------------- reading

    def read(self, cue) -> Recall:
        """Read at the cue's address (see :class:`Recall`)."""
        vectors = self._as_vectors(cue, "cue")
        if vectors.shape[0] != 1:
            _fail("memory read() takes one cue; use read_many() for several.")
        return self._recall(self._scan(self._addresses_of(vectors)))[0]

    def read_many(self, cues, *, read_out: bool = True, distances: np.ndarray | None = None) -> list[Recall]:
        """One Recall per cue; the distances are scanned in blocked batches.

        read_out=False skips the read-out of the activated locations (each Recall's ``data`` is
        then its ``closest``), for a caller that uses only the closest location: that read-out
        sums every activated row, N x N row sums for a replay whose radius reaches most of it.
        distances: the cues' rows of :meth:`distances_many`, when the caller has them already
        (the same numbers): then they are not scanned again."""
        vectors = self._as_vectors(cues, "cues")
        if distances is not None and distances.shape != (vectors.shape[0], self.n_locations_):
            _fail(f"memory read_many() distances must be (cues, locations) = {(vectors.shape[0], self.n_locations_)}, "
                  f"got {distances.shape}.")
        recalls = []
        for s in range(0, vectors.shape[0], SCAN_BATCH):
            d = (self._scan(self._addresses_of(vectors[s: s + SCAN_BATCH])) if distances is None
                 else np.ascontiguousarray(distances[s: s + SCAN_BATCH]))
            recalls.extend(self._recall(d, read_out))
        return recalls

    def _recall(self, d: np.ndarray, read_out: bool = True) -> list[Recall]:
        """One Recall per row of the (m, n_locations_) distance block ``d``: activation and
        read-out for the whole block in a few kernel calls (kernels.activate_many ...)."""
        n = self.n_locations_
        writes = self._writes[:n]
        if not writes.any():
            raise EmptyMemoryError("memory holds no data yet: write before reading.")
        m = d.shape[0]
        if self.k is None:
            radii = np.full(m, self.radius, dtype=np.float64)
            limit = n
        else:  # the k nearest: those within the k-th smallest distance, the first k of them
            limit = min(self.k, n)
            radii = np.array([np.partition(row, limit - 1)[limit - 1] for row in d],
                             dtype=np.float64)
        # Threads where the scan of this block took them.
        threads = m > 1 and kernels.use_threads(self._addresses[:n].size * m)
        activate = kernels.activate_many_parallel if threads else kernels.activate_many
        held, starts, n_held, n_active, fallback = activate(d, radii, limit, writes)
        # Without the read-out, each query reads its first (nearest) held row alone: its closest.
        data, closest = self._read_outs(held, starts, n_held if read_out else np.minimum(n_held, 1), threads)
        recalls = []
        for j in range(m):
            rows = held[starts[j]: starts[j] + n_held[j]]
            first = int(rows[0])
            recalls.append(Recall(data=data[j], closest=closest[j], indices=rows,
                                  distances=d[j, rows], closest_index=first,
                                  closest_distance=d[j, first].item(),
                                  n_activated=int(n_active[j]), fallback=bool(fallback[j])))
        return recalls

    def _read_outs(self, held: np.ndarray, starts: np.ndarray, n_held: np.ndarray,
                   threads: bool) -> tuple[np.ndarray, np.ndarray]:
        """(m, item_width) read-outs of each query's held rows and of its first (nearest) one."""
        m = starts.shape[0]
        if self.storage == "numbers":
            data = np.empty((m, int(self.item_width)), dtype=self.number_dtype_)
            closest = np.empty_like(data)
            for j in range(m):
                rows = held[starts[j]: starts[j] + n_held[j]]
                data[j] = self._mean_of(rows)
                closest[j] = self._mean_of(rows[:1])
            return data, closest
        data = np.empty((m, int(self.item_width)), dtype=np.uint8)
        closest = np.empty_like(data)
        if self.storage == "bits":
            read_outs = kernels.bits_read_outs_parallel if threads else kernels.bits_read_outs
        else:
            read_outs = (kernels.counters_read_outs_parallel if threads
                         else kernels.counters_read_outs)
        read_outs(self._data, held, starts, n_held, self.tie_bits_, data, closest)
        return data, closest

    def _mean_of(self, rows: np.ndarray) -> np.ndarray:
        """Arithmetic-mode read-out: the mean of the rows (numpy's sum order, so float64 reads
        keep their last bits), rounded to nearest for uint8."""
        return self._to_number_dtype(self._data[rows].astype(np.float64).mean(axis=0))

    # ------------------------------------------------------------------------ save / load

    def _parameters(self) -> dict:
        return {"storage": self.storage, "item_width": int(self.item_width),
                "radius": float(self.radius),
                "learn_radius": None if self.learn_radius is None else float(self.learn_radius),
                "copies": int(self.copies),
                "placement": self.placement,
                "n_locations": None if self.n_locations is None else int(self.n_locations),
                "seed": int(self.seed), "alpha": float(self.alpha),
                "number_dtype": None if self.number_dtype_ is None else self.number_dtype_.name,
                "counter_bounds": [int(b) for b in self.counter_bounds],
                "spread": None if self.spread is None else float(self.spread),
                "value_range": None if self.value_range is None else list(self.value_range),
                "k": None if self.k is None else int(self.k),
                "activation": self.activation,
                "activation_k": None if self.activation_k is None else int(self.activation_k)}

    def save(self, path: str | os.PathLike) -> None:
        """Write the whole memory to one file (see sdmtool.memory.store for the format)."""
        n = self.n_locations_
        header = {"kind": "sdmtool.memory.SDM", "parameters": self._parameters(),
                  "n_locations_": n, "rng_state": self._rng.bit_generator.state}
        arrays = {"address_selection": self.address_selection_,
                  "addresses": self._addresses[:n], "data": self._data[:n],
                  "writes": self._writes[:n], "tie_bits": self.tie_bits_}
        if self.activation_k_ is not None:
            arrays["masks"] = self._masks[:n]
        save_arrays(path, header, arrays)

    @classmethod
    def load(cls, path: str | os.PathLike) -> SDM:
        """Read a memory written by :meth:`save`; a corrupt or foreign file raises
        MemoryFileError and nothing is returned half-built."""
        header, arrays = load_arrays(path)
        if not isinstance(header, dict) or header.get("kind") != "sdmtool.memory.SDM":
            raise MemoryFileError(f"memory file {path}: holds no sdmtool SDM.")
        try:
            params = dict(header["parameters"])
            params.setdefault("activation", "hamming")  # files from before the SDM family
            params.setdefault("activation_k", None)
            for key in ("radius", "learn_radius"):
                value = params[key]
                if value is not None and value == int(value) and params["storage"] != "numbers":
                    params[key] = int(value)
            memory = cls.__new__(cls)
            memory.__dict__.update(params, address_selection=arrays["address_selection"])
            memory._validate()
            n = int(header["n_locations_"])
            checks = {"addresses": ((n,) + memory._address_row_shape(), memory._address_dtype()),
                      "data": ((n,) + memory._data_row_shape(), memory._data_dtype()),
                      "writes": ((n,), np.dtype(np.int64)),
                      "tie_bits": ((int(memory.item_width),), np.dtype(np.uint8))}
            if memory.activation_k_ is not None:
                checks["masks"] = checks["addresses"]
            for name, (shape, dtype) in checks.items():
                if arrays[name].shape != shape or arrays[name].dtype != dtype:
                    raise MemoryFileError(f"memory file {path}: array {name!r} has shape "
                                          f"{arrays[name].shape} {arrays[name].dtype}, expected "
                                          f"{shape} {dtype}.")
            rng = np.random.default_rng()
            rng.bit_generator.state = header["rng_state"]
        except (KeyError, TypeError, ValueError) as exc:
            raise MemoryFileError(f"memory file {path}: inconsistent contents ({exc}).") from exc
        memory._addresses = arrays["addresses"]
        memory._data = arrays["data"]
        memory._writes = arrays["writes"]
        memory.tie_bits_ = arrays["tie_bits"]
        if memory.activation_k_ is not None:
            memory._masks = arrays["masks"]
        memory._rng = rng
        memory.n_locations_ = n
        memory._exact_index = None  # built from the loaded addresses on the first append
        return memory

    def __repr__(self) -> str:
        return (f"SDM(storage={self.storage!r}, item_width={self.item_width}, "
                f"address_width={self.address_width_}, radius={self.radius}, "
                f"learn_radius={self.learn_radius}, copies={self.copies}, placement={self.placement!r}, "
                f"n_locations_={self.n_locations_})")
