"""Race-freedom from the real schedule, and the speed-up bound it allows.

The kernels cut the force loop into chunks (see the head of ``_kernels.pyx``).
``Engine.schedule`` replays a method's own chunk functions with a recording sink
and returns every force write: which location, from which chunk, in which phase
(colour), with which protection.  A schedule is race-free when, within a phase,
every location written from two or more chunks is written under one common kind
of mutual exclusion (all inside the critical section, or all atomic).  Chunks are
a finer unit than threads (several chunks may share a thread, never the reverse),
so a race-free chunk schedule is race-free for any thread count the runtime grants.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._checks import is_int, real
from .build import kernels as _kernels
from .methods import method_code
from .threads import MAX_THREADS
from .system import ParticleSystem

#: a recorded write's protection: the kernels' WriteMode codes
PLAIN, ATOMIC, LOCKED = (int(_kernels.WriteMode.PLAIN), int(_kernels.WriteMode.ATOM),
                         int(_kernels.WriteMode.LOCK))


@dataclass
class Conflicts:
    """Locations written by several chunks in one phase without common exclusion."""

    phase: np.ndarray
    loc: np.ndarray
    chunks: np.ndarray  # number of distinct chunks writing each conflicting location

    def __len__(self) -> int:
        return int(self.loc.size)

    def __bool__(self) -> bool:
        return self.loc.size > 0


def _count(name: str, value) -> int:
    if not is_int(value) or not 1 <= value <= MAX_THREADS:
        raise ValueError(f"{name} must be an integer in 1..{MAX_THREADS}, got {value!r}")
    return int(value)


def record(system: ParticleSystem, method: str, chunks: int) -> dict[str, np.ndarray]:
    """Every force write of ``method`` on ``chunks`` chunks for the current neighbour list."""
    code, chunks = method_code(method, racy_ok=True), _count("chunks", chunks)
    with system._lock:
        return system.engine.schedule(code, chunks)


def _events(events) -> tuple[np.ndarray, ...]:
    """The four columns of a write schedule as int64 arrays, checked.

    A hand-made schedule with a negative location or phase would fold two
    locations into one key, and a float column would be truncated: either
    could hide a race or invent one, so they are refused.
    """
    if not isinstance(events, dict):
        raise TypeError(f"events must be a dict of arrays loc, chunk, phase, mode, got {type(events).__name__}")
    cols = []
    for name in ("loc", "chunk", "phase", "mode"):
        if name not in events:
            raise ValueError(f"events: no {name!r} array (a schedule has loc, chunk, phase and mode)")
        a = np.asarray(events[name])
        if a.ndim != 1 or (a.size and a.dtype.kind not in "iub"):
            raise ValueError(f"events[{name!r}] must be a 1-D integer array, got "
                             f"shape {a.shape} of {a.dtype}")
        if a.size and a.dtype.kind == "u" and int(a.max()) >= 2**63:
            raise ValueError(f"events[{name!r}] must be < 2**63, got {int(a.max())}")
        a = a.astype(np.int64)
        if a.size and a.min() < 0:
            raise ValueError(f"events[{name!r}] must be >= 0, got {int(a.min())}")
        cols.append(a)
    if len({c.size for c in cols}) > 1:
        raise ValueError("events: loc, chunk, phase and mode must have one length, got "
                         + ", ".join(str(c.size) for c in cols))
    if cols[3].size and cols[3].max() > LOCKED:
        raise ValueError(f"events['mode'] must be {PLAIN} (plain), {ATOMIC} (atomic) or "
                         f"{LOCKED} (locked), got {int(cols[3].max())}")
    if cols[0].size and (int(cols[2].max()) + 1) * (int(cols[0].max()) + 1) >= 2**63:
        raise ValueError("events: phase and loc too large to key together "
                         f"(max phase {int(cols[2].max())}, max loc {int(cols[0].max())})")
    return tuple(cols)


def find_conflicts(events: dict[str, np.ndarray]) -> Conflicts:
    """Check a write schedule (arrays ``loc``, ``chunk``, ``phase``, ``mode``)."""
    loc, chunk, phase, mode = _events(events)
    if loc.size == 0:
        e = np.empty(0, dtype=np.int64)
        return Conflicts(e, e, e)
    width = int(loc.max()) + 1
    key = phase * width + loc
    order = np.lexsort((chunk, key))
    key, chunk, mode = key[order], chunk[order], mode[order]
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    cmin = np.minimum.reduceat(chunk, starts)
    cmax = np.maximum.reduceat(chunk, starts)
    mmin = np.minimum.reduceat(mode, starts)
    mmax = np.maximum.reduceat(mode, starts)
    # distinct chunks per group: count chunk changes inside the sorted group
    newchunk = np.r_[1, (chunk[1:] != chunk[:-1]).astype(np.int64)]
    newchunk[starts] = 1
    nchunks = np.add.reduceat(newchunk, starts)
    shared = cmin != cmax
    excluded = (mmin == mmax) & (mmin != PLAIN)
    bad = shared & ~excluded
    k = key[starts][bad]
    return Conflicts(phase=k // width, loc=k % width, chunks=nchunks[bad])


def check(system: ParticleSystem, method: str, chunks: int) -> Conflicts:
    """Conflicts of ``method`` on ``chunks`` chunks (empty when race-free)."""
    return find_conflicts(record(system, method, chunks))


def naive_colouring(system: ParticleSystem) -> dict[str, np.ndarray]:
    """Schedule of the scheme that races: 8 cell colours with the 13-neighbour half stencil.

    Each cell, run as its own chunk, handles its pairs with the 13 "upper" neighbour
    cells and itself, with action-reaction; cells of one parity colour run
    together.  ``find_conflicts`` must flag it (see docs/methods.md for why).
    """
    with system._lock:
        i, j, _, cell_of = system.engine.half_list()
        (nx, ny, nz), _, _ = system.engine.grid()
        stride = np.array(system.engine.cell_strides())
    nc = np.array([nx, ny, nz])
    p, q = cell_of[i], cell_of[j]

    def coords(c):
        return (c[:, None] // stride) % nc

    pc, qc = coords(p), coords(q)
    d = qc - pc
    d = np.where(d > 1, d - nc, d)
    d = np.where(d < -1, d + nc, d)
    upper = (d[:, 2] > 0) | ((d[:, 2] == 0) & (d[:, 1] > 0)) | \
        ((d[:, 2] == 0) & (d[:, 1] == 0) & (d[:, 0] >= 0))
    handler = np.where(upper, p, q)
    hc = coords(handler)
    colour = (hc[:, 0] % 2) + 2 * (hc[:, 1] % 2) + 4 * (hc[:, 2] % 2)
    loc = np.concatenate([i, j])
    return {"loc": loc, "chunk": np.concatenate([handler, handler]),
            "phase": np.concatenate([colour, colour]),
            "mode": np.zeros(loc.size, dtype=np.uint8)}


#: extra entry-units a touching entry costs: the contact law and its writes
#: (callgrind: ~46 instructions an entry, ~90 more a touching one); the kernels
#: balance their chunks with the same weight
TOUCH_COST = 2.0
#: entry-units one locked pair update holds the critical section: what the lock
#: adds per touching pair at 1 thread (uncontended), measured by bench/lock_cost.py
LOCK_COST = 4.0


def speedup_bound(system: ParticleSystem, method: str, threads: int,
                  lock_cost: float = LOCK_COST, touch_cost: float = TOUCH_COST) -> float:
    """Model: the pair-loop speed-up that load balance and serialised locks allow.

    Work is counted from a replay of the kernels' own chunks in the current
    state, in entry-units: an entry costs 1 (its distance test), a touching one
    ``touch_cost`` more, and a locked pair update ``lock_cost`` more, the time
    it holds the critical section.  Per phase the slowest chunk sets the time;
    a method's time is the sum over phases (colours are separated by barriers).
    Locked updates are serialised, so the time is also at least their total.
    The bound is the method's 1-thread work over that time.  It ignores memory
    bandwidth, lock contention and fork/join costs: it is a model of the
    schedule, not a prediction of seconds.
    """
    return speedup_bounds(system, method, [threads], lock_cost, touch_cost)[0]


def speedup_bounds(system: ParticleSystem, method: str, threads, lock_cost: float = LOCK_COST,
                   touch_cost: float = TOUCH_COST) -> list[float]:
    """:func:`speedup_bound` for each thread count of ``threads``, with one 1-thread replay."""
    code = method_code(method, racy_ok=True)
    if isinstance(threads, (str, bytes)) or not hasattr(threads, "__iter__"):
        raise ValueError(f"threads: expected a list of thread counts, got {threads!r}")
    ts = [_count("threads", t) for t in threads]
    for name, value in (("lock_cost", lock_cost), ("touch_cost", touch_cost)):
        if not real(name, value) >= 0:
            raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")

    def cost(w):
        return w[0] + touch_cost * w[1] + lock_cost * w[2]

    with system._lock:
        eng = system.engine
        total = float(cost(eng.work_counts(code, 1)).sum())
        if total == 0:
            return [1.0] * len(ts)
        out = []
        for t in ts:
            work = eng.work_counts(code, t)
            span = max(float(cost(work).max(axis=1).sum()), lock_cost * float(work[2].sum()))
            out.append(total / span)
    return out
