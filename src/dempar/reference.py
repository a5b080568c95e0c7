"""Plain numpy reference forces: all pairs, minimum image, no cells, no threads.

Independent of the kernels' neighbour lists and orderings, so every method can be
checked against it.  O(N^2) memory and time: for tests on a few thousand
particles at most.
"""

from __future__ import annotations

import numpy as np

from .system import ParticleSystem, Periodic, _contact_law, _pair_meff


def forces(system: ParticleSystem) -> tuple[np.ndarray, np.ndarray | None]:
    """(forces (N, 3), torques (N, 3) or None) of the current state, caller order.

    Same law as the kernels (LAMMPS gran/hooke or gran/hertz, fix wall/gran, gravity,
    fixed spheres as fix freeze's m_eff).
    """
    x, v, r, m = system.positions, system.velocities, system.radii, system.masses
    c = system.contact
    w = system.angular_velocities
    n = x.shape[0]
    f = np.zeros((n, 3))
    tq = np.zeros((n, 3)) if w is not None else None
    if n >= 2:
        i, j = np.triu_indices(n, 1)
        d = x[i] - x[j]
        for a, ax in enumerate(system.box.axes):
            if isinstance(ax, Periodic):
                L = ax.hi - ax.lo
                d[:, a] -= L * np.round(d[:, a] / L)
        rsq = np.einsum("ij,ij->i", d, d)
        radsum = r[i] + r[j]
        touch = (rsq < radsum**2) & (rsq > 0)
        i, j, d, rsq, radsum = i[touch], j[touch], d[touch], rsq[touch], radsum[touch]
        rr = np.sqrt(rsq)
        meff = _pair_meff(m, system.fixed if system.fixed.any() else None, i, j)
        wr = None if w is None else (r[i, None] * w[i] + r[j, None] * w[j]) / rr[:, None]
        fp, fsv = _contact_law(c, d, radsum, v[i] - v[j], meff, wr, r[i] * r[j] / radsum)
        if w is not None:
            tor = np.cross(d, fsv) / rr[:, None]
            np.add.at(tq, i, -r[i, None] * tor)
            np.add.at(tq, j, -r[j, None] * tor)
        np.add.at(f, i, fp)
        np.add.at(f, j, -fp)
    for a, ax in enumerate(system.box.axes):
        if isinstance(ax, Periodic) or (ax.lo is None and ax.hi is None):
            continue
        del1 = x[:, a] - ax.lo if ax.lo is not None else np.full(n, np.inf)
        del2 = ax.hi - x[:, a] if ax.hi is not None else np.full(n, np.inf)
        dd = np.where(del1 < del2, del1, -del2)
        k = np.flatnonzero((dd * dd <= r * r) & (dd != 0))
        dd = dd[k]
        e = np.zeros((k.size, 3))
        e[:, a] = dd
        rr = np.abs(dd)
        wr = None if w is None else r[k, None] * w[k] / rr[:, None]
        fw, fsv = _contact_law(c, e, r[k], v[k], m[k], wr, r[k])
        if w is not None:
            tq[k] -= r[k, None] * np.cross(e, fsv) / rr[:, None]
        f[k] += fw
    f += m[:, None] * system.gravity[None, :]
    return f, tq
