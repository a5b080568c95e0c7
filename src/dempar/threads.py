"""The one place that decides how many threads a call uses."""

from __future__ import annotations

import os
import re
import sys
import warnings

import numpy as np

from . import _affinity
from .build import kernels as _kernels


def usable_cores() -> int:
    """CPUs this process may run on (its affinity mask when dempar was imported, before
    an ``OMP_PROC_BIND`` binding narrowed the main thread's), at least 1."""
    if _affinity.CPUS:
        return len(_affinity.CPUS)
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def physical_cores() -> int:
    """Physical cores of the machine (falls back to logical CPUs when unknown)."""
    try:
        seen = set()
        with open("/proc/cpuinfo") as fh:
            phys = core = None
            for line in fh:
                if line.startswith("physical id"):
                    phys = line.split(":")[1].strip()
                elif line.startswith("core id"):
                    core = line.split(":")[1].strip()
                elif not line.strip():
                    if core is not None:
                        seen.add((phys, core))
                    phys = core = None
            if core is not None:
                seen.add((phys, core))
        if seen:
            return min(len(seen), usable_cores())
    except OSError:
        pass
    return usable_cores()


#: the most threads a kernel call takes (the kernels' per-thread tables, MAX_TEAM)
MAX_THREADS = _kernels.MAX_THREADS


def resolve_threads(threads: int | None) -> int:
    """Effective thread count for a kernel call.

    An explicit ``threads`` wins; else ``OMP_NUM_THREADS`` (first entry of a list);
    else the usable cores.  Zero or negative counts are an error.  Without OpenMP
    the answer is always 1.
    """
    if threads is None:
        full = os.environ.get("OMP_NUM_THREADS", "")
        if full.strip():
            # a list of ASCII integers, as the OpenMP runtime reads it ('2_0' is not 20
            # there, and '2,' or ',2' are refused rather than read as the default)
            if not re.fullmatch(r"\s*[+-]?[0-9]+\s*(,\s*[+-]?[0-9]+\s*)*", full):
                what = "an integer" if "," not in full else "a list of integers"
                raise ValueError(f"OMP_NUM_THREADS={full!r} is not {what}")
            threads = int(full.split(",")[0])
            if not 1 <= threads <= MAX_THREADS:
                raise ValueError(f"OMP_NUM_THREADS must be in 1..{MAX_THREADS}, got {threads}")
        else:
            threads = usable_cores()
    if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)):
        raise ValueError(f"threads must be an integer >= 1, got {threads!r}")
    threads = int(threads)
    if threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    if threads > MAX_THREADS:
        raise ValueError(f"threads must be <= {MAX_THREADS}, got {threads}")
    if not _kernels.openmp_enabled():
        return 1
    if threads > 1 and _kernels.forked_after_team():
        _warn_forked(threads)
        return 1
    return threads


_warned_fork = False


def _reset_fork_warning() -> None:
    # a grandchild is a process of its own, to be told once too
    global _warned_fork
    _warned_fork = False


os.register_at_fork(after_in_child=_reset_fork_warning)


def _warn_forked(threads: int) -> None:
    """Say once per process why a forked child runs on one thread."""
    global _warned_fork
    if not _warned_fork:
        _warned_fork = True
        warnings.warn(f"dempar: this process was forked after its parent ran threads; "
                      f"libgomp's thread team does not survive fork() and {threads} threads "
                      "would hang, so dempar runs on 1 thread here (results as with "
                      "threads=1).  For parallel workers use "
                      "multiprocessing.get_context('spawn')", RuntimeWarning,
                      stacklevel=_outside_package())


def _outside_package() -> int:
    """The stacklevel of the first caller outside dempar (the user's line)."""
    here = os.path.dirname(os.path.abspath(__file__))
    frame, level = sys._getframe(1), 1
    while frame is not None and os.path.abspath(frame.f_code.co_filename).startswith(here):
        frame, level = frame.f_back, level + 1
    return level
