"""dempar: discrete element spheres with every OpenMP force-accumulation method side by side.

The force loop of a particle method parallelised with action-reaction has write
races.  dempar implements the ways of handling them (``METHODS``), proves each
race-free from its real schedule (:mod:`dempar.schedule`), and measures them
(``python -m dempar.bench``).

Quick start::

    import dempar
    bed = dempar.settle(nx=10, nz=10)          # 1,000 spheres above a floor
    bed.step(1000, method="multicolour", threads=2)
    print(bed.kinetic_energy(), bed.contacts())
"""

import importlib

from . import _affinity  # noqa: F401  (first: before the OpenMP runtime binds this thread)
from .build import build_info
from .build import kernels as _kernels
from .scenes import SIZES, random_dense, settle
from .errors import OverlapError, SimulationError
from .methods import METHODS, method_name
from .model import Box, ContactModel, Periodic, Walls
from .system import ParticleSystem
from .threads import resolve_threads

#: the submodules ``dempar.<name>`` gives without an import of its own (loaded on first use)
_SUBMODULES = ("bench", "cli", "lammps", "output", "reference", "run", "scenefile", "schedule")


def __getattr__(name: str):
    if name in _SUBMODULES:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module 'dempar' has no attribute {name!r}")


openmp_enabled = _kernels.openmp_enabled
openmp_version = _kernels.openmp_version

__version__ = "0.1.0"

__all__ = [
    "METHODS", "Box", "ContactModel", "OverlapError", "ParticleSystem", "Periodic", "SimulationError",
    "Walls", "SIZES", "build_info", "method_name", "openmp_enabled", "openmp_version", "random_dense",
    "resolve_threads", "settle", "__version__",
]
