"""Navigation replay (paper section V-A): learn one run of a route, replay the others frame by frame.

Each item is `<image_i, seq_id, i, timestamp, motion>`, addressed by the image only. The memory is
learnt once from the learning run; each test run reads it with its own access radius (fixed, or
dynamic: `radius_factor` x the noise level measured after learning, on the run's first
`calibration_frames` frames, against the hard locations), every frame of the run is a cue and the
predicted index is read from the recalled item. A step back in the predicted index is a prediction
error; errors are averaged over the test runs. Distance statistics are taken over `queries` frames
spread evenly over all test runs.

Beside the step backs each run records what its predicted indices say about the answer itself
(`predicted_index_stats`): its most common index and that index's share of the frames, how many
distinct indices it predicted, and how many name no learnt frame (a blended read can decode one);
results/memory_warnings.py warns from them.
"""

from __future__ import annotations

import numpy as np

from sdmtool.dataset import Dataset
from sdmtool.dataset.runs import run_index
from sdmtool.experiments import progress
from sdmtool.experiments.metrics import (
    prediction_errors,
    query_distances,
    query_positions,
    summarise_distances,
)
from sdmtool.experiments.place_recognition import place_recognition, run_reads
from sdmtool.experiments.setup import (
    CaseMemory,
    pick_runs,
    queries_note,
    run_records,
    vector_bits,
)
from sdmtool.recipe.case_layout import build_codec
from sdmtool.recipe.model import Case


def run_navigation(case: Case, dataset: Dataset) -> tuple[dict, dict[str, np.ndarray]]:
    """Run the replay protocol; return (metrics, arrays for the side file and the plots)."""
    codec = build_codec(case)
    learn, tests = pick_runs(dataset, case)
    stored = codec.encode(run_records(dataset.sequences[learn], learn, dataset.kind))
    test_items = [codec.encode(run_records(dataset.sequences[t], t, dataset.kind)) for t in tests]

    # The distance queries: `queries` frames spread evenly over the concatenated test runs.
    offsets = np.cumsum([0] + [len(v) for v in test_items])
    picked = query_positions(int(offsets[-1]), case.protocol.queries)

    runs, arrays, per_query, reads = [], {}, [], []
    learnt = CaseMemory(case, codec, stored)
    for k, (t, items) in enumerate(zip(tests, test_items, strict=True)):
        memory, radius, noise = learnt.for_run(items)
        source = "closest" if case.protocol.predict == "closest" else "data"
        label = dataset.sequences[t].label
        # A chunk of frames at a time (so the run's bar can say how far the read is): each frame's
        # distances to every location, scanned once, serve its read, its distance statistics and
        # what the scoring needs of it (`RunReads`), and are then dropped: no (frames x locations)
        # matrix is kept. Each frame's read is its own: the chunks change no number.
        scored = run_reads(case, memory, codec) if case.truth is not None else None
        recalls, predicted_parts, statistics = [], [], []
        for block in progress.chunks(f"read {label}", len(items)):
            rows = memory.distances_many(items[block])
            # "closest" uses no read-out: skip it (it sums every activated location for every frame).
            chunk = memory.read_many(items[block], read_out=source == "data", distances=rows)
            recalls += chunk
            predicted_parts.append(codec.decode(np.stack([getattr(r, source) for r in chunk]))["i"].astype(np.int64))
            # Per row, in blocks of 256 frames: no full-size float64 copy and partition of the rows.
            statistics += [query_distances(rows[s: s + 256]) for s in range(0, len(rows), 256)]
            if scored is not None:
                scored.add(rows, predicted_parts[-1])
        predicted = np.concatenate(predicted_parts) if predicted_parts else np.zeros(0, dtype=np.int64)
        activated = np.array([r.n_activated for r in recalls], dtype=np.int64)
        fallback = np.array([r.fallback for r in recalls], dtype=bool)
        fallbacks = int(fallback.sum())
        errors = prediction_errors(predicted)
        # The distance queries are some of the rows of every frame's distances.
        frame_distances = np.concatenate(statistics or [np.zeros((0, 3))])
        mine = picked[(picked >= offsets[k]) & (picked < offsets[k + 1])] - offsets[k]
        if mine.size:
            per_query.append(frame_distances[mine])
        runs.append(
            {
                "run": label,
                "frames": int(len(items)),
                "errors": errors,
                "radius": float(radius),
                "noise": noise,
                "hard_locations": int(memory.n_locations_),
                "mean_activated": float(activated.mean()),
                "frames_read_from_nearest": fallbacks,  # nothing within the radius held data
                **predicted_index_stats(predicted, len(stored)),
            }
        )
        if scored is not None:  # scored against the truth after every run is read
            reads.append(scored)
        arrays[f"predicted_index/{label}"] = predicted
        arrays[f"activated/{label}"] = activated
        arrays[f"fallback/{label}"] = fallback
        arrays[f"frame_distances/{label}"] = frame_distances
        arrays.update(_closest_views(codec, stored, recalls, label))
    distances = np.concatenate(per_query)
    arrays["query_distances"] = distances
    summary = summarise_distances(distances)
    not_in_memory = []
    for ref in case.protocol.unknown:
        # A run along another path: its views should lie further from every stored view.
        u = run_index(dataset, ref, "protocol.unknown")
        items = codec.encode(run_records(dataset.sequences[u], u, dataset.kind))
        closest = query_distances(memory.distances_many(items[query_positions(len(items), case.protocol.queries)]))[:, 0]
        not_in_memory.append(
            {
                "run": dataset.sequences[u].label,
                "dist_closest": float(closest.mean()),
                "vs_test_runs": float(closest.mean() / summary.dist_closest) if summary.dist_closest else None,
            }
        )
    metrics = {
        "domain": "navigation",
        **summary.to_dict(),
        "errors": float(np.mean([r["errors"] for r in runs])),
        "errors_per_run": [r["errors"] for r in runs],
        "radius": float(np.mean([r["radius"] for r in runs])),
        "radius_kind": "dynamic" if case.memory.radius == "dynamic" else "fixed",
        # The read-out: with "closest" the radius never reaches the answer (memory_warnings.py).
        "predict": case.protocol.predict,
        "hard_locations": float(np.mean([r["hard_locations"] for r in runs])),
        "frames_read_from_nearest": int(sum(r["frames_read_from_nearest"] for r in runs)),
        "vector_bits": vector_bits(codec),
        "address_width": int(len(codec.address_selection)),
        "items_learnt": int(len(stored)),
        "queries_requested": int(case.protocol.queries),
        "notes": queries_note(case.protocol.queries, int(offsets[-1]), "test frames"),
        "learn_run": dataset.sequences[learn].label,
        "runs": runs,
        "not_in_memory": not_in_memory,
    }
    if case.truth is not None:
        metrics["localisation"], curves = place_recognition(case, dataset, learn, tests, codec, stored, test_items, reads)
        arrays.update(curves)
    return metrics, arrays


def predicted_index_stats(predicted: np.ndarray, learnt: int) -> dict:
    """What a run's predicted indices say beyond its step backs: its most common index and that
    index's share of the frames (ties: the smallest index), the distinct indices, and the reads
    that decoded an index outside the learning run's 0 .. learnt - 1, with the range predicted."""
    p = np.asarray(predicted, dtype=np.int64)
    if p.size == 0:
        return {"predicted_mode": None, "predicted_share_of_mode": 0.0, "distinct_predicted": 0,
                "unlearnt_predictions": 0, "predicted_range": None}
    values, counts = np.unique(p, return_counts=True)
    top = int(np.argmax(counts))
    return {
        "predicted_mode": int(values[top]),
        "predicted_share_of_mode": float(counts[top] / p.size),
        "distinct_predicted": int(values.size),
        "unlearnt_predictions": int(np.count_nonzero((p < 0) | (p >= learnt))),
        "predicted_range": [int(p.min()), int(p.max())],
    }


def _closest_views(codec, stored: np.ndarray, recalls: list, label: str) -> dict[str, np.ndarray]:
    """What the closest hard location holds, per frame, kept small for the export: the index of the
    learnt item it holds (its view is in the dataset), or -1 where it holds something else (a
    blend of items), whose views are then kept as they are, in frame order."""
    closest = np.stack([r.closest for r in recalls])
    index = codec.decode(closest)["i"].astype(np.int64)
    held = (index >= 0) & (index < len(stored))
    held[held] = (closest[held] == stored[index[held]]).all(axis=1)
    out = {f"closest_item/{label}": np.where(held, index, -1).astype(np.int32)}
    if not held.all():
        views = codec.decode(closest[~held])["image"]
        out[f"closest_view/{label}"] = np.clip(np.rint(views), 0, 255).astype(np.uint8)
    return out
