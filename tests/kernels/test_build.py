"""The two compiled builds of the kernels (dempar.build): same bits, and the right one runs.

The AVX2 build must be a speed choice only.  Each run below goes to a fresh
interpreter with DEMPAR_KERNELS set, so the portable and the AVX2 module really
execute; the trajectories (positions, velocities, spins, forces after the run)
must agree bit for bit.  A build that let the compiler fuse multiply-adds
(-mfma) differs in the last bits within a few steps and fails this.
"""

import os
import subprocess
import sys

import pytest

import dempar
from dempar import build

RUN = r"""
import hashlib, sys
import numpy as np
import dempar, dempar.build as b
print("build", b.name)
scenes = {
    "settle": lambda: dempar.settle(8, 5),
    "settle-friction": lambda: dempar.settle(8, 5, friction=True),
    "poly-friction": lambda: dempar.random_dense(300, seed=5, friction=0.4, skin=0.1),
}
runs = [(m, 1) for m in dempar.METHODS] + [(m, 2) for m in ("full-list", "hybrid", "multicolour", "private")]
for name, make in scenes.items():
    for method, threads in runs:
        s = make()
        s.step(150, method, threads)
        h = hashlib.sha256()
        for a in (s.positions, s.velocities, s.angular_velocities, s.forces):
            if a is not None:
                h.update(np.ascontiguousarray(a).tobytes())
        print(name, method, threads, h.hexdigest())
"""


def run_with(choice: str) -> list[str]:
    env = dict(os.environ, DEMPAR_KERNELS=choice)
    out = subprocess.run([sys.executable, "-c", RUN], env=env, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr
    return out.stdout.splitlines()


def avx2_available() -> bool:
    return build._portable.cpu_has_avx2() and build._avx2_module() is not None


needs_avx2 = pytest.mark.skipif(not avx2_available(),
                                reason="no AVX2 build here (CPU without AVX2, or not built)")


@needs_avx2
def test_avx2_and_portable_builds_give_the_same_bits():
    """The AVX2 and the portable builds give the same trajectories bit for bit, every
    method."""
    portable, avx2 = run_with("portable"), run_with("avx2")
    assert portable[0] == "build portable" and avx2[0] == "build avx2"
    assert len(portable) == len(avx2) == 1 + 3 * (len(dempar.METHODS) + 4)
    assert portable[1:] == avx2[1:]


@needs_avx2
def test_auto_picks_avx2_where_the_cpu_has_it():
    """DEMPAR_KERNELS=auto picks the AVX2 build where the CPU has AVX2."""
    assert build.select("auto")[0] == "avx2"
    assert build.select("auto")[1].built_for_avx2()


def test_portable_choice_is_the_base_module():
    """The portable choice is the base module, built without AVX2 (or native)."""
    name, mod = build.select("portable")
    assert mod is build._portable and name in ("portable", "native")
    # a portable build runs on any x86-64: it must not itself need AVX2
    assert name == "native" or not mod.built_for_avx2()


def test_unknown_choice_is_refused_with_the_variable_named():
    """An unknown DEMPAR_KERNELS is refused, naming the variable, in Python and at import."""
    with pytest.raises(ValueError, match="DEMPAR_KERNELS.*'sse9'"):
        build.select("sse9")
    env = dict(os.environ, DEMPAR_KERNELS="sse9")
    out = subprocess.run([sys.executable, "-c", "import dempar"], env=env, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode != 0 and "DEMPAR_KERNELS must be one of" in out.stderr


def test_system_runs_on_the_selected_build():
    """A system's engine comes from the selected build."""
    s = dempar.settle(4, 2)
    assert type(s.engine).__module__ == build.kernels.__name__


def test_build_info_names_the_running_build():
    """build_info() names the running build and its compiler flags."""
    info = dempar.build_info()
    assert info["kernels"] == build.name
    assert info["openmp_enabled"] == dempar.openmp_enabled()
    expected = info["avx2_cflags"] if build.name == "avx2" else info["cflags"]
    assert info["running_cflags"] == expected
