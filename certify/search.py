"""Branch-and-bound over boxes: the one search loop that the proof, the edge proof and the emptiness proof share.

A search splits boxes of a region of X (``Region``: the box, its free axes, the first grid) until a
decision function (``Decision``) calls each box proved or outside, or the budget (``Budget``) ends.
What the boxes mean is the caller's: ``certify.prove`` decides the condition, ``certify.edge`` the
faces of X, ``certify.emptiness`` whether C has a point.  Boxes travel in batches, oldest first, so
a search is deterministic for a given region and box budget.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from certify.results import Counterexample
from pcbf_verify.errors import InputError

MAX_LISTED_BOXES = 200  # undecided boxes written into the figures
MIN_REL_WIDTH = 2.0**-40  # a box this thin (relative to X) is not split further: undecided


@dataclass
class Decision:
    """How one batch of boxes was decided."""

    proved: np.ndarray  # bool (K,)
    outside: np.ndarray  # bool (K,)
    bound: np.ndarray | None = None  # per box: lb(c) (prove) or ub(h_theta) (edge), for the figures
    counterexamples: list[Counterexample] = field(default_factory=list)
    split: np.ndarray | None = None  # per box: the axis to split (-1: the widest scaled side)
    children: Children | None = None  # for some undecided boxes: their halves, already shrunk (see Children)


@dataclass
class Children:
    """What a decision showed on parts of undecided boxes: their two halves, shrunk to what is left undecided.

    A decision that looks at a grid of sub-boxes of each box (``certify.second_order``) knows more than
    "undecided": most sub-boxes are decided.  For the boxes in ``index`` it gives the two halves of the box
    along its split axis, each shrunk to the hull of its undecided sub-boxes (``keep`` False: the half has
    none), and the decided sub-boxes that lie in neither hull, as pieces: ``proved`` (with their lower
    bounds) and ``outside``.  The halves' hulls and the pieces tile the box exactly (their edges are the
    same floats), so the search replaces the box by them; a half that is all decided costs no evaluation.
    """

    index: np.ndarray  # (J,) rows of the batch
    lo: np.ndarray  # (J, 2, n) the shrunk halves
    hi: np.ndarray  # (J, 2, n)
    keep: np.ndarray  # (J, 2) bool: the half has undecided sub-boxes
    proved: np.ndarray  # (P, 2, n) decided pieces where c >= margin wherever h_theta >= level
    proved_bound: np.ndarray  # (P,)
    outside: np.ndarray  # (Q, 2, n) pieces outside {h_theta >= level}


@dataclass(frozen=True)
class Budget:
    """How much a search may spend: boxes evaluated, seconds, and boxes per decision call."""

    max_boxes: int = 2_000_000
    max_seconds: float = 60.0
    batch: int = 4096

    def validate(self) -> None:
        if isinstance(self.max_boxes, bool) or not isinstance(self.max_boxes, int) or self.max_boxes < 1:
            raise InputError(f"max_boxes must be a positive integer, got {self.max_boxes!r}")
        if isinstance(self.max_seconds, bool) or not isinstance(self.max_seconds, (int, float)) \
                or not self.max_seconds > 0:
            raise InputError(f"max_seconds must be positive, got {self.max_seconds!r}")
        if isinstance(self.batch, bool) or not isinstance(self.batch, int) or self.batch < 1:
            raise InputError(f"batch must be a positive integer, got {self.batch!r}")


@dataclass(frozen=True)
class Region:
    """The box a search covers: [lo, hi], the axes it may split (``free``) and its first grid of boxes."""

    lo: np.ndarray
    hi: np.ndarray
    free: np.ndarray
    initial_splits: object = None  # None (about ``initial_target`` boxes), an int per free axis, or one per state
    initial_target: int = 1024

    @classmethod
    def of(cls, lo, hi, free=None, initial_splits=None, initial_target: int = 1024) -> Region:
        lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
        free = np.ones(lo.size, dtype=bool) if free is None else np.asarray(free, dtype=bool)
        return cls(lo, hi, free, initial_splits, initial_target)

    def volume_of(self, lo: np.ndarray, hi: np.ndarray) -> float:
        return float(np.sum(np.prod(np.where(self.free, hi - lo, 1.0), axis=1)))


@dataclass
class Search:
    """The outcome of a branch-and-bound run."""

    evaluated: int = 0
    max_depth: int = 0
    proved: list = field(default_factory=list)
    outside: list = field(default_factory=list)
    undecided: list = field(default_factory=list)
    bounds: list = field(default_factory=list)
    counterexamples: list = field(default_factory=list)
    seconds: float = 0.0
    stopped_by: str = ""


def stack_boxes(chunks: list, n: int) -> np.ndarray:
    return np.concatenate(chunks) if chunks else np.zeros((0, 2, n))


def boxes_volume(boxes: np.ndarray, free: np.ndarray) -> float:
    if len(boxes) == 0:
        return 0.0
    return float(np.sum(np.prod(np.where(free, boxes[:, 1] - boxes[:, 0], 1.0), axis=1)))


def box_list(boxes: np.ndarray) -> list[dict]:
    return [{"lo": [float(v) for v in bx[0]], "hi": [float(v) for v in bx[1]]} for bx in boxes[:MAX_LISTED_BOXES]]


def _split_counts(region: Region) -> list[int]:
    n, free, splits = region.lo.size, region.free, region.initial_splits
    if splits is None:
        # About ``initial_target`` boxes to start: one batch that sees the whole box at once.
        per = max(1, int(math.ceil(region.initial_target ** (1.0 / max(int(free.sum()), 1)))))
        return [per if f else 1 for f in free]
    if isinstance(splits, (int, np.integer)) and not isinstance(splits, bool):
        return [int(splits) if f else 1 for f in free]
    try:
        given = [int(s) for s in splits]
    except (TypeError, ValueError):
        raise InputError(f"initial_splits must be an integer or one integer per state, got {splits!r}") from None
    if len(given) != n:
        raise InputError(f"initial_splits needs one count per state ({n}), got {len(given)}")
    return [s if f else 1 for s, f in zip(given, free)]


def initial_boxes(region: Region) -> tuple[np.ndarray, np.ndarray]:
    """A regular grid of boxes over the region (edges exactly lo and hi)."""
    lo, hi, n = region.lo, region.hi, region.lo.size
    splits = _split_counts(region)
    if any(s < 1 for s in splits) or math.prod(splits) > 10_000_000:
        raise InputError("initial_splits must be positive and give at most 10^7 boxes")
    edges = [np.linspace(lo[i], hi[i], splits[i] + 1) for i in range(n)]
    edges = [np.concatenate([[lo[i]], e[1:-1], [hi[i]]]) for i, e in enumerate(edges)]
    idx = np.stack(np.meshgrid(*[np.arange(s) for s in splits], indexing="ij"), axis=-1).reshape(-1, n)
    blo = np.stack([edges[i][idx[:, i]] for i in range(n)], axis=1)
    bhi = np.stack([edges[i][idx[:, i] + 1] for i in range(n)], axis=1)
    return blo, bhi


def _take(queue: deque, take: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The oldest ``take`` boxes of the queue (lo, hi, depth), cutting a queued batch where needed."""
    parts, got = [], 0
    while queue and got < take:
        a, b, d = queue.popleft()
        if got + len(a) > take:
            cut = take - got
            queue.appendleft((a[cut:], b[cut:], d[cut:]))
            a, b, d = a[:cut], b[:cut], d[:cut]
        parts.append((a, b, d))
        got += len(a)
    return tuple(np.concatenate([p[k] for p in parts]) for k in range(3))


def _split(region: Region, ra, rb, rd, choice, out: Search) -> tuple | None:
    """Halve the undecided boxes along the decision's axis (or the widest scaled side); too thin: undecided."""
    width = np.where(region.free, region.hi - region.lo, 1.0)
    rel = np.where(region.free, (rb - ra) / width, -1.0)
    rows = np.arange(len(ra))
    axis = np.argmax(rel, axis=1)
    thin = rel[rows, axis] < MIN_REL_WIDTH
    if choice is not None:
        # The decision's choice, where it names a free axis that is not too thin to split.
        usable = (choice >= 0) & (rel[rows, np.maximum(choice, 0)] >= MIN_REL_WIDTH)
        axis = np.where(usable, choice, axis)
    if thin.any():
        # Splitting no longer changes the floats: these boxes stay undecided.
        out.undecided.append(np.stack([ra[thin], rb[thin]], axis=1))
        ra, rb, rd, axis = ra[~thin], rb[~thin], rd[~thin], axis[~thin]
    if not len(ra):
        return None
    rows = np.arange(len(ra))
    cut = 0.5 * (ra[rows, axis] + rb[rows, axis])
    left_hi = rb.copy()
    left_hi[rows, axis] = cut
    right_lo = ra.copy()
    right_lo[rows, axis] = cut
    return np.concatenate([ra, right_lo]), np.concatenate([left_hi, rb]), np.concatenate([rd + 1, rd + 1])


def _take_children(region: Region, ch: Children, depth: np.ndarray, out: Search) -> tuple:
    """Record the children's decided pieces; return their kept halves (lo, hi, depth) to queue.

    A half too thin to split further stays undecided (as ``_split`` leaves such boxes).
    """
    if len(ch.proved):
        out.proved.append(ch.proved)
        out.bounds.append(ch.proved_bound)
    if len(ch.outside):
        out.outside.append(ch.outside)
    lo, hi = ch.lo[ch.keep], ch.hi[ch.keep]
    d = np.broadcast_to(depth[ch.index][:, None], ch.keep.shape)[ch.keep] + 1
    width = np.where(region.free, region.hi - region.lo, 1.0)
    rel = np.max(np.where(region.free, (hi - lo) / width, -1.0), axis=1) if len(lo) else np.zeros(0)
    thin = rel < MIN_REL_WIDTH
    if thin.any():
        out.undecided.append(np.stack([lo[thin], hi[thin]], axis=1))
    return lo[~thin], hi[~thin], d[~thin]


def _record(out: Search, a, b, dec: Decision) -> None:
    if dec.proved.any():
        out.proved.append(np.stack([a[dec.proved], b[dec.proved]], axis=1))
        if dec.bound is not None:
            out.bounds.append(dec.bound[dec.proved])
    if dec.outside.any():
        out.outside.append(np.stack([a[dec.outside], b[dec.outside]], axis=1))


def branch_and_bound(
    decide: Callable[[np.ndarray, np.ndarray], Decision],
    region: Region,
    budget: Budget,
    progress: Callable[[float, str], None] | None = None,
    label: str = "proof",
    boxes: tuple[np.ndarray, np.ndarray] | None = None,
) -> Search:
    """Split boxes of the region (along its free axes) until each is proved or outside, or the budget ends.

    ``boxes`` (lo, hi): the first boxes, instead of the region's own grid (``initial_boxes``); they must tile the
    part of the region to decide.  The region still scales the split rule and the progress.
    """
    start = time.perf_counter()
    blo, bhi = initial_boxes(region) if boxes is None else (np.asarray(boxes[0], dtype=float),
                                                              np.asarray(boxes[1], dtype=float))
    total_volume = region.volume_of(blo, bhi)
    queue: deque = deque([(blo, bhi, np.zeros(len(blo), dtype=int))])
    queued, decided_volume, out = len(blo), 0.0, Search()
    while queue:
        if out.evaluated >= budget.max_boxes:
            out.stopped_by = "max_boxes"
            break
        if time.perf_counter() - start > budget.max_seconds:
            out.stopped_by = "max_seconds"
            break
        a, b, d = _take(queue, min(budget.batch, budget.max_boxes - out.evaluated))
        queued -= len(a)
        dec = decide(a, b)
        out.evaluated += len(a)
        out.max_depth = max(out.max_depth, int(d.max()))
        _record(out, a, b, dec)
        done = dec.proved | dec.outside
        decided_volume += region.volume_of(a[done], b[done])
        if dec.counterexamples:
            out.counterexamples = dec.counterexamples
            out.undecided.append(np.stack([a[~done], b[~done]], axis=1))
            out.stopped_by = "counterexample"
            break
        rest = ~done
        if dec.children is not None and len(dec.children.index):
            rest[dec.children.index] = False
            kids = _take_children(region, dec.children, d, out)
            decided_volume += region.volume_of(a[dec.children.index], b[dec.children.index]) \
                - region.volume_of(kids[0], kids[1])
            if len(kids[0]):
                queue.append(kids)
                queued += len(kids[0])
        if rest.any():
            halves = _split(region, a[rest], b[rest], d[rest], None if dec.split is None else dec.split[rest], out)
            if halves is not None:
                queue.append(halves)
                queued += len(halves[0])
        if progress is not None:
            progress(decided_volume / total_volume, f"{label}: {out.evaluated} boxes, {queued} queued")
    for a, b, _ in queue:
        out.undecided.append(np.stack([a, b], axis=1))
    out.seconds = time.perf_counter() - start
    return out
