"""Which compiled build of the kernels this process runs.

setup.py compiles the kernels twice from one source on x86-64:
``dempar._kernels`` for the compiler's default target (portable to any x86-64)
and ``dempar._kernels_avx2`` with ``-mavx2 -mno-fma``.  The AVX2 build evaluates
the vectorised loops (the frictional contact law, the integration sweeps) four
doubles per instruction instead of two.  Neither build lets the compiler fuse a
multiply and an add or reorder a sum, and each operation used (add, multiply,
divide, square root, floor) is rounded exactly by IEEE 754 whatever the vector
width, so both give the same bits (``tests/kernels/test_build.py`` checks it on every
method) and the choice is a matter of speed only.

``DEMPAR_KERNELS`` chooses: ``auto`` (default: AVX2 where the CPU and OS have
it), ``portable`` or ``avx2``.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from types import ModuleType

from . import _kernels as _portable

CHOICES = ("auto", "portable", "avx2")

try:
    from . import _buildinfo
    _BUILDINFO = {k: getattr(_buildinfo, k, None)
                  for k in ("COMPILER", "CFLAGS", "OPENMP", "AVX2_CFLAGS")}
except ImportError:              # a build tree without setup.py's record
    _BUILDINFO = {}
# DEMPAR_NATIVE=1 compiles the base build for the build machine's CPU
_BASE = "native" if "-march=native" in (_BUILDINFO.get("CFLAGS") or "") else "portable"


def _avx2_module() -> ModuleType | None:
    try:
        from . import _kernels_avx2
    except ImportError:          # not built: not x86-64, DEMPAR_NATIVE, or a compiler without -mavx2
        return None
    return _kernels_avx2


def select(choice: str | None = None) -> tuple[str, ModuleType]:
    """(name, module) of the kernels build for ``choice`` (default: ``$DEMPAR_KERNELS`` or auto)."""
    if choice is None:
        choice = os.environ.get("DEMPAR_KERNELS", "auto").strip().lower() or "auto"
    if choice not in CHOICES:
        raise ValueError(f"DEMPAR_KERNELS must be one of {', '.join(CHOICES)}, got {choice!r}")
    if choice == "portable":
        return _BASE, _portable
    avx2 = _avx2_module() if _portable.cpu_has_avx2() else None
    if avx2 is not None:
        return "avx2", avx2
    if choice == "avx2":
        why = ("this CPU (or its OS) has no AVX2" if not _portable.cpu_has_avx2()
               else "dempar was built without its AVX2 kernels (not x86-64, DEMPAR_NATIVE=1, "
                    "or a compiler without -mavx2)")
        raise RuntimeError(f"DEMPAR_KERNELS=avx2 asked for the AVX2 kernels, but {why}")
    return _BASE, _portable


#: the build in use: "avx2", "portable" or "native" (a DEMPAR_NATIVE=1 build)
name, kernels = select()


def build_info() -> dict:
    """How the kernels were compiled and which build this process runs.

    Keys: ``compiler``, ``compiler_version`` (the first line of its ``--version``,
    or None where it is not on PATH), ``cflags`` and ``avx2_cflags`` (the two
    builds' flags; None where the AVX2 build was not made), ``kernels`` (the build
    in use: "avx2", "portable" or "native"), ``running_cflags`` (that build's
    flags), ``openmp_build`` (whether setup.py compiled with OpenMP) and
    ``openmp_enabled`` (whether the running kernels have it).  The benchmark JSON
    records this dict as its ``build``.
    """
    compiler = _BUILDINFO.get("COMPILER")
    version = None
    if compiler and shutil.which(compiler):
        try:
            out = subprocess.run([compiler, "--version"], capture_output=True, text=True,
                                 timeout=10).stdout
            version = out.splitlines()[0].strip() if out else None
        except (OSError, subprocess.TimeoutExpired):
            pass
    avx2_cflags = _BUILDINFO.get("AVX2_CFLAGS")
    cflags = _BUILDINFO.get("CFLAGS")
    return {"compiler": compiler, "compiler_version": version, "cflags": cflags,
            "avx2_cflags": avx2_cflags, "kernels": name,
            "running_cflags": avx2_cflags if name == "avx2" else cflags,
            "openmp_build": _BUILDINFO.get("OPENMP"),
            "openmp_enabled": bool(kernels.openmp_enabled())}
