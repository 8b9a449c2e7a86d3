"""Manipulation closed loop (paper section V-B): learn a trajectory, then let the memory drive the arm.

Learning stores item n at the address of item n-1's joints ("address = joints at n-1, data =
item n"). The closed loop presents one initial arm position (the first frame of a test run) and
feeds each recalled item back as the next cue, so the recalled joints become the next address,
until the predicted index reaches the end of the trajectory or `max_steps` pass. A step back in
the predicted index is a prediction error; a loop that stops short of the end (max_steps, or a
read-out that never moves on) "did not reach the end". Extra `starts` (perturbed or arbitrary
positions) record where the loop joins the trajectory and whether it finishes it.

Distance statistics, as the paper's Table IV ("the average of 30 predictions"), are taken over
`queries` closed-loop predictions: the recalled items the loop presents as its next address. A
second set, over `queries` frames of the test runs each presented on its own (the noisy readings a
real arm gives), is kept as `noisy_readings`.
"""

from __future__ import annotations

import numpy as np

from sdmtool.dataset import Dataset
from sdmtool.dataset.runs import run_index
from sdmtool.experiments.metrics import (
    prediction_errors,
    query_distances,
    query_positions,
    summarise_distances,
)
from sdmtool.experiments.setup import (
    CaseMemory,
    case_codec,
    pick_runs,
    queries_note,
    run_records,
    vector_bits,
)
from sdmtool.recipe.case_layout import joint_fields
from sdmtool.recipe.model import Case


def run_manipulation(case: Case, dataset: Dataset) -> tuple[dict, dict[str, np.ndarray]]:
    learn, tests = pick_runs(dataset, case)
    codec = case_codec(case, dataset)  # sum-code ranges: the learnt values' (docs/encoding.md)
    starts = [run_index(dataset, ref, "protocol.starts") for ref in case.protocol.starts]
    stored = codec.encode(run_records(dataset.sequences[learn], learn, dataset.kind))
    test_items = {t: codec.encode(run_records(dataset.sequences[t], t, dataset.kind)) for t in {*tests, *starts}}
    cues, data = stored[:-1], stored[1:]
    last_index = len(stored) - 1
    max_steps = case.protocol.max_steps or 2 * len(stored)

    # One memory; a dynamic radius is calibrated on the first test run's first frames.
    memory, radius, noise = CaseMemory(case, codec, data, cues).for_run(test_items[tests[0]])

    learnt_joints = _joints(codec, stored)
    arrays: dict[str, np.ndarray] = {"learnt_joints": learnt_joints}
    loops, fed_back, fed_index = [], [], []
    test_loops = _closed_loops(memory, codec, [test_items[t][0] for t in tests], last_index, max_steps,
                               case.protocol.predict)
    for t, loop in zip(tests, test_loops, strict=True):
        label = dataset.sequences[t].label
        arrays[f"predicted_index/{label}"] = loop.pop("predicted")
        arrays[f"recalled_joints/{label}"] = loop.pop("joints")
        fed_back.append(loop.pop("cues"))
        fed_index.append(arrays[f"predicted_index/{label}"][: len(fed_back[-1])])  # the index of each
        loops.append({"run": label, **loop})
    # With protocol.arm_baselines: every loop's trajectory (its start, then the recalled joints)
    # beside the baselines' from the same start (experiments/arm_baselines.py).
    scored = bool(case.protocol.arm_baselines)
    sdm_paths: list[tuple[str, str, np.ndarray, np.ndarray]] = []  # (run, start, start joints, path)
    if scored:
        for t, loop in zip(tests, loops, strict=True):
            first = dataset.sequences[t].fields["joints"][0]
            sdm_paths.append((loop["run"], loop["run"], first, _path(first, arrays[f"recalled_joints/{loop['run']}"])))
    convergence = []
    for s in starts:
        # Every frame of a start run is one start position (a perturbed or arbitrary arm pose).
        label = dataset.sequences[s].label
        start_joints = _joints(codec, test_items[s])
        start_loops = _closed_loops(memory, codec, list(test_items[s]), last_index, max_steps, case.protocol.predict)
        for k, loop in enumerate(start_loops):
            arrays[f"start_predicted_index/{label}#{k}"] = loop.pop("predicted")
            recalled = loop.pop("joints")
            if scored:
                first = dataset.sequences[s].fields["joints"][k]
                sdm_paths.append((label, f"{label}#{k}", first, _path(first, recalled)))
            loop.pop("cues")
            offset = np.abs(learnt_joints - start_joints[k]).max(axis=1)
            convergence.append(
                {
                    "start": f"{label}#{k}",
                    "max_joint_offset_deg": float(offset.min()),  # to the nearest trajectory point
                    "nearest_trajectory_index": int(offset.argmin()),
                    **loop,
                }
            )

    if scored:
        learnt_demo = np.asarray(dataset.sequences[learn].fields["joints"], dtype=np.float64)
        trajectory_baselines = _score_trajectories(case, learnt_demo, sdm_paths, arrays)
        for record, row in zip([*loops, *convergence], trajectory_baselines["methods"]["sdm"]["per_start"], strict=True):
            record["trajectory"] = {k: v for k, v in row.items() if k not in ("run", "start")}

    queries = case.protocol.queries
    predictions = np.concatenate(fed_back)
    chosen = query_positions(len(predictions), queries)
    distances = query_distances(memory.distances_many(predictions[chosen]))
    arrays["query_distances"] = distances
    # The same predictions, had the loop presented the learnt item of each predicted index instead
    # of the recalled one (docs/memory.md, "What a prediction is").
    indices = np.clip(np.concatenate(fed_index)[chosen], 0, last_index)
    learnt_items = query_distances(memory.distances_many(stored[indices]))
    readings = np.concatenate([test_items[t] for t in tests])
    noisy = query_distances(memory.distances_many(readings[query_positions(len(readings), queries)]))
    arrays["noisy_reading_distances"] = noisy
    metrics = {
        "domain": "manipulation",
        "predict": case.protocol.predict,  # "closest" reads no radius: no radius warning then
        **summarise_distances(distances).to_dict(),
        "queries_requested": int(queries),
        "notes": queries_note(queries, len(predictions), "closed-loop predictions")
        + queries_note(queries, len(readings), "test readings"),
        "noisy_readings": summarise_distances(noisy).to_dict(),
        "learnt_items": summarise_distances(learnt_items).to_dict(),
        "errors": float(np.mean([r["errors"] for r in loops])),
        "errors_per_run": [r["errors"] for r in loops],
        "did_not_finish": int(sum(not r["finished"] for r in loops)),
        "radius": float(radius),
        "noise": noise,
        "radius_kind": "dynamic" if case.memory.radius == "dynamic" else "fixed",
        "vector_bits": vector_bits(codec),
        "address_width": int(len(codec.address_selection)),
        "items_learnt": int(len(stored)),
        "hard_locations": int(memory.n_locations_),
        "frames_read_from_nearest": int(sum(r["steps_read_from_nearest"] for r in loops)),
        "mean_activated": float(np.mean([r["mean_activated"] for r in loops])),
        "learn_run": dataset.sequences[learn].label,
        "runs": loops,
        "convergence": convergence,
        "starts_finished": sum(c["finished"] for c in convergence),
        "starts": len(convergence),
        "starts_stalled": [c["start"] for c in convergence if not c["finished"]],
        "unit": _unit(codec),
    }
    if scored:
        metrics["trajectory_baselines"] = trajectory_baselines
    return metrics, arrays


def loops_reaching_end(case: Case, dataset: Dataset) -> tuple[int, int]:
    """(closed loops that reached the end of the trajectory, closed loops) of `case`: one from each
    test run's start and one from every frame of its start runs, as `run_manipulation` runs them."""
    metrics, _ = run_manipulation(case, dataset)
    loops = [*metrics["runs"], *metrics["convergence"]]
    return sum(bool(r["finished"]) for r in loops), len(loops)


def _path(start: np.ndarray, recalled: np.ndarray) -> np.ndarray:
    """A loop's joint trajectory: the start pose, then each recalled joint vector."""
    return np.vstack([np.asarray(start, dtype=np.float64)[None], np.asarray(recalled, dtype=np.float64).reshape(-1, len(start))])


def _score_trajectories(case: Case, learnt: np.ndarray, sdm_paths: list[tuple[str, str, np.ndarray, np.ndarray]],
                        arrays: dict[str, np.ndarray]) -> dict:
    """The SDM's loops and each baseline from the same starts, scored against the learnt (raw,
    not decoded) trajectory: per start, per run (the test run, the near and the far starts) and
    pooled. The first start of each run keeps its trajectories in `arrays` for the overlay figure."""
    from sdmtool.experiments.arm_baselines import rollouts, summarise, trajectory_metrics

    tolerance = case.protocol.end_tolerance_deg
    starts = np.stack([first for _, _, first, _ in sdm_paths])
    paths = {"sdm": [p for _, _, _, p in sdm_paths]}
    for method in case.protocol.arm_baselines:
        paths[method] = list(rollouts(method, learnt, starts, seed=case.protocol.seed))
    kept = {run: start for run, start, _, _ in reversed(sdm_paths)}  # each run's first start
    methods = {}
    for method, trajectories in paths.items():
        rows = []
        for (run, start, _, _), path in zip(sdm_paths, trajectories, strict=True):
            rows.append({"run": run, "start": start, **trajectory_metrics(path, learnt, tolerance=tolerance)})
            if kept.get(run) == start:
                arrays[f"trajectory/{method}/{start}"] = np.asarray(path, dtype=np.float32)
        runs = list(dict.fromkeys(r["run"] for r in rows))
        methods[method] = {"per_start": rows, "by_run": {run: summarise([r for r in rows if r["run"] == run]) for run in runs},
                           "pooled": summarise(rows)}
    return {"tolerance_deg": float(tolerance), "learnt_steps": int(len(learnt)), "baselines": list(case.protocol.arm_baselines),
            "seed": int(case.protocol.seed), "methods": methods}


def _closed_loops(memory, codec, first_cues: list[np.ndarray], last_index: int, max_steps: int,
                  predict: str) -> list[dict]:
    """One closed loop from each first cue, each feeding its recalled item back as its next cue until
    the trajectory's end or `max_steps`, all stepped together: each step is one batched read (and
    one decode) of the cues of the loops still running. Loops never see each other, so each is what
    it would be alone; batching spares a scan per loop and step (and, sharded, a round trip)."""
    source = "closest" if predict == "closest" else "data"
    n = len(first_cues)
    cues = list(first_cues)
    predicted: list[list[int]] = [[] for _ in range(n)]
    joints: list[list[np.ndarray]] = [[] for _ in range(n)]
    fed_back: list[list[np.ndarray]] = [[] for _ in range(n)]
    empty, activated = [0] * n, [0] * n
    fell_back: list[list[bool]] = [[] for _ in range(n)]  # per step: nothing within the radius held data
    running = list(range(n))
    for _ in range(max_steps):
        if not running:
            break
        recalls = memory.read_many(np.stack([cues[k] for k in running]))
        items = [getattr(recall, source) for recall in recalls]
        decoded = codec.decode(np.stack(items))  # once per step: the indices and the joints both come from it
        indices, joint_rows = decoded["i"].reshape(-1), _joint_columns(decoded)
        still = []
        for row, (k, recall) in enumerate(zip(running, recalls, strict=True)):
            empty[k] += int(recall.fallback)
            fell_back[k].append(bool(recall.fallback))
            activated[k] += recall.n_activated
            predicted[k].append(int(indices[row]))
            joints[k].append(joint_rows[row])
            if predicted[k][-1] < last_index:
                cues[k] = items[row]
                fed_back[k].append(items[row])
                still.append(k)
        running = still
    return [_loop_summary(first_cues[k], last_index, predicted[k], joints[k], fed_back[k], empty[k], activated[k],
                          fell_back[k]) for k in range(n)]


STOP_TAIL = 20  # the last reads of a loop that did not finish, looked at to say why
MAX_CYCLE = 10  # the longest repeating pattern of indices called a cycle


def stop_reason(predicted: list[int], fell_back: list[bool], finished: bool) -> str:
    """Why a closed loop ended where it did, from its predicted indices and its reads: the end of
    the trajectory; the same item recalled again and again (stuck at one index); a cycle (the
    last reads repeat a pattern of a few indices); or still moving when the steps ran out. Where
    its last reads found no location holding data within the radius, that is said too."""
    if finished:
        return "end of trajectory"
    tail = predicted[-STOP_TAIL:]
    if len(set(tail)) == 1:
        first = len(predicted) - 1
        while first > 0 and predicted[first - 1] == tail[0]:
            first -= 1
        why = f"stuck at index {tail[0]} (the same item recalled again from step {first} on)"
    else:
        period = next((L for L in range(2, min(MAX_CYCLE, len(tail) // 2) + 1)
                       if all(tail[i] == tail[i - L] for i in range(L, len(tail)))), None)
        if period is not None:
            why = f"a cycle of {period} reads over indices {', '.join(map(str, sorted(set(tail[-period:]))))}"
        else:
            why = f"still moving at index {predicted[-1]} when the steps ran out"
    nearest = sum(fell_back[-STOP_TAIL:])
    if nearest:
        why += f"; {nearest} of its last {min(STOP_TAIL, len(fell_back))} reads found no location holding data within the radius"
    return why


def _loop_summary(first_cue: np.ndarray, last_index: int, predicted: list[int], joints: list[np.ndarray],
                  fed_back: list[np.ndarray], empty: int, activated: int, fell_back: list[bool]) -> dict:
    """One loop's record: its predicted indices, errors, whether it reached the end (and if not,
    why), and what it read."""
    predicted_arr = np.asarray(predicted, dtype=np.int64)
    finished = bool(predicted_arr[-1] >= last_index)
    return {
        "steps": len(predicted),
        "errors": prediction_errors(predicted_arr),
        "joined_at": int(predicted_arr[0]),
        "finished": finished,
        "stop": stop_reason(predicted, fell_back, finished),
        "steps_read_from_nearest": empty,  # nothing within the radius held data
        "mean_activated": activated / len(predicted),  # locations within the radius, per read
        "predicted": predicted_arr,
        "joints": np.asarray(joints),
        # the predictions presented as addresses
        "cues": np.asarray(fed_back, dtype=first_cue.dtype).reshape(len(fed_back), first_cue.shape[-1]),
    }


def _unit(codec) -> float | None:
    """Degrees per unit of the joints in the memory's metric (arithmetic and sum-code; None in
    natural binary, whose Hamming distances have no unit)."""
    code = codec.codes[joint_fields(codec.layout.names)[0]]
    unit = getattr(code, "unit", None) if codec.storage_kind == "numbers" else code.field.resolution
    return None if unit is None or codec.encoding == "nbc" else float(unit)


def _joints(codec, items: np.ndarray) -> np.ndarray:
    return _joint_columns(codec.decode(items))


def _joint_columns(decoded: dict[str, np.ndarray]) -> np.ndarray:
    """(n, N) joint angles from decoded items: the fields j1..jN, as many as the layout has."""
    return np.stack([np.asarray(decoded[j], dtype=np.float64).reshape(-1) for j in joint_fields(decoded)], axis=1)
