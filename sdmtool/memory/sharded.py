"""A memory whose hard locations are split over shards: in this process, in memory-mapped files,
or as Dask actors on the workers of a ``dask.distributed`` client; the same answers as one
:class:`sdmtool.memory.sdm.SDM` with the same parameters, bit for bit.

Placement (deterministic): uniform placement draws exactly the addresses ``SDM(seed=...)``
draws, global row ``g`` on shard ``g * shards // n_locations`` (contiguous blocks, each shard
drawing its own block: see :func:`sdmtool.memory.shard.uniform_block`); reallocation draws new
locations on the client, with the SDM's reallocation stream, and puts global row ``g`` on shard
``g % shards``.

Writes: each shard reports, per datum, its locations within the learning radius and its
``copies`` nearest; the client decides as ``SDM._write_one`` does (ties: lower global index),
allocates where reallocation needs it, and sends each shard its writes in datum order (with the
next block's questions, so a block costs one round trip per shard).

Reads: a block of queries goes to every shard, which returns its activated locations that hold
data, its activated count, its partial sums (integers, so their total does not depend on the
split; float64 arithmetic mode: the rows, summed on the client in the single-process order) and
its nearest location holding data; the client reduces. Reads with ``k`` take two rounds (the k
nearest, then the sums of those that hold data).

A shard whose worker is lost makes the call raise :class:`ShardLostError`; nothing is answered
from the shards that are left.
"""

from __future__ import annotations

import contextlib
import inspect
import os
import threading
import weakref
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from sdmtool.errors import MemoryFileError, SdmtoolError
from sdmtool.memory import kernels, placement
from sdmtool.memory.sdm import (
    SCAN_BATCH,
    SDM,
    EmptyMemoryError,
    MemoryParameterError,
    Recall,
    address_key,
)
from sdmtool.memory.shard import Shard, template, trim_heap, uniform_block
from sdmtool.memory.store import load_arrays, save_arrays

KIND = "sdmtool.memory.ShardedSDM"
CLIENT_FILE = "memory.sdm"
SEND_EVERY = 2048  # appends: queued writes sent to the shards after this many items


class ShardLostError(SdmtoolError):
    """A shard (its Dask worker) did not answer: the memory cannot give a complete answer."""


def shard_client() -> Any:
    """The Dask client of the worker this runs on (a case run under --scheduler), else None."""
    try:
        from distributed import get_client, get_worker, secede
        from distributed.worker import thread_state
    except ImportError:
        return None
    try:
        get_worker()
    except ValueError:  # not inside a Dask worker
        return None
    # The case leaves the worker's thread pool (as distributed.worker_client does): the shards'
    # actors are made by tasks, which would otherwise wait for the very slot the case holds.
    if getattr(thread_state, "sdmtool_seceded", None) != thread_state.key:
        secede()
        thread_state.sdmtool_seceded = thread_state.key
    return get_client()


# Memories with shards on a cluster, by the thread that made them: a case run on a worker lets
# its shards go when it ends (shards_released), rather than when its objects are collected.
_LIVE: dict[int, weakref.WeakSet] = {}


@contextlib.contextmanager
def shards_released() -> Iterator[None]:
    """Close every cluster-sharded memory this thread makes inside the block when it ends (their
    shards free their arrays at once, so the next case finds the workers' memory free). A shard
    already lost by then is not an error here: what the block computed stands or fell already."""
    tid = threading.get_ident()
    outer = _LIVE.pop(tid, None)
    _LIVE[tid] = weakref.WeakSet()
    try:
        yield
    finally:
        made = list(_LIVE.pop(tid, ()))
        if outer is not None:
            _LIVE[tid] = outer
        for memory in made:
            with contextlib.suppress(ShardLostError):
                memory.close()
        if made:
            import gc

            gc.collect()  # the case's own arrays, in reference cycles or not, before the heap is trimmed
            trim_heap()


def shard_file(folder: str | os.PathLike, s: int) -> Path:
    return Path(folder) / f"shard-{s}.sdm"


class _Settled:
    """A call already over, shaped like a Dask ActorFuture: an in-process shard's value, or the
    error of a call that could not be sent, which result() raises."""

    def __init__(self, value: Any = None, error: Exception | None = None) -> None:
        self._value = value
        self._error = error

    def result(self) -> Any:
        if self._error is not None:
            raise self._error
        return self._value


class _LocalHandle:
    """An in-process shard: calls run at once."""

    def __init__(self, shard: Shard) -> None:
        self.shard = shard
        self.where = "this process"

    def call(self, name: str, *args: Any) -> _Settled:
        return _Settled(getattr(self.shard, name)(*args))

    def send(self, name: str, *args: Any) -> None:
        self.call(name, *args)


class _ActorHandle:
    """A shard living as a Dask actor on one worker. A call sent without waiting (`send`) is
    waited for before the next call goes out, so the shard applies them in order; if it failed,
    the next call fails with its error."""

    def __init__(self, actor: Any, where: str) -> None:
        self.actor = actor
        self.where = where
        self._sent: Any = None

    def call(self, name: str, *args: Any) -> Any:
        if self._sent is not None:
            sent, self._sent = self._sent, None
            try:
                sent.result()
            except Exception as exc:  # noqa: BLE001 - reported by the caller's gather
                return _Settled(error=exc)
        try:
            return getattr(self.actor, name)(*args)
        except Exception as exc:  # an actor known lost refuses the call at once
            return _Settled(error=exc)

    def send(self, name: str, *args: Any) -> None:
        self._sent = self.call(name, *args)


class ShardedSDM:
    """The SDM interface over ``shards`` shards (see the module docstring).

    Parameters: those of :class:`SDM` (``activation`` "hamming" only), and
    shards: how many shards the hard locations are split into.
    client: a ``dask.distributed.Client``: shard ``s`` lives as an actor on worker
        ``s % n_workers`` (in the scheduler's sorted order); None: in this process.
    folder: keep each shard's arrays as memory-mapped files under ``folder/shard-<s>/`` (on the
        workers' file system with a client); None: in RAM.
    """

    def __init__(self, *, shards: int = 2, client: Any = None,
                 folder: str | os.PathLike | None = None, **parameters: Any) -> None:
        if not isinstance(shards, int | np.integer) or shards < 1:
            raise MemoryParameterError(f"memory shards must be an integer >= 1, got {shards!r}.")
        self.shards = int(shards)
        self.client = client
        self.folder = None if folder is None else Path(folder)
        selection = parameters.pop("address_selection", None)
        self._parameters = {**_defaults(), **parameters}
        self._memory = template(self._parameters, selection)
        if self._memory.activation != "hamming":
            raise MemoryParameterError(f"a sharded memory supports activation 'hamming' only, got "
                                       f"{self._memory.activation!r}.")
        self._start_shards()
        streams = np.random.SeedSequence(self._memory.seed).spawn(3)
        self.tie_bits_ = np.random.default_rng(streams[1]).integers(
            0, 2, size=int(self._memory.item_width), dtype=np.uint8)
        self._rng = np.random.default_rng(streams[2])
        self._pending_appends: dict[int, list] = {}
        self._pending_stores: dict[int, list] = {}
        self._queued = 0
        self._exact_index: dict[int, list[int]] | None = None  # see _same_address
        self._owner_room: np.ndarray | None = None  # see _allocate
        self._place_uniform(streams[0])

    # ----------------------------------------------------------------------------- set-up

    def _start_shards(self) -> None:
        selection = self._memory.address_selection_
        folders = [None if self.folder is None else str(self.folder / f"shard-{s}")
                   for s in range(self.shards)]
        if self.client is None:
            self._handles = [_LocalHandle(Shard(self._parameters, selection, f)) for f in folders]
            return
        workers = sorted(self.client.scheduler_info()["workers"])
        if not workers:
            raise ShardLostError("the Dask cluster has no workers to hold the memory's shards.")
        handles = []
        for s, shard_folder in enumerate(folders):
            where = workers[s % len(workers)]
            future = self.client.submit(Shard, self._parameters, selection, shard_folder,
                                        actor=True, workers=[where], allow_other_workers=False,
                                        pure=False)
            handles.append((future, where))
        self._handles = [_ActorHandle(f.result(), where) for f, where in handles]
        self._futures = [f for f, _ in handles]  # the actors live while their futures do
        _LIVE.setdefault(threading.get_ident(), weakref.WeakSet()).add(self)

    def _place_uniform(self, placement_stream: np.random.SeedSequence) -> None:
        m = self._memory
        if m.placement != "uniform":
            self._owner = np.zeros(0, dtype=np.int32)
            self.n_locations_ = 0
            return
        n = int(m.n_locations)
        bounds = [s * n // self.shards for s in range(self.shards + 1)]
        self._owner = np.repeat(np.arange(self.shards, dtype=np.int32), np.diff(bounds))
        if uniform_block(m, 0, 0) is None:  # uint8 numbers: drawn here, as SDM draws them
            addresses = placement.uniform_numbers(np.random.default_rng(placement_stream), n,
                                                  m.address_width_, m.number_dtype_,
                                                  m.value_range_)
            calls = [h.call("append", np.arange(lo, hi, dtype=np.int64), addresses[lo:hi])
                     for h, lo, hi in zip(self._handles, bounds, bounds[1:], strict=False)]
        else:
            calls = [h.call("fill_uniform", lo, hi)
                     for h, lo, hi in zip(self._handles, bounds, bounds[1:], strict=False)]
        self._gather(calls, "placing the hard locations")
        self.n_locations_ = n

    # --------------------------------------------------------------------------- plumbing

    def _gather(self, calls: list, what: str) -> list:
        """Every shard's answer, or ShardLostError naming the first that did not answer."""
        out = []
        for s, call in enumerate(calls):
            try:
                out.append(call.result())
            except (SdmtoolError, ValueError, TypeError, MemoryError):
                raise
            except Exception as exc:  # the worker (or the connection to it) is gone
                raise ShardLostError(
                    f"memory shard {s} on {self._handles[s].where} was lost while "
                    f"{what} ({type(exc).__name__}: {exc}); no answer is given from the other "
                    f"shards alone: load the memory again from its saved shards "
                    f"(ShardedSDM.load).") from exc
        return out

    def _all(self, name: str, *args: Any, what: str) -> list:
        return self._gather([h.call(name, *args) for h in self._handles], what)

    def __getattr__(self, name: str) -> Any:
        # The parameters and derived settings (storage, radius, learn_radius_, spread_ ...) are
        # the validated single-process memory's.
        if name.startswith("__") or name == "_memory":
            raise AttributeError(name)
        return getattr(self._memory, name)

    @property
    def radius(self) -> float:
        """The reading radius; set it to read at another (as SDM.radius)."""
        return self._memory.radius

    @radius.setter
    def radius(self, value: float) -> None:
        self._memory.radius = value

    def close(self) -> None:
        """Let the shards go: each frees its arrays now (memory-mapped files stay, flushed), and
        their actors end when the client holds no reference. The memory answers nothing after."""
        if self._handles:
            self.flush()
            self._all("drop", what="closing")
        self._handles = []
        self._futures = []

    # ----------------------------------------------------------------------------- writing

    def write(self, item, cue=None) -> np.ndarray:
        """As :meth:`SDM.write`: returns the global indices of the locations written."""
        m = self._memory
        items = m._as_vectors(item, "item")
        if items.shape[0] != 1:
            raise MemoryParameterError("memory write() takes one item; use write_many() for several.")
        cues = items if cue is None else m._as_vectors(cue, "cue")
        if self._appends():
            return self._write_exact(items[0], cues[0], m._addresses_of(cues)[0])
        return self._write_block(items, cues)[0]

    def write_many(self, items, cues=None) -> None:
        """As :meth:`SDM.write_many`: items written one after another, in order."""
        m = self._memory
        items = m._as_vectors(items, "items")
        cues = items if cues is None else m._as_vectors(cues, "cues")
        if cues.shape[0] != items.shape[0]:
            raise MemoryParameterError(
                f"memory write_many() needs one cue per item, got {cues.shape[0]} cues for "
                f"{items.shape[0]} items.")
        if self._appends():
            for s in range(0, items.shape[0], SCAN_BATCH):
                addresses = m._addresses_of(cues[s: s + SCAN_BATCH])
                for j in range(addresses.shape[0]):
                    if self._appends():
                        self._write_exact(items[s + j], cues[s + j], addresses[j])
                    else:  # the cap is in reach: the shards' nearest may be needed
                        self._write_block(items[s + j: s + j + 1], cues[s + j: s + j + 1])
            return
        block = SCAN_BATCH if m.placement == "uniform" else 1
        for s in range(0, items.shape[0], block):
            self._write_block(items[s: s + block], cues[s: s + block])

    def _appends(self) -> bool:
        """Whether the next write is an append decided here, with no question to the shards
        (SDM._appends: reallocation, learning radius 0, bit addresses, the cap not in reach)."""
        m = self._memory
        return (m.placement == "reallocation" and self.learn_radius_ == 0
                and m.storage != "numbers"
                and (m.n_locations is None or m.n_locations - self.n_locations_ >= m.copies))

    def _write_exact(self, item: np.ndarray, cue: np.ndarray, address: np.ndarray) -> np.ndarray:
        """One write as SDM._write_one makes it with learning radius 0: the locations with this
        very address, and new ones for the missing copies; sent with the next batch."""
        m = self._memory
        rows = self._same_address(address)
        if rows.size < m.copies:
            rows = np.concatenate([rows, self._allocate(cue, m.copies - rows.size, address)])
        self._queue(item, rows)
        self._queued += 1
        if self._queued >= SEND_EVERY:
            self._send_queued()
        return rows

    def _same_address(self, address: np.ndarray) -> np.ndarray:
        """Ascending global indices of the locations whose address equals ``address``: from an
        index of address digests kept here, each match confirmed by its shard (rare: a repeated
        datum, or a digest collision)."""
        index = self._exact_index
        if index is None:
            self._send_queued()
            index = self._exact_index = {}
            for rows, keys in self._all("address_keys", what="indexing its addresses"):
                for row, key in zip(rows.tolist(), keys, strict=True):
                    index.setdefault(key, []).append(row)
        found = index.get(address_key(address))
        if not found:
            return np.empty(0, dtype=np.int64)
        self._send_queued()
        rows = np.array(sorted(found), dtype=np.int64)
        owners = self._owner[rows]
        calls = [h.call("same_address", rows[owners == s], address) for s, h in enumerate(self._handles)]
        return np.sort(np.concatenate(self._gather(calls, "writing"))).astype(np.int64)

    def reserve(self, n: int) -> None:
        """Room for ``n`` locations in all (reallocation: each shard its share of global rows
        0..n-1), so that growing never copies a shard's arrays."""
        self._all_each(lambda s: ("reserve", (n - s + self.shards - 1) // self.shards), "reserving room")

    def _all_each(self, call, what: str) -> list:
        calls = []
        for s, h in enumerate(self._handles):
            name, *args = call(s)
            calls.append(h.call(name, *args))
        return self._gather(calls, what)

    def _write_block(self, items: np.ndarray, cues: np.ndarray) -> list[np.ndarray]:
        """Write a block whose choices do not depend on each other (uniform placement: any
        block; reallocation: one item)."""
        m = self._memory
        addresses = m._addresses_of(cues)
        replies = self._ask(addresses)
        written = []
        for j in range(items.shape[0]):
            rows = self._choose(cues[j], [reply[j] for reply in replies], addresses[j])
            self._queue(items[j], rows)
            written.append(rows)
        return written

    def _ask(self, addresses: np.ndarray) -> list:
        """Send the queued new locations and writes, with the block's questions."""
        appends, stores = self._take_queue()
        calls = [h.call("step", appends[s], stores[s], addresses, float(self.learn_radius_),
                        int(self._memory.copies)) for s, h in enumerate(self._handles)]
        return self._gather(calls, "writing")

    def _choose(self, cue: np.ndarray, replies: list[tuple], address: np.ndarray | None = None) -> np.ndarray:
        """The rows SDM._write_one writes, from every shard's candidates."""
        m = self._memory
        idx = np.concatenate([r[0] for r in replies])
        dist = np.concatenate([r[1] for r in replies])
        rows = idx[np.lexsort((idx, dist))]
        new = np.empty(0, dtype=np.int64)
        if rows.size < m.copies and m.placement == "reallocation":
            new = self._allocate(cue, m.copies - rows.size, address)
        if rows.size + new.size < m.copies:
            near_idx = np.concatenate([r[2] for r in replies])
            near_d = np.concatenate([r[3] for r in replies])
            rows = near_idx[np.lexsort((near_idx, near_d))][: m.copies - new.size]
        return np.concatenate([rows, new]).astype(np.int64)

    def _allocate(self, cue: np.ndarray, count: int, address: np.ndarray | None = None) -> np.ndarray:
        """New locations near ``cue``'s address (``address``: the same, stored form), drawn as
        SDM._allocate draws them."""
        m = self._memory
        if m.n_locations is not None:
            count = min(count, m.n_locations - self.n_locations_)
        if count <= 0:
            return np.empty(0, dtype=np.int64)
        if m.storage == "numbers":
            new = placement.numbers_neighbours(self._rng, cue[m.address_selection_], count, m.spread_,
                                               m.number_dtype_, m.value_range_)
        elif address is not None:
            new = placement.bits_neighbour_words(self._rng, address, m.address_width_, count,
                                                 int(m.spread_))
        else:
            centre = cue[m.address_selection_]
            new = m._pack_words(placement.bits_neighbours(self._rng, centre, count,
                                                          int(m.spread_)))
        start, stop = self.n_locations_, self.n_locations_ + count
        index = np.arange(start, stop, dtype=np.int64)
        owners = (index % self.shards).astype(np.int32)
        room = self._owner_room
        if room is None or room.shape[0] < stop or self._owner.base is not room:
            room = self._owner_room = placement.grown(self._owner, stop)  # amortised growth
        room[start:stop] = owners
        self._owner = room[:stop]
        for s in (owners[:1] if count == 1 else np.unique(owners)):
            mine = owners == s
            self._pending_appends.setdefault(int(s), []).append((index[mine], new[mine]))
        exact = self._exact_index
        if exact is not None:
            for row, address in zip(index.tolist(), new, strict=True):
                exact.setdefault(address_key(address), []).append(row)
        self.n_locations_ = stop
        return index

    def _queue(self, item: np.ndarray, rows: np.ndarray) -> None:
        if self._memory.storage != "numbers":  # bits travel packed (8x fewer bytes); the shard unpacks
            item = np.packbits(item, bitorder="little")
        owners = self._owner[rows]
        if rows.size == 1:
            self._pending_stores.setdefault(int(owners[0]), []).append((item, rows))
            return
        for s in np.unique(owners):
            self._pending_stores.setdefault(int(s), []).append((item, rows[owners == s]))

    def _take_queue(self) -> tuple[list, list]:
        # Writes not yet sent, per shard: (global indices, addresses) and (items, rows, rows per item).
        appends = []
        for s in range(self.shards):
            parts = self._pending_appends.get(s, [])
            appends.append(None if not parts else (np.concatenate([p[0] for p in parts]),
                                                   np.concatenate([p[1] for p in parts])))
        stores = []
        for s in range(self.shards):
            parts = self._pending_stores.get(s, [])
            stores.append(None if not parts else (np.stack([p[0] for p in parts]),
                                                  np.concatenate([p[1] for p in parts]),
                                                  np.array([p[1].size for p in parts], dtype=np.int64)))
        self._pending_appends, self._pending_stores = {}, {}
        self._queued = 0
        return appends, stores

    def _send_queued(self) -> None:
        """Send the queued writes (every read and inspection does this first) without waiting:
        each shard's next call waits for them (the client meanwhile prepares the next batch)."""
        if self._handles and (self._pending_appends or self._pending_stores):
            appends, stores = self._take_queue()
            none = np.zeros((0,) + self._memory._address_row_shape(), dtype=self._memory._address_dtype())
            for s, h in enumerate(self._handles):
                h.send("step", appends[s], stores[s], none, float(self.learn_radius_), int(self._memory.copies))

    def flush(self) -> None:
        """Send the queued writes and write memory-mapped shards' pages to their files."""
        if self._handles:
            self._send_queued()
            self._all("flush", what="writing to disk")

    # ----------------------------------------------------------------------------- reading

    def read(self, cue) -> Recall:
        vectors = self._memory._as_vectors(cue, "cue")
        if vectors.shape[0] != 1:
            raise MemoryParameterError("memory read() takes one cue; use read_many() for several.")
        return self.read_many(vectors)[0]

    def read_many(self, cues, *, read_out: bool = True, distances: np.ndarray | None = None) -> list[Recall]:
        """One Recall per cue, as :meth:`SDM.read_many` gives, block by block (``read_out`` and
        ``distances`` are SDM's: here the shards scan and send their sums either way, and
        ``data`` is always the read-out)."""
        m = self._memory
        vectors = m._as_vectors(cues, "cues")
        self._send_queued()
        recalls: list[Recall] = []
        for s in range(0, vectors.shape[0], SCAN_BATCH):
            addresses = m._addresses_of(vectors[s: s + SCAN_BATCH])
            if m.k is None:
                replies = self._all("read", addresses, float(m.radius), what="reading")
            else:
                replies = self._read_nearest(addresses)
            recalls.extend(self._reduce(replies, addresses.shape[0]))
        return recalls

    def _read_nearest(self, addresses: np.ndarray) -> list[dict]:
        """Reads with k: the k nearest of all locations, then the sums of those holding data."""
        m = self._memory
        first = self._all("nearest", addresses, int(m.k), what="reading")
        limit = min(int(m.k), self.n_locations_)
        wanted: list[list[np.ndarray]] = [[] for _ in self._handles]
        n_active = np.full(addresses.shape[0], limit, dtype=np.int64)
        for j in range(addresses.shape[0]):
            idx = np.concatenate([tops[j][0] for tops, _ in first])
            dist = np.concatenate([tops[j][1] for tops, _ in first])
            held = np.concatenate([tops[j][2] for tops, _ in first])
            order = np.lexsort((idx, dist))[:limit]
            chosen = np.sort(idx[order][held[order]])
            owners = self._owner[chosen]
            for s in range(self.shards):
                wanted[s].append(chosen[owners == s])
        calls = [h.call("sums", wanted[s]) for s, h in enumerate(self._handles)]
        replies = self._gather(calls, "reading")
        for s, reply in enumerate(replies):
            d = first[s][0]
            lookup = [dict(zip(t[0].tolist(), t[1].tolist(), strict=True)) for t in d]
            reply["held_d"] = [np.array([lookup[j][g] for g in reply["held"][j].tolist()],
                                        dtype=self._distance_dtype())
                               for j in range(addresses.shape[0])]
            reply["n_active"] = n_active if s == 0 else np.zeros_like(n_active)
            reply["closest"] = first[s][1]
        return replies

    def _distance_dtype(self) -> np.dtype:
        return self._memory._scan_dtype()

    def _reduce(self, replies: list[dict], m: int) -> list[Recall]:
        memory = self._memory
        near_idx = np.stack([r["closest"][0] for r in replies])  # (shards, m)
        if np.all(near_idx < 0):
            raise EmptyMemoryError("memory holds no data yet: write before reading.")
        near_d = np.stack([r["closest"][1] for r in replies])
        recalls = []
        for j in range(m):
            idx = np.concatenate([r["held"][j] for r in replies])
            dist = np.concatenate([r["held_d"][j] for r in replies]).astype(self._distance_dtype())
            order = np.lexsort((idx, dist))
            has = np.flatnonzero(near_idx[:, j] >= 0)
            best = has[np.lexsort((near_idx[has, j], near_d[has, j]))[0]]
            closest_row = replies[best]["closest"][2][j]
            closest = self._read_out_of_rows(closest_row[None])
            closest_index = int(near_idx[best, j])
            closest_distance = near_d[best, j].item()
            if idx.size == 0:  # nothing activated holds data: the nearest location that does
                data = closest
                indices = np.array([closest_index], dtype=np.int64)
                distances = np.array([near_d[best, j]], dtype=self._distance_dtype())
            else:
                indices, distances = idx[order], dist[order]
                if memory.storage == "numbers" and memory.number_dtype_ == np.float64:
                    rows = np.concatenate([r["rows"][j] for r in replies])[order]
                    data = self._read_out_of_rows(rows)
                else:
                    data = self._read_out_of_sums(sum(r["sums"][j].astype(np.int64) for r in replies
                                                      if r["sums"][j] is not None), idx.size)
            recalls.append(Recall(data=data, closest=closest, indices=indices,
                                  distances=distances, closest_index=closest_index,
                                  closest_distance=closest_distance,
                                  n_activated=int(sum(int(r["n_active"][j]) for r in replies)),
                                  fallback=idx.size == 0))
        return recalls

    def _read_out_of_sums(self, sums: np.ndarray, n_rows: int) -> np.ndarray:
        """The read-out from summed rows: bits more than half -> 1, counters the sign, ties the
        tie bit; uint8 numbers the rounded mean."""
        m = self._memory
        width = int(m.item_width)
        if m.storage == "numbers":
            return m._to_number_dtype(sums[:width].astype(np.float64) / n_rows)
        out = np.empty(width, dtype=np.uint8)
        limit = n_rows if m.storage == "bits" else 0
        kernels.threshold_sums(sums[:width].astype(np.int32), limit, self.tie_bits_, out)
        return out

    def _read_out_of_rows(self, rows: np.ndarray) -> np.ndarray:
        """The read-out of stored rows, in held order (one row for ``closest``; float64
        numbers: all held rows, summed as SDM._mean_of sums them)."""
        m = self._memory
        if m.storage == "numbers":
            return m._to_number_dtype(rows.astype(np.float64).mean(axis=0))
        if m.storage == "bits":
            rows = np.unpackbits(rows, axis=1, count=int(m.item_width), bitorder="little")
        return self._read_out_of_sums(rows.astype(np.int64).sum(axis=0), rows.shape[0])

    # ---------------------------------------------------------------------- distances etc.

    def distances_many(self, cues) -> np.ndarray:
        """(n_cues, n_locations_) distances, global location order."""
        m = self._memory
        vectors = m._as_vectors(cues, "cues")
        self._send_queued()
        out = np.empty((vectors.shape[0], self.n_locations_), dtype=self._distance_dtype())
        for s in range(0, vectors.shape[0], SCAN_BATCH):
            block = slice(s, s + SCAN_BATCH)
            for index, d in self._all("distances", m._addresses_of(vectors[block]),
                                      what="reading"):
                out[block][:, index] = d
        return out

    def distances(self, cue) -> np.ndarray:
        vectors = self._memory._as_vectors(cue, "cue")
        if vectors.shape[0] != 1:
            raise MemoryParameterError("memory distances() takes one cue; use distances_many() "
                                       "for several.")
        return self.distances_many(vectors)[0]

    def activate(self, cue, radius: float | None = None,
                 k: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        if radius is not None and k is not None:
            raise MemoryParameterError("memory activate() takes a radius or k, not both.")
        d = self.distances(cue)
        idx = SDM._nearest(d, k) if k is not None else SDM._within(
            d, self._memory.radius if radius is None else radius)
        return idx, d[idx]

    def _state(self, name: str) -> np.ndarray:
        self._send_queued()
        states = self._all("state", what="gathering its state")
        first = states[0][name]
        out = np.empty((self.n_locations_,) + first.shape[1:], dtype=first.dtype)
        for state in states:
            out[state["index"]] = state[name]
        return out

    @property
    def packed_addresses_(self) -> np.ndarray:
        return self._state("addresses")

    @property
    def addresses_(self) -> np.ndarray:
        stored = self.packed_addresses_
        if self._memory.storage == "numbers":
            return stored
        as_bytes = stored.view(np.uint8).reshape(stored.shape[0], -1)
        return np.unpackbits(as_bytes, axis=1, count=self._memory.address_width_,
                             bitorder="little")

    @property
    def contents_(self) -> np.ndarray:
        stored = self._state("data")
        if self._memory.storage == "bits":
            return np.unpackbits(stored, axis=1, count=int(self._memory.item_width),
                                 bitorder="little")
        return stored

    @property
    def writes_(self) -> np.ndarray:
        return self._state("writes")

    @property
    def masks_(self) -> None:
        return None

    @property
    def shard_sizes_(self) -> list[int]:
        """Locations held by each shard."""
        return np.bincount(self._owner, minlength=self.shards).tolist()

    # ------------------------------------------------------------------------ save / load

    def save(self, folder: str | os.PathLike) -> None:
        """The memory as a folder: ``memory.sdm`` (parameters, placement state) and one
        ``shard-<s>.sdm`` per shard, written by the shard itself, each in the format and with
        the checksum of sdmtool.memory.store."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        self.flush()
        calls = [h.call("save", str(shard_file(folder, s))) for s, h in enumerate(self._handles)]
        self._gather(calls, "saving")
        header = {"kind": KIND, "parameters": self._memory._parameters(), "shards": self.shards,
                  "n_locations_": int(self.n_locations_),
                  "rng_state": self._rng.bit_generator.state}
        save_arrays(folder / CLIENT_FILE, header,
                    {"address_selection": self._memory.address_selection_,
                     "tie_bits": self.tie_bits_, "owner": self._owner})

    @classmethod
    def load(cls, folder: str | os.PathLike, *, client: Any = None,
             storage: str | os.PathLike | None = None) -> ShardedSDM:
        """A memory :meth:`save` wrote; each shard reads its own file (on its worker). A corrupt,
        foreign or inconsistent folder raises MemoryFileError. ``storage``: memory-map the
        loaded arrays there."""
        folder = Path(folder)
        header, arrays = load_arrays(folder / CLIENT_FILE)
        if not isinstance(header, dict) or header.get("kind") != KIND:
            raise MemoryFileError(f"memory file {folder / CLIENT_FILE}: holds no sdmtool sharded "
                                  f"memory.")
        try:
            params = dict(header["parameters"])
            for key in ("radius", "learn_radius"):
                value = params[key]
                if value is not None and value == int(value) and params["storage"] != "numbers":
                    params[key] = int(value)
            memory = cls.__new__(cls)
            memory.shards = int(header["shards"])
            memory.client = client
            memory.folder = None if storage is None else Path(storage)
            memory._parameters = params
            memory._memory = template(params, arrays["address_selection"])
            memory._start_shards()
            memory.tie_bits_ = arrays["tie_bits"]
            memory._owner = arrays["owner"].astype(np.int32)
            memory.n_locations_ = int(header["n_locations_"])
            rng = np.random.default_rng()
            rng.bit_generator.state = header["rng_state"]
            memory._rng = rng
            memory._pending_appends, memory._pending_stores = {}, {}
            memory._queued = 0
            memory._exact_index, memory._owner_room = None, None
        except (KeyError, TypeError, ValueError) as exc:
            raise MemoryFileError(f"memory folder {folder}: inconsistent contents ({exc}).") from exc
        calls = [h.call("load", str(shard_file(folder, s))) for s, h in enumerate(memory._handles)]
        sizes = memory._gather(calls, "loading")
        expected = np.bincount(memory._owner, minlength=memory.shards).tolist()
        if memory._owner.shape[0] != memory.n_locations_ or sizes != expected:
            raise MemoryFileError(f"memory folder {folder}: its shards hold {sizes} locations, "
                                  f"its placement says {expected}.")
        return memory

    def __repr__(self) -> str:
        m = self._memory
        return (f"ShardedSDM(shards={self.shards}, storage={m.storage!r}, "
                f"item_width={m.item_width}, radius={m.radius}, copies={m.copies}, "
                f"placement={m.placement!r}, n_locations_={self.n_locations_})")


def _defaults() -> dict:
    """SDM's keyword defaults, so the template holds every parameter SDM has."""
    return {name: p.default for name, p in inspect.signature(SDM.__init__).parameters.items()
            if p.kind is p.KEYWORD_ONLY and p.default is not inspect.Parameter.empty
            and name != "address_selection"}
