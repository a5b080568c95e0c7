"""SHA-256 of reference trajectories, every method and thread count: a kernel
change that claims to leave behaviour alone must leave these bitwise unchanged.

    python tools/trajectory_hashes.py > before.txt   # on the old build
    python tools/trajectory_hashes.py > after.txt    # on the new build
    diff before.txt after.txt                        # empty: the same bits

Nine scenes cover the kernels' specialisations: Hooke with and without friction,
Hertz, uniform and mixed radii, periodic and walled axes, fixed spheres, and a
run with neighbour rebuilds and the cell re-sort.  Each runs 150 steps with every
deterministic method at 1, 2 and 3 threads (3 threads on a 2-core machine is
oversubscribed: that is fine here, only the bits are compared).  ``critical``,
``critical-boundary`` and ``atomic`` add a particle's forces in the order the
threads arrive, so their bits are compared on one thread only.
"""

from __future__ import annotations

import hashlib
import sys

import numpy as np

import dempar


def _hertz_bed():
    s = dempar.settle(8, 5, friction=True)
    cm = dempar.ContactModel(kn=2000.0, gamma_n=50.0, friction=0.5, gamma_t=25.0, law="hertz")
    return dempar.ParticleSystem(positions=s.positions, radii=s.radii, masses=s.masses,
                                 box=s.box, contact=cm, gravity=s.gravity, dt=s.dt)


def _fixed_bed():
    s = dempar.settle(8, 5, friction=True)
    z = s.positions[:, 2]
    s.fixed = z < np.quantile(z, 0.2)
    return s


def _walled_poly():
    return dempar.random_dense(300, seed=7, friction=0.4, skin=0.1, periodic=(True, False, False))


SCENES = {
    "settle": lambda: dempar.settle(8, 5),
    "settle-friction": lambda: dempar.settle(8, 5, friction=True),
    "poly-friction": lambda: dempar.random_dense(300, seed=5, friction=0.4, skin=0.1),
    "poly-frictionless": lambda: dempar.random_dense(300, seed=6, skin=0.1),
    "walled-poly": _walled_poly,
    "hertz-friction": _hertz_bed,
    "fixed-base": _fixed_bed,
    "settle-rebuilds": lambda: dempar.settle(8, 5, friction=True, skin=0.05),
    "settle-tall": lambda: dempar.settle(6, 12, seed=3),
}


#: methods whose sums depend on the order in which threads arrive
ARRIVAL_ORDER = ("critical", "critical-boundary", "atomic")


def digest(s) -> str:
    h = hashlib.sha256()
    for a in (s.positions, s.velocities, s.angular_velocities, s.forces):
        if a is not None:
            h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def main() -> int:
    print("kernels", dempar.build_info()["kernels"])
    for name, make in SCENES.items():
        for method in dempar.METHODS:
            for threads in ((1,) if method in ARRIVAL_ORDER else (1, 2, 3)):
                try:
                    s = make()
                except Exception as exc:  # a scene this build cannot make is reported, not hashed
                    print(name, "unavailable:", type(exc).__name__, exc)
                    break
                s.step(150, method, threads)
                print(name, method, threads, digest(s), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
