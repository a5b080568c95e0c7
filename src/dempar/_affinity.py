"""The CPUs this process may run on, read before the OpenMP runtime loads.

With ``OMP_PROC_BIND`` set, libgomp binds the initial thread to its first place
when the kernels' module is loaded, so the affinity mask read afterwards holds
one CPU: default thread counts and the benchmark's core count would both say 1.
``dempar/__init__`` imports this module before anything that loads the kernels.
"""

from __future__ import annotations

import os

try:
    CPUS: frozenset[int] | None = frozenset(os.sched_getaffinity(0))
except (AttributeError, OSError):   # no affinity API on this platform
    CPUS = None
