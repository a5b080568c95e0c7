"""What a benchmark ran on: CPU, cores, OpenMP runtime and binding, build, version.

Everything here is read, never guessed: a field that cannot be found is None.
"""

from __future__ import annotations

import os
import platform
import re
import shutil
import subprocess
import sys
from pathlib import Path

#: environment variables that change how the OpenMP runtime places and waits
OMP_ENV = ("OMP_NUM_THREADS", "OMP_PROC_BIND", "OMP_PLACES", "OMP_WAIT_POLICY",
           "OMP_DYNAMIC", "GOMP_CPU_AFFINITY", "GOMP_SPINCOUNT", "KMP_AFFINITY",
           "KMP_BLOCKTIME")


def _lscpu() -> dict[str, str]:
    if not shutil.which("lscpu"):
        return {}
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=10,
                             env={**os.environ, "LC_ALL": "C"}).stdout
    except (OSError, subprocess.TimeoutExpired):
        return {}
    info = {}
    for line in out.splitlines():
        if ":" in line:
            key, val = line.split(":", 1)
            info[key.strip()] = val.strip()
    return info


def cpu_model() -> str | None:
    """The CPU's model name from /proc/cpuinfo (lscpu as fallback)."""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return _lscpu().get("Model name") or platform.processor() or None


def openmp_runtime() -> dict:
    """Which OpenMP runtime library this process has loaded (after importing the kernels).

    Reads /proc/self/maps for libgomp (GCC), libomp (LLVM) or libiomp5 (Intel).
    """
    from dempar.build import kernels as _kernels  # loads the runtime

    libs = set()
    try:
        with open("/proc/self/maps") as fh:
            for line in fh:
                parts = line.split()
                if len(parts) >= 6 and re.search(r"lib(gomp|omp|iomp5)[.-]", parts[-1]):
                    libs.add(parts[-1])
    except OSError:
        pass
    name = None
    for lib in sorted(libs):
        base = os.path.basename(lib)
        if "gomp" in base:
            name = "libgomp (GNU)"
        elif "iomp" in base:
            name = "libiomp5 (Intel)"
        elif "omp" in base:
            name = "libomp (LLVM)"
    return {"runtime": name, "libraries": sorted(libs),
            "openmp_version": _kernels.openmp_version() or None,
            "max_threads": int(_kernels.max_threads()),
            "env": {k: os.environ.get(k) for k in OMP_ENV},
            "thread_binding": os.environ.get("OMP_PROC_BIND") or "unset (runtime default: threads not bound)",
            "places": os.environ.get("OMP_PLACES") or "unset"}


def machine_info() -> dict:
    """CPU model, core counts, memory, OS, OpenMP runtime and binding."""
    from dempar import threads

    ls = _lscpu()
    mem = None
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemTotal:"):
                    mem = int(line.split()[1]) * 1024
                    break
    except OSError:
        pass
    try:
        load = list(os.getloadavg())
    except OSError:
        load = None
    return {
        "cpu_model": cpu_model(),
        "physical_cores": threads.physical_cores(),
        "logical_cpus": os.cpu_count(),
        "usable_cores": threads.usable_cores(),
        "threads_per_core": _int(ls.get("Thread(s) per core")),
        "sockets": _int(ls.get("Socket(s)")),
        "numa_nodes": _int(ls.get("NUMA node(s)")),
        "l3_cache": ls.get("L3 cache"),
        "hypervisor": ls.get("Hypervisor vendor"),
        "memory_bytes": mem,
        "os": platform.platform(),
        "load_average_start": load,
        "openmp": openmp_runtime(),
    }


def _int(text: str | None) -> int | None:
    try:
        return int(text) if text is not None else None
    except ValueError:
        return None


def software_info() -> dict:
    """dempar version, git commit (when run from a checkout), kernels build, Python, numpy."""
    import numpy

    import dempar
    from dempar import build

    commit, dirty = git_commit(Path(dempar.__file__).resolve().parent)
    return {"dempar": dempar.__version__, "git_commit": commit, "git_dirty": dirty,
            "kernels": build.name,
            "python": sys.version.split()[0], "numpy": numpy.__version__,
            "package_path": str(Path(dempar.__file__).resolve().parent)}


def git_commit(where: Path) -> tuple[str | None, bool | None]:
    """(HEAD commit, whether the tree has uncommitted changes) or (None, None)."""
    if not shutil.which("git"):
        return None, None
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=where, capture_output=True,
                              text=True, timeout=10)
        if head.returncode != 0:
            return None, None
        # dirty: HEAD is not the code that ran.  A tracked file changed outside the
        # documentation (results being written, notes edited beside a run do not
        # change what ran), or a file of the package itself (``where``) that git
        # does not track yet
        tracked = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no",
                                  "--", ":/", ":!/docs", ":!/*.md"],
                                 cwd=where, capture_output=True, text=True, timeout=30)
        untracked = subprocess.run(["git", "status", "--porcelain", "--untracked-files=all",
                                    "--", "."], cwd=where, capture_output=True, text=True,
                                   timeout=30)
        if tracked.returncode != 0 or untracked.returncode != 0:
            return head.stdout.strip(), None
        dirty = bool(tracked.stdout.strip()) or any(
            line.startswith("??") and line.rstrip().endswith((".py", ".pyx", ".pxd", ".h"))
            for line in untracked.stdout.splitlines())
        return head.stdout.strip(), dirty
    except (OSError, subprocess.TimeoutExpired):
        return None, None


def machine_slug(info: dict | None = None) -> str:
    """A short folder name for a machine, e.g. ``amd-epyc-2core``."""
    info = info or {"cpu_model": cpu_model(), "physical_cores": None}
    model = (info.get("cpu_model") or "unknown-cpu").lower()
    model = re.sub(r"\(r\)|\(tm\)|\bcpu\b|\bprocessor\b|@.*$|\d+-core", " ", model)
    words = re.findall(r"[a-z0-9]+", model)[:4]
    cores = info.get("physical_cores")
    if cores is None:
        from dempar import threads
        cores = threads.physical_cores()
    return "-".join(words + [f"{cores}core"])
