"""One shard of a sharded memory: a share of the hard locations, held as numpy arrays (in RAM or
memory-mapped files) and scanned with the same kernels as :class:`sdmtool.memory.sdm.SDM`.

A shard knows its locations by their global indices (ascending), answers the client's questions
about them and applies the client's writes; it never decides anything across shards. What it
returns is exact: integer distances or float64 distances computed row by row, integer partial
sums, and for float64 arithmetic mode the held rows themselves (float sums are not associative,
so the client sums them in the single-process order). See docs/cluster.md, "One memory on many
workers".

The shard keeps an :class:`SDM` of its own rows (built like ``SDM.load`` builds one: validated
parameters, no placement drawn) so that the scans and the counter/number updates are the very
code the single-process memory runs.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from sdmtool.errors import MemoryFileError
from sdmtool.memory import kernels, placement
from sdmtool.memory.sdm import SDM, address_key
from sdmtool.memory.store import load_arrays, save_arrays

ARRAYS = ("index", "addresses", "data", "writes")
FILL_ROWS = 4096  # uniform placement: rows drawn at a time
SHARD_KIND = "sdmtool.memory.Shard"


def trim_heap() -> None:
    """Hand freed heap back to the system (glibc's malloc_trim), so that a worker's next case
    finds the memory its previous one freed; nothing where there is no glibc."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def template(parameters: dict, address_selection: np.ndarray | None) -> SDM:
    """A validated SDM with these parameters and no locations (its arrays are set by the caller)."""
    memory = SDM.__new__(SDM)
    memory.__dict__.update(parameters, address_selection=address_selection, _exact_index=None)
    memory._validate()
    return memory


def uniform_block(memory: SDM, start: int, stop: int) -> np.ndarray | None:
    """Rows ``start:stop`` of the uniform addresses ``SDM(seed=...)`` draws, drawn here alone:
    bits and float64 numbers use one 64-bit draw per value, so the placement stream is advanced
    past the rows before. None where that does not hold (uint8 numbers: the client draws them)."""
    if memory.storage == "numbers" and memory.number_dtype_ != np.float64:
        return None
    stream = np.random.SeedSequence(memory.seed).spawn(3)[0]  # SDM's placement stream
    bits = np.random.PCG64(stream)
    if memory.storage == "numbers":
        bits.advance(start * memory.address_width_)
        return placement.uniform_numbers(np.random.Generator(bits), stop - start,
                                         memory.address_width_, memory.number_dtype_,
                                         memory.value_range_)
    bits.advance(start * memory._address_row_shape()[0])
    return placement.uniform_bit_words(np.random.Generator(bits), stop - start,
                                       memory.address_width_)


def _narrow(sums: np.ndarray, n_rows: int, storage: str) -> np.ndarray:
    """`sums` of `n_rows` rows in the narrowest exact integer type: bits count 0..n_rows,
    counters -127 n_rows..127 n_rows, uint8 numbers 0..255 n_rows."""
    high = n_rows * {"bits": 1, "counters": 127}.get(storage, 255)
    low = -high if storage == "counters" else 0
    for dtype in (np.uint8, np.int8, np.uint16, np.int16, np.int32):
        info = np.iinfo(dtype)
        if info.min <= low and high <= info.max:
            return sums.astype(dtype)
    return sums.astype(np.int64)


class Shard:
    """One shard's hard locations. ``folder``: keep the arrays as memory-mapped ``.npy`` files
    there (a memory larger than RAM on one machine); None: in RAM."""

    def __init__(self, parameters: dict, address_selection: np.ndarray | None,
                 folder: str | None = None) -> None:
        self.memory = template(parameters, address_selection)
        self.folder = None if folder is None else Path(folder)
        self._maps: dict[str, np.memmap] = {}
        self.n = 0
        empty = {"index": np.zeros(0, dtype=np.int64),
                 "addresses": np.zeros((0,) + self.memory._address_row_shape(),
                                       dtype=self.memory._address_dtype()),
                 "data": np.zeros((0,) + self.memory._data_row_shape(),
                                  dtype=self.memory._data_dtype()),
                 "writes": np.zeros(0, dtype=np.int64)}
        self._arrays: dict[str, np.ndarray] = {}
        for name, array in empty.items():
            self._put(name, array)
        self._bind()

    # ------------------------------------------------------------------- arrays and storage

    def _put(self, name: str, array: np.ndarray, filled: int | None = None) -> None:
        """Hold ``array`` (all its rows) as the named array: in RAM, or as a fresh memmap file;
        ``filled``: only the first rows hold anything (the rest are zeros, as a new file is)."""
        if self.folder is None:
            self._arrays[name] = array
            return
        self.folder.mkdir(parents=True, exist_ok=True)
        path = self.folder / f"{name}.npy"
        old = self._maps.pop(name, None)
        if old is not None:
            old.flush()
            del old
        spare = path.with_suffix(".new.npy")
        mapped = np.lib.format.open_memmap(spare, mode="w+", dtype=array.dtype,
                                           shape=array.shape)
        rows = array.shape[0] if filled is None else filled
        if array.size and rows:
            mapped[:rows] = array[:rows]  # a new file reads as zeros: the zero tail is not written
        mapped.flush()
        os.replace(spare, path)
        self._maps[name] = mapped
        self._arrays[name] = np.asarray(mapped)  # a plain view of the same bytes, for numba

    def _bind(self) -> None:
        m = self.memory
        m._addresses = self._arrays["addresses"]
        m._data = self._arrays["data"]
        m._writes = self._arrays["writes"]
        m.n_locations_ = self.n

    def _grow(self, rows: int) -> None:
        for name in ARRAYS:
            array = self._arrays[name]
            if array.shape[0] < rows:
                self._put(name, placement.grown(array, rows), filled=array.shape[0])
        self._bind()

    def flush(self) -> None:
        for mapped in self._maps.values():
            mapped.flush()

    def drop(self) -> int:
        """Free the arrays (a closed memory): their RAM goes back at once; files stay."""
        self.flush()
        self._maps, self._arrays = {}, {}
        self.memory._addresses = self.memory._data = self.memory._writes = None
        self.n = 0
        trim_heap()
        return 0

    # ------------------------------------------------------------------------- updates

    def append(self, index: np.ndarray, addresses: np.ndarray) -> int:
        """New empty locations with these global indices (above every held one) and addresses."""
        if index.size == 0:
            return self.n
        start, stop = self.n, self.n + index.size
        self._grow(stop)
        self._arrays["index"][start:stop] = index
        self._arrays["addresses"][start:stop] = addresses
        self.n = stop
        self._bind()
        return self.n

    def fill_uniform(self, start: int, stop: int) -> int:
        """Hold global rows ``start:stop`` of the uniform placement, drawn here a few thousand
        rows at a time into the arrays (the same values as one draw: one 64-bit draw per value),
        so no second copy of the shard's addresses is ever held."""
        self._grow(self.n + stop - start)
        for lo in range(start, stop, FILL_ROWS):
            hi = min(lo + FILL_ROWS, stop)
            self.append(np.arange(lo, hi, dtype=np.int64), uniform_block(self.memory, lo, hi))
        return self.n

    def _local(self, rows: np.ndarray) -> np.ndarray:
        local = np.searchsorted(self._arrays["index"][: self.n], rows)
        if np.any(local >= self.n) or np.any(self._arrays["index"][local] != rows):
            raise ValueError(f"shard holds no location {rows[~np.isin(rows, self.index_)]}")
        return local

    def reserve(self, rows: int) -> int:
        """Room for ``rows`` locations, so that appends never copy the arrays (untouched room
        costs no RAM: zeros and sparse files are mapped lazily)."""
        self._grow(rows)
        return self.n

    def store(self, stores: tuple[np.ndarray, np.ndarray, np.ndarray] | None) -> None:
        """Write items in order, as SDM._store does: ``stores`` is (items, their global rows one
        after another, how many rows each), three arrays so a batch travels as three buffers;
        bits and counters items arrive packed (np.packbits, little bit order). None: nothing."""
        if stores is None:
            return
        m = self.memory
        width = int(m.item_width)
        items, rows, sizes = stores
        every = self._local(rows.astype(np.int64))
        for item, local in zip(items, np.split(every, np.cumsum(sizes)[:-1]), strict=True):
            if m.storage == "bits":  # SDM._store: the packed item, and one more write
                m._data[local] = item
                m._writes[local] += 1
            elif m.storage == "counters":
                m._store(np.unpackbits(item, count=width, bitorder="little"), local)
            else:
                m._store(item, local)

    def address_keys(self) -> tuple[np.ndarray, list[bytes]]:
        """(global indices, digests of their addresses): for the client's exact-address index."""
        addresses = self._arrays["addresses"]
        return self.index_.copy(), [address_key(addresses[r]) for r in range(self.n)]

    def same_address(self, rows: np.ndarray, address: np.ndarray) -> np.ndarray:
        """Those of these global rows whose stored address equals ``address``."""
        if rows.size == 0:
            return rows.astype(np.int64)
        local = self._local(rows)
        same = np.all(self._arrays["addresses"][local] == address, axis=1)
        return rows[same].astype(np.int64)

    # -------------------------------------------------------------------------- questions

    @property
    def index_(self) -> np.ndarray:
        return self._arrays["index"][: self.n]

    def distances(self, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(global indices, (m, n) distances) of stored-form query addresses."""
        return self.index_.copy(), self.memory._scan(queries)

    def step(self, appends: tuple[np.ndarray, np.ndarray] | None,
             stores: tuple[np.ndarray, np.ndarray, np.ndarray] | None, queries: np.ndarray,
             learn_radius: float, copies: int) -> list[tuple]:
        """Apply the client's new locations and writes, then, for each query address: the global
        indices and distances of the locations within ``learn_radius``, and of the ``copies``
        nearest (ties: lower index), for the client's choice of where the next items go."""
        if appends is not None:
            self.append(*appends)
        self.store(stores)
        if queries.shape[0] == 0:
            return []
        d = self.memory._scan(queries)
        index = self.index_
        out = []
        for row in d:
            within = np.flatnonzero(row <= learn_radius)
            near = SDM._nearest(row, copies)
            out.append((index[within], row[within], index[near], row[near]))
        return out

    def nearest(self, queries: np.ndarray, k: int) -> tuple:
        """For reads with k: per query, the ``k`` nearest locations (global index, distance,
        holds data), and the nearest location that holds data (see :meth:`read`)."""
        d = self.memory._scan(queries)
        index, writes = self.index_, self._arrays["writes"][: self.n]
        tops = []
        for row in d:
            near = SDM._nearest(row, k)
            tops.append((index[near], row[near], writes[near] > 0))
        return tops, self._closest(d)

    def _closest(self, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per row of ``d``: the nearest location holding data (global index, -1 for none;
        distance; its stored row)."""
        m = d.shape[0]
        writes = self._arrays["writes"][: self.n]
        data = self._arrays["data"]
        idx = np.full(m, -1, dtype=np.int64)
        dist = np.zeros(m, dtype=d.dtype)
        rows = np.zeros((m,) + data.shape[1:], dtype=data.dtype)
        holding = np.flatnonzero(writes > 0)
        if holding.size == 0:
            return idx, dist, rows
        for j in range(m):
            local = holding[SDM._nearest(d[j, holding], 1)[0]]
            idx[j], dist[j], rows[j] = self.index_[local], d[j, local], data[local]
        return idx, dist, rows

    def read(self, queries: np.ndarray, radius: float) -> dict:
        """One block of reads: per query, the locations within ``radius`` that hold data (global
        index, distance), how many are within it at all, their partial sums, and the nearest
        location that holds data. See :meth:`sums` for what is summed."""
        d = self.memory._scan(queries)
        m = d.shape[0]
        writes = self._arrays["writes"][: self.n]
        if not writes.any():  # nothing here holds data: no rows, no nearest (-1)
            n_active = (d <= radius).sum(axis=1).astype(np.int64)
            reply = self.sums([np.empty(0, dtype=np.int64)] * m)
            reply.update(n_active=n_active, held_d=[d[j, :0] for j in range(m)],
                         closest=self._closest(d))
            return reply
        # The single-process activation kernel, one pass per query instead of numpy's several
        # (a sixth of a block's time on one thread): within the radius, nearest first, or the
        # nearest location holding data as the fallback, which is then this shard's closest.
        threads = m > 1 and kernels.use_threads(self._arrays["addresses"][: self.n].size * m)
        activate = kernels.activate_many_parallel if threads else kernels.activate_many
        held, starts, n_held, n_active, fallback = activate(
            d, np.full(m, radius, dtype=np.float64), self.n, writes)
        first = held[starts]
        local = [held[starts[j]: starts[j] + (0 if fallback[j] else n_held[j])] for j in range(m)]
        reply = self._sums_local(local)
        data = self._arrays["data"]
        reply.update(n_active=n_active, held_d=[d[j, rows] for j, rows in enumerate(local)],
                     closest=(self.index_[first], d[np.arange(m), first], data[first]))
        return reply

    def sums(self, rows_per_query: list[np.ndarray]) -> dict:
        """Partial read-outs of given global rows, per query: bits the count of ones per bit,
        counters the column sums, uint8 numbers the integer column sums, float64 numbers the
        rows themselves (in the order given)."""
        return self._sums_local([self._local(rows) if rows.size else rows.astype(np.int64)
                                 for rows in rows_per_query])

    def _sums_local(self, local: list[np.ndarray]) -> dict:
        """:meth:`sums` of rows given by their place in this shard."""
        m = self.memory
        data = self._arrays["data"]
        width = int(m.item_width)
        reply: dict = {"held": [self.index_[rows] for rows in local]}
        if m.storage == "numbers" and m.number_dtype_ == np.float64:
            reply["rows"] = [data[rows].astype(np.float64) for rows in local]
            return reply
        if m.storage == "bits":
            sums = np.zeros((len(local), 8 * data.shape[1]), dtype=np.int32)
            for j, rows in enumerate(local):
                if rows.size:
                    kernels.sum_packed_bit_rows(data, rows, sums[j])
        elif m.storage == "counters":
            sums = np.zeros((len(local), width), dtype=np.int32)
            for j, rows in enumerate(local):
                if rows.size:
                    kernels.sum_counter_rows(data, rows, sums[j])
        else:
            sums = np.stack([data[rows].sum(axis=0, dtype=np.int64) for rows in local]) if local \
                else np.zeros((0, width), dtype=np.int64)
        # What travels: nothing for a query this shard holds no activated data for, else the sums
        # in the narrowest integer type that holds them (bits: counts up to the rows summed).
        reply["sums"] = [None if rows.size == 0 else _narrow(row, rows.size, m.storage)
                         for row, rows in zip(sums, local, strict=True)]
        return reply

    def state(self) -> dict[str, np.ndarray]:
        """Copies of the held arrays (index, addresses, data, writes): for small memories."""
        return {name: self._arrays[name][: self.n].copy() for name in ARRAYS}

    # ------------------------------------------------------------------------ save / load

    def save(self, path: str) -> None:
        """This shard's rows in one file, in the format and with the checksum of
        sdmtool.memory.store."""
        self.flush()
        save_arrays(path, {"kind": SHARD_KIND, "n": self.n},
                    {name: self._arrays[name][: self.n] for name in ARRAYS})

    def load(self, path: str) -> int:
        """Replace this shard's rows by those :meth:`save` wrote to ``path``; a corrupt, foreign
        or mismatched file raises MemoryFileError and changes nothing."""
        header, arrays = load_arrays(path)
        if not isinstance(header, dict) or header.get("kind") != SHARD_KIND:
            raise MemoryFileError(f"memory shard file {path}: holds no sdmtool memory shard.")
        m = self.memory
        n = header.get("n")
        checks = {"index": ((n,), np.dtype(np.int64)),
                  "addresses": ((n,) + m._address_row_shape(), m._address_dtype()),
                  "data": ((n,) + m._data_row_shape(), m._data_dtype()),
                  "writes": ((n,), np.dtype(np.int64))}
        for name, (shape, dtype) in checks.items():
            array = arrays.get(name)
            if array is None or array.shape != shape or array.dtype != dtype:
                raise MemoryFileError(f"memory shard file {path}: array {name!r} is missing or "
                                      f"not {shape} {dtype}.")
        for name in ARRAYS:
            self._put(name, arrays[name])
        self.n = int(n)
        self._bind()
        return self.n
