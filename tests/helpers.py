"""What several test modules share: paths, comparisons, small systems, the peer policy.

Imports only numpy and pytest at the top, so that tests of modules loaded without
dempar's compiled kernels (tests/physics/test_lammps.py) can use it.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

#: the repository root and the tests' reference data
ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"
EXAMPLES = ROOT / "examples"

#: set to 1 (CI does) to make a missing LAMMPS peer a failure instead of a skip
REQUIRE_PEERS = "DEMPAR_REQUIRE_PEERS"


def peers_required() -> bool:
    """Whether this run must have the LAMMPS peer (``DEMPAR_REQUIRE_PEERS=1``)."""
    return os.environ.get(REQUIRE_PEERS, "").strip() not in ("", "0")


def peer_missing(why: str) -> None:
    """Skip the calling test because LAMMPS is not usable, saying why; a failure
    instead when the run requires the peer (CI), so that a broken install cannot
    turn the cross-checks into skips."""
    if peers_required():
        pytest.fail(f"LAMMPS not usable and {REQUIRE_PEERS}=1: {why}", pytrace=False)
    pytest.skip(f"LAMMPS not usable: {why}")


def max_rel_err(a, b):
    """Largest absolute difference of ``a`` and ``b`` over the largest magnitude of ``b``."""
    scale = max(np.abs(b).max(), 1e-300)
    return np.abs(a - b).max() / scale


def resealed(path, dest, change):
    """A copy of checkpoint ``path`` with ``change(meta, arrays)`` applied and the
    checksum recomputed: what a tool that rewrites checkpoints could leave."""
    from dempar.output import _digest

    arrays = {k: v for k, v in np.load(path).items()}
    meta = json.loads(arrays["meta"].tobytes())
    change(meta, arrays)
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    arrays.pop("checksum")
    arrays["checksum"] = np.frombuffer(_digest(arrays).encode(), dtype=np.uint8)
    np.savez(dest, **arrays)
    return dest


def contact_model():
    """The settle law, kn = 2000 and gamma_n = 50, frictionless."""
    from dempar import ContactModel

    return ContactModel(2000.0, 50.0)


def make(**kw):
    """Two unit spheres 0.1 apart above a floor at z = 0; ``kw`` replaces any argument."""
    from dempar import Box, ParticleSystem, Walls

    args = dict(positions=[[0.5, 0.5, 0.5], [1.6, 0.5, 0.5]], radii=[0.5, 0.5],
                masses=[1.0, 1.0], box=Box(z=Walls(lo=0.0)), contact=contact_model(), dt=0.001)
    args.update(kw)
    pos = args.pop("positions")
    rad = args.pop("radii")
    return ParticleSystem(pos, rad, **args)


def failed_pair():
    """Two spheres driven into each other until a step fails with an overlap."""
    from dempar import ContactModel, ParticleSystem, SimulationError

    s = ParticleSystem([[0, 0, 0], [1.05, 0, 0]], 0.5, 1.0, [[3, 0, 0], [-3, 0, 0]],
                       contact=ContactModel(kn=10.0, gamma_n=0.0), dt=1e-2)
    with pytest.raises(SimulationError) as e:
        s.step(100, threads=1)
    assert e.value.reason == "overlap"
    return s


def survives(code: str) -> None:
    """Run ``code`` in a fresh interpreter: a memory error in the kernels fails the test,
    not the test run."""
    r = subprocess.run([sys.executable, "-X", "faulthandler", "-c", code],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr[-3000:]
