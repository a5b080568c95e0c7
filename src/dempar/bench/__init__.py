"""dempar's benchmarks: ``python -m dempar.bench`` (see ``--help``).

The scaling benchmark reproduces the study's Table 3 (seconds per method and
thread count) and Table 4 (speed-up against each method's own 1-thread time) on
the ``settle`` scene, under one protocol:

1. Build the bed once and advance a warm-up so it is packed (docs/benchmarks.md).
2. For every (repeat, method, thread count): copy the warmed state, evaluate its
   forces (untimed, so that every row starts from the same evaluated state and
   times exactly ``steps`` velocity-Verlet steps), then time ``ParticleSystem.step``
   with ``time.perf_counter``.  The kernels' own phase clocks give the force phase
   (pair loop and accumulation) and the neighbour phase separately.
3. Check that every row did the same work: contacts per particle and kinetic
   energy at the end must agree across rows.
4. Report medians over repeats (min and max kept), mark thread counts above the
   physical cores as oversubscribed, and never read those as scaling.

Beside the measurement it prints a schedule model (:func:`dempar.schedule.speedup_bound`),
optionally LAMMPS on the same scene (``--peer lammps``), the memory a run needs
(measured in a fresh subprocess, ``--memory``), and the study's own tables and
claims (``--paper``).

Modules
-------
``scaling``   the measurement (returns one JSON-ready dict)
``report``    tables (Markdown, CSV, JSON), the study's tables and its checks
``plots``     figures from the JSON alone: ``plots.plots(json_path, outdir)``
``machine``   CPU, cores, OpenMP runtime and binding, compiler, version, git commit
``memory``    the peak-RSS worker run in a subprocess
``accuracy``  (if present) the accuracy sub-command, ``python -m dempar.bench accuracy``
"""

from .report import load, write_outputs
from .scaling import ScalingConfig, run_scaling

# Figures: ``from dempar.bench.plots import plots; plots("scaling.json", "figs/")``
# (not imported here, so that measuring never loads matplotlib).

__all__ = ["ScalingConfig", "run_scaling", "write_outputs", "load"]
