"""The sound proof as coarse Dask tasks: fixed subtrees of the branch-and-bound, the same counts on any cluster.

The proof box is cut into a fixed grid of sub-boxes (``subtree_boxes``: the number depends on
the dimension only, never on the workers); each sub-box is one task that runs the prover's
branch-and-bound (``certify.prove.decide_condition``) to the end or to its box budget.  A task
receives the model file's bytes, not live objects (CasADi functions do not pickle well), and a
worker loads each model once.  The verdict and every count are sums over the tasks, so they
do not depend on the number of workers; a task cut short by its time budget leaves undecided
boxes, and the verdict is then inconclusive, never passed.

Clusters: a local one by default (``workers`` processes, one thread each), an existing
scheduler by address (``scheduler="tcp://host:8786"``), or any ``distributed`` cluster object
(for example ``dask_jobqueue.SLURMCluster(cores=1, memory="4GB")`` after ``cluster.scale(8)``).
Dask is an optional extra (``pip install .[dask]``), imported only when a proof runs here.
"""

from __future__ import annotations

import hashlib
import math
import os
import tempfile
import time

import numpy as np

from certify.interval import has_second_order
from certify.prove import MAX_PROOF_DIM, decide_condition, proof_box
from certify.results import CheckResult
from certify.search import Budget, Region, boxes_volume, branch_and_bound, stack_boxes
from pcbf_verify.checkpoint import load_model

TASK_TARGET = 32  # subtrees per proof (about; rounded to a grid)
_MODELS: dict[str, object] = {}  # per worker process: model sha256 -> barrier


def subtree_boxes(lo: np.ndarray, hi: np.ndarray, target: int = TASK_TARGET) -> tuple[np.ndarray, np.ndarray]:
    """A regular grid of about ``target`` sub-boxes covering [lo, hi] (edges exactly lo and hi)."""
    n = lo.size
    per = max(1, int(math.ceil(target ** (1.0 / n))))
    edges = [np.linspace(lo[i], hi[i], per + 1) for i in range(n)]
    for i, e in enumerate(edges):
        e[0], e[-1] = lo[i], hi[i]
    idx = np.stack(np.meshgrid(*[np.arange(per)] * n, indexing="ij"), axis=-1).reshape(-1, n)
    blo = np.stack([edges[i][idx[:, i]] for i in range(n)], axis=1)
    bhi = np.stack([edges[i][idx[:, i] + 1] for i in range(n)], axis=1)
    return blo, bhi
def prove_subtree(barrier, lo: np.ndarray, hi: np.ndarray, margin: float = 0.0, level: float = 0.0,
                  max_boxes: int = 2_000_000, max_seconds: float = 60.0, batch: int = 4096, linear: bool = True,
                  split: str = "gap", initial_target: int = 64) -> dict:
    """Branch-and-bound of ``prove`` on one sub-box [lo, hi] of the proof box: counts, undecided boxes, violations.

    Deterministic for a given sub-box and box budget, so a proof cut into fixed subtrees gives the
    same counts whichever worker runs which subtree (certify/distributed.py).
    """
    mean_value = has_second_order(barrier)
    free = np.ones(barrier.system.n, dtype=bool)
    X_lo, X_hi = proof_box(barrier.system)
    search = branch_and_bound(
        decide_condition(barrier, float(margin), float(level), mean_value, linear, split, X_hi - X_lo),
        Region.of(lo, hi, free, initial_target=initial_target), Budget(int(max_boxes), float(max_seconds), batch))
    n = barrier.system.n
    bounds = np.concatenate(search.bounds) if search.bounds else np.zeros(0)
    return {
        "boxes_evaluated": int(search.evaluated),
        "max_depth": int(search.max_depth),
        "proved_boxes": int(sum(len(p) for p in search.proved)),
        "outside_boxes": int(sum(len(p) for p in search.outside)),
        "undecided": stack_boxes(search.undecided, n),
        "c_lower_bound": float(bounds.min()) if len(bounds) else None,
        "counterexamples": search.counterexamples,
        "stopped_by": search.stopped_by or "done",
        "seconds": search.seconds,
    }


def _barrier_from_bytes(data: bytes):
    """The model's barrier, loaded once per worker process (keyed by the file's sha256)."""
    key = hashlib.sha256(data).hexdigest()
    if key not in _MODELS:
        folder = tempfile.mkdtemp(prefix="pcbf-model-")
        path = os.path.join(folder, "model.pt")
        with open(path, "wb") as handle:
            handle.write(data)
        _MODELS[key] = load_model(path).barrier
    return _MODELS[key]


def _task(data: bytes, lo, hi, options: dict) -> dict:
    return prove_subtree(_barrier_from_bytes(data), lo, hi, **options)


def _client(workers: int, scheduler):
    from dask.distributed import Client, LocalCluster  # noqa: PLC0415  (optional extra, imported on use)

    if scheduler is None:
        cluster = LocalCluster(n_workers=int(workers), threads_per_worker=1, processes=True, dashboard_address=None)
        return Client(cluster), cluster
    return Client(scheduler), None


def prove_distributed(model_path, margin: float = 0.0, level: float = 0.0, workers: int = 2, scheduler=None,
                      max_boxes_per_task: int = 2_000_000, max_seconds: float = 600.0, linear: bool = True,
                      split: str = "gap", tasks: int = TASK_TARGET) -> CheckResult:
    """The proof check of ``certify.prove.prove`` for the model file, run as subtrees on a Dask cluster."""
    with open(model_path, "rb") as handle:
        data = handle.read()
    barrier = _barrier_from_bytes(data)
    system = barrier.system
    if system.n > MAX_PROOF_DIM:
        return CheckResult("proof", "skipped", f"the state has {system.n} dimensions (proof up to {MAX_PROOF_DIM})", 0.0)
    lo, hi = proof_box(system)
    blo, bhi = subtree_boxes(lo, hi, tasks)
    options = {"margin": float(margin), "level": float(level), "max_boxes": int(max_boxes_per_task),
               "max_seconds": float(max_seconds), "linear": bool(linear), "split": split}
    start = time.perf_counter()
    client, cluster = _client(workers, scheduler)
    try:
        shared = client.scatter(data, broadcast=True)
        futures = [client.submit(_task, shared, blo[i], bhi[i], options, pure=False) for i in range(len(blo))]
        parts = client.gather(futures)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return _combine(parts, system, lo, hi, time.perf_counter() - start, float(margin), len(blo))


def _combine(parts: list[dict], system, lo, hi, seconds: float, margin: float, tasks: int) -> CheckResult:
    """One CheckResult from the subtrees, in task order (so the first counterexample is the same on any cluster)."""
    n = system.n
    undecided = stack_boxes([p["undecided"] for p in parts if len(p["undecided"])], n)
    cex = next((p["counterexamples"] for p in parts if p["counterexamples"]), [])
    lows = [p["c_lower_bound"] for p in parts if p["c_lower_bound"] is not None]
    free = np.ones(n, dtype=bool)
    figures = {
        "margin": margin,
        "tasks": tasks,
        "boxes_evaluated": sum(p["boxes_evaluated"] for p in parts),
        "proved_boxes": sum(p["proved_boxes"] for p in parts),
        "outside_boxes": sum(p["outside_boxes"] for p in parts),
        "undecided_boxes": int(len(undecided)),
        "undecided_volume": boxes_volume(undecided, free),
        "state_volume": float(np.prod(hi - lo)),
        "max_depth": max(p["max_depth"] for p in parts),
        "c_lower_bound": min(lows) if lows else None,
        "task_seconds": [round(p["seconds"], 3) for p in parts],
    }
    if cex:
        status, summary = "failed", f"counterexample at x = {np.round(cex[0].x, 6).tolist()}: c = {cex[0].c:.3g}"
    elif len(undecided):
        status, summary = "inconclusive", f"{len(undecided)} boxes undecided after {figures['boxes_evaluated']} boxes"
    else:
        status = "passed"
        summary = f"proved on C in {tasks} subtrees: c >= {figures['c_lower_bound']:.4g}, {figures['boxes_evaluated']} boxes"
    return CheckResult("proof", status, summary, seconds, figures, cex, {"undecided": undecided})
