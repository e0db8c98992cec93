"""Build script: compiles every Cython kernel in granstoch/_core.

Optimisation flags are always on; OpenMP is used when the compiler accepts
``-fopenmp`` (set ``GRANSTOCH_NO_OPENMP=1`` to build without it).
"""
import glob
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile

import numpy as np
from Cython.Build import cythonize
from setuptools import Extension, setup


def _compiler():
    """The C compiler setuptools will call: $CC, else Python's configured CC."""
    cc = os.environ.get("CC") or (sysconfig.get_config_var("CC") or "cc")
    return cc.split()[0]


def _openmp_flags():
    if os.environ.get("GRANSTOCH_NO_OPENMP") or sys.platform == "win32":
        return [], []
    cc = _compiler()
    if shutil.which(cc) is None:
        return [], []
    src = "#include <omp.h>\nint main(void){return omp_get_max_threads() > 0 ? 0 : 1;}\n"
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "t.c")
        with open(path, "w") as fh:
            fh.write(src)
        try:
            subprocess.run([cc, "-fopenmp", path, "-o", os.path.join(tmp, "t")],
                           check=True, capture_output=True)
        except (OSError, subprocess.CalledProcessError):
            return [], []
    return ["-fopenmp"], ["-fopenmp"]


def _accepted(flags):
    """The subset of ``flags`` the C compiler accepts (each tried on an empty file)."""
    cc = _compiler()
    if shutil.which(cc) is None:
        return []
    ok = []
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "t.c")
        with open(path, "w") as fh:
            fh.write("int main(void){return 0;}\n")
        for f in flags:
            try:
                subprocess.run([cc, "-Werror", f, "-c", path, "-o", os.path.join(tmp, "t.o")],
                               check=True, capture_output=True)
            except (OSError, subprocess.CalledProcessError):
                continue
            ok.append(f)
    return ok


omp_c, omp_l = _openmp_flags()
# -fopenmp-simd: the "omp simd" loops of the pair kernels vectorise even without OpenMP;
# -ffp-contract=off: no FMA contraction in the vector clones, so that every ISA gives the
# bits of the plain x86-64 build.
compile_args = ["-O3", "-fno-math-errno", "-ffp-contract=off"] + omp_c
if sys.platform != "win32":
    compile_args.append("-fopenmp-simd")
# Tuning only (no ISA change, so the wheel still runs on any x86-64): GCC's generic tuning
# loads the neighbours of a vectorised pair loop element by element; the hardware gathers
# and 512-bit vectors of the AVX-512 clone are faster (measured on a Sapphire Rapids class
# Xeon: force evaluation 85 -> 54 us per 21930 pairs; benchmarks/README.md).
if os.environ.get("GRANSTOCH_GENERIC_TUNING") is None and not sys.platform.startswith("win"):
    compile_args += _accepted(["-mtune-ctrl=use_gather_2parts,use_gather_4parts,use_gather",
                               "-mprefer-vector-width=512"])
extensions = [
    Extension(
        "granstoch._core." + os.path.splitext(os.path.basename(p))[0],
        [p],
        # the plain-C kernels (engine_kernels.h) sit beside the .pyx
        include_dirs=[np.get_include(), os.path.join("granstoch", "_core")],
        depends=sorted(glob.glob(os.path.join("granstoch", "_core", "*.h"))),
        extra_compile_args=compile_args,
        extra_link_args=omp_l,
        define_macros=[("NPY_NO_DEPRECATED_API", "NPY_1_7_API_VERSION")],
    )
    for p in sorted(glob.glob(os.path.join("granstoch", "_core", "*.pyx")))
]

setup(
    ext_modules=cythonize(
        extensions,
        compiler_directives={
            "language_level": 3,
            "boundscheck": False,
            "wraparound": False,
            "cdivision": True,
            "initializedcheck": False,
        },
    ),
)
