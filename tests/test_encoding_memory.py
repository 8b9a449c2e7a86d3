"""Every encoding through the memory on both presets: store a sequence as "cue = item k,
datum = item k + 1" (the paper's protocol) and read the next index back from each cue."""

import numpy as np
import pytest

from sdmtool import memory
from sdmtool.encoding import ENCODINGS, make_codec, manipulation_layout, navigation_layout

N_ITEMS = 6


def navigation_items(rng):
    return {
        "image": rng.integers(0, 256, (N_ITEMS, 8, 10), dtype=np.uint8),
        "seq_id": np.full(N_ITEMS, 3, dtype=np.uint32),
        "i": np.arange(N_ITEMS, dtype=np.uint32),
        "timestamp": 1_250_000_000 + np.arange(N_ITEMS, dtype=np.uint32),
        "motion": np.frombuffer(b"FFLRFS", dtype=np.uint8).copy(),
    }


def manipulation_items(rng):
    items = {f"j{k}": rng.uniform(-200, 200, N_ITEMS) for k in range(1, 7)}
    items |= {name: rng.uniform(-1, 1, N_ITEMS) for name in ("x", "y", "z")}
    items |= {name: rng.uniform(-170, 170, N_ITEMS) for name in ("roll", "pitch", "yaw")}
    items |= {
        "seq_id": np.full(N_ITEMS, 1, dtype=np.int32),
        "i": np.arange(N_ITEMS, dtype=np.int32),
    }
    return items


PRESETS = {
    "navigation": (lambda: navigation_layout(8, 10), navigation_items, "motion"),
    "manipulation": (manipulation_layout, manipulation_items, "j1"),
}


def memory_for(codec, storage):
    numbers = codec.storage_kind == "numbers"
    return memory.SDM(
        storage=storage,
        item_width=codec.width,
        address_selection=codec.address_selection,
        radius=2.0 if numbers else 20,
        spread=1.0 if numbers else 4,  # copies within the radius of their datum
        copies=2,
        placement="reallocation",
        seed=11,
        number_dtype=codec.number_dtype if numbers else None,
    )


CASES = [(p, e, "numbers" if e == "arithmetic" else "bits") for p in PRESETS for e in ENCODINGS]
CASES += [(p, "sum-code", "counters") for p in PRESETS]


@pytest.mark.parametrize(("preset", "encoding", "storage"), CASES)
def test_every_encoding_recalls_the_next_item_through_the_memory(preset, encoding, storage):
    make_layout, make_items, field = PRESETS[preset]
    options = (
        {"floats": "nbc"} if preset == "manipulation" and encoding in ("gray", "optimised") else {}
    )
    codec = make_codec(make_layout(), encoding, **options)
    vectors = codec.encode(make_items(np.random.default_rng(5)))
    mem = memory_for(codec, storage)
    mem.write_many(vectors[1:], cues=vectors[:-1])
    expected = codec.decode(vectors)
    for k, recall in enumerate(mem.read_many(vectors[:-1])):
        for readout in (recall.closest, recall.data):
            got = codec.decode(readout)
            assert got["i"][0] == k + 1
            np.testing.assert_allclose(got[field][0], expected[field][k + 1])
