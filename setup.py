"""Build dempar's OpenMP kernels.

Environment switches (read at build time):

* ``DEMPAR_NATIVE=1``      add ``-march=native`` (fast, not portable to other CPUs);
  the AVX2 build below is then not made (the native one already uses what the CPU has).
* ``DEMPAR_BOUNDSCHECK=1`` compile the kernels with Cython bounds checks (debugging).
* ``DEMPAR_SANITIZE=address,undefined`` compile and link the kernels with these
  gcc/clang sanitizers (debugging; .ci/sanitize builds and runs the tests so, see
  docs/development.md "Sanitizers").  ``DEMPAR_SANITIZE=thread`` needs
  clang (``CC=clang``) and LLVM's OpenMP runtime, whose archer tool tells
  ThreadSanitizer what OpenMP synchronises; .ci/tsan builds and runs it so.
* ``DEMPAR_ALLOW_SERIAL=1`` build without OpenMP when the compiler has none; the
  package then reports ``openmp_enabled() == False`` and the benchmark refuses to
  print parallel timings.

The kernels are compiled twice from one source on x86-64: ``dempar._kernels`` for
the compiler's default target (portable) and ``dempar._kernels_avx2`` with
``-mavx2 -mno-fma``; ``dempar.build`` picks one at import from the CPU's features.
"""
import os
import platform
import shutil
import subprocess
import sys
import sysconfig
import tempfile
from pathlib import Path

import numpy as np
from Cython.Build import cythonize
from setuptools import Extension, setup

HERE = Path(__file__).parent


def _flag(name: str) -> bool:
    return os.environ.get(name, "").strip() not in ("", "0", "false", "no")


def _compiler() -> str:
    return os.environ.get("CC") or sysconfig.get_config_var("CC").split()[0] or "cc"


def _has_openmp(cc: str) -> bool:
    """Compile and link a tiny OpenMP program with ``-fopenmp``."""
    src = "#include <omp.h>\nint main(void){int n=0;\n#pragma omp parallel\n{n=omp_get_num_threads();}\nreturn n>0?0:1;}\n"
    with tempfile.TemporaryDirectory() as tmp:
        c = Path(tmp, "t.c")
        c.write_text(src)
        try:
            r = subprocess.run([cc, "-fopenmp", str(c), "-o", str(Path(tmp, "t"))],
                               capture_output=True, timeout=60)
        except (OSError, subprocess.TimeoutExpired):
            return False
        return r.returncode == 0


def _accepts(cc: str, flags: list[str]) -> bool:
    """Whether the compiler builds a tiny C file with these flags."""
    with tempfile.TemporaryDirectory() as tmp:
        c = Path(tmp, "t.c")
        c.write_text("int main(void){return 0;}\n")
        try:
            r = subprocess.run([cc, *flags, "-c", str(c), "-o", str(Path(tmp, "t.o"))],
                               capture_output=True, timeout=60)
        except (OSError, subprocess.TimeoutExpired):
            return False
        return r.returncode == 0


def _is_clang(cc: str) -> bool:
    try:
        r = subprocess.run([cc, "--version"], capture_output=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return b"clang" in r.stdout


cc = _compiler()
openmp = _has_openmp(cc) if shutil.which(cc) else False
if not openmp and not _flag("DEMPAR_ALLOW_SERIAL"):
    sys.exit(
        f"dempar: the C compiler '{cc}' cannot build OpenMP code (-fopenmp failed).\n"
        "dempar exists to measure parallel force loops, so it refuses a silent serial build.\n"
        "Install an OpenMP-capable compiler (gcc, or clang with libomp), or set\n"
        "DEMPAR_ALLOW_SERIAL=1 to build a serial package that reports itself as such."
    )

compile_args = ["-O3", "-fno-math-errno", "-fno-trapping-math"]
# The one translation unit holds a copy of the pair walk per friction tag, normal law,
# write rule and uniformity; past gcc's default unit and large-function growth limits
# the sink's write (put) stayed out of line in multicolour's frictional walk, +17.6%
# instructions there (bench/callgrind.py --method multicolour --friction).  Results are
# the same bits either way: inlining moves no rounding.
INLINE_BUDGET = ["--param", "inline-unit-growth=100", "--param", "large-function-insns=10000"]
if shutil.which(cc) is not None and not _is_clang(cc) and _accepts(cc, INLINE_BUDGET):
    compile_args += INLINE_BUDGET
if _flag("DEMPAR_NATIVE"):
    compile_args.append("-march=native")
link_args = []
sanitize = os.environ.get("DEMPAR_SANITIZE", "").strip()
if sanitize:
    sanitizers = sanitize.split(",")
    if not all(part.isalpha() for part in sanitizers):
        sys.exit(f"dempar: DEMPAR_SANITIZE must be a comma-separated list of sanitizer names "
                 f"(e.g. address,undefined), got {sanitize!r}")
    if "thread" in sanitizers and not _is_clang(cc):
        # libgomp is not instrumented: ThreadSanitizer would take every barrier for a race
        sys.exit(f"dempar: DEMPAR_SANITIZE=thread needs clang with libomp (CC=clang), not {cc!r}")
    # every undefined-behaviour report aborts, so a test run cannot pass over one
    san = [f"-fsanitize={sanitize}", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g"]
    compile_args += san
    link_args += san
if openmp:
    compile_args.append("-fopenmp")
    link_args.append("-fopenmp")

# AVX2 without FMA: four doubles per instruction where the portable build has two,
# and every operation rounded as there (no fused multiply-add), so both builds give
# the same bits and the choice between them is a matter of speed only
avx2_args = ["-mavx2", "-mno-fma"]
build_avx2 = (not _flag("DEMPAR_NATIVE") and platform.machine().lower() in ("x86_64", "amd64")
              and shutil.which(cc) is not None and _accepts(cc, avx2_args))
avx2_cflags = " ".join(compile_args + avx2_args) if build_avx2 else None

# Build facts the benchmark reports; written next to the sources so the wheel carries them.
Path(HERE, "src", "dempar", "_buildinfo.py").write_text(
    '"""Generated by setup.py: how the kernels were compiled."""\n'
    f"COMPILER = {cc!r}\nCFLAGS = {' '.join(compile_args)!r}\nOPENMP = {openmp!r}\n"
    f"AVX2_CFLAGS = {avx2_cflags!r}\n"
)

directives = {
    "language_level": 3,
    "boundscheck": _flag("DEMPAR_BOUNDSCHECK"),
    "wraparound": False,
    "cdivision": True,
    "initializedcheck": False,
}



# the parts that _kernels.pyx includes, and the OpenMP header: an edit to any of
# them rebuilds both modules
KERNEL_DEPENDS = sorted(str(p.relative_to(HERE)) for p in Path(HERE, "src", "dempar").glob("_kernels*.pxi"))
KERNEL_DEPENDS += ["src/dempar/_kernels.pyx", "src/dempar/_omp.h"]


def kernels(name: str, args: list[str]) -> Extension:
    return Extension(
        f"dempar.{name}",
        sources=[f"src/dempar/{name}.pyx"],
        depends=KERNEL_DEPENDS,
        include_dirs=[np.get_include(), "src/dempar"],
        extra_compile_args=args,
        extra_link_args=link_args,
        define_macros=[("NPY_NO_DEPRECATED_API", "NPY_1_7_API_VERSION")],
    )


exts = [kernels("_kernels", compile_args)]
if build_avx2:
    exts.append(kernels("_kernels_avx2", compile_args + avx2_args))

setup(ext_modules=cythonize(exts, compiler_directives=directives))
