"""One SIMD level for numpy, OpenCV and OpenBLAS, so that two x86-64 machines give the same bits.

numpy's ufuncs, OpenCV's kernels (and the Intel IPP inside it) and OpenBLAS each pick their code
path at import time from the CPU's features. An AVX-512 machine and an AVX2 machine therefore
round some results differently in the last bit (``exp``, ``sin``, blurs, resizes, matrix
products). A twin rendered from the same seed then differs by a grey level in a few pixels, a
thresholded blob gains or loses a pixel, and a tracking count moves by one: measured here, the
same commit gave 2 identity switches in 64 tracks with AVX-512 and 1 without.

:func:`pinned_env` returns the environment variables that cap all three at x86-64-v3 (AVX2, FMA),
which every x86-64 machine of the last decade has. They must be set before numpy or cv2 is
imported, so they are applied to the processes cavilib starts (notebook kernels through the
kernelspec and :func:`cavilib.chain.run_chain`, pytest through the root ``conftest.py``), not to
a running interpreter. ``CAVILIB_SIMD=native`` in the environment turns the pinning off.

This module imports neither numpy nor cv2.

Run ``python -m cavilib.simd`` to print the ``--env NAME VALUE`` arguments for
``python -m ipykernel install``.
"""
from __future__ import annotations

import os
import platform
import sys

__all__ = ["PINNED", "pinned_env", "applies", "apply"]

# numpy >= 2.0 feature groups above x86-64-v3; disabling one the CPU lacks is a no-op
_NUMPY_OFF = "X86_V4,AVX512_ICL,AVX512_SPR,AVX512F,AVX512_SKX,AVX512_CLX,AVX512_CNL"
# OpenCV's own names (cv2.getCPUFeaturesLine spells them with a hyphen) and the CPU flags each
# needs: OpenCV warns on stderr about disabling a feature the CPU lacks, so only those it has
_OPENCV_GROUPS = {
    "AVX512-COMMON": {"avx512f", "avx512cd"},
    "AVX512-SKX": {"avx512f", "avx512cd", "avx512bw", "avx512dq", "avx512vl"},
    "AVX512-CLX": {"avx512f", "avx512bw", "avx512_vnni"},
    "AVX512-CNL": {"avx512f", "avx512ifma", "avx512vbmi"},
    "AVX512-ICL": {"avx512f", "avx512_vbmi2", "avx512_bitalg", "avx512_vpopcntdq"},
}

PINNED = {
    "NPY_DISABLE_CPU_FEATURES": _NUMPY_OFF,
    "OPENCV_CPU_DISABLE": "",        # filled from the CPU's flags by pinned_env
    "OPENCV_IPP": "avx2",            # IPP's own dispatch, capped at AVX2
    "OPENBLAS_CORETYPE": "Haswell",  # the AVX2/FMA kernels, on Intel and AMD alike
}


def _cpu_flags() -> set:
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="ignore") as fh:
            for line in fh:
                if line.startswith("flags"):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def _cpu_has_avx2() -> bool:
    flags = _cpu_flags()
    return "avx2" in flags and "fma" in flags


def applies(environ: dict | None = None) -> bool:
    """True where the pinning is used: x86-64 Linux with AVX2 and FMA, unless ``CAVILIB_SIMD=native``."""
    environ = os.environ if environ is None else environ
    if environ.get("CAVILIB_SIMD", "").lower() == "native":
        return False
    return platform.machine().lower() in ("x86_64", "amd64") and _cpu_has_avx2()


def pinned_env(environ: dict | None = None) -> dict:
    """The variables to add to a child process's environment (empty where they do not apply)."""
    if not applies(environ):
        return {}
    flags = _cpu_flags()
    env = dict(PINNED)
    off = [name for name, need in _OPENCV_GROUPS.items() if need <= flags]
    if off:
        env["OPENCV_CPU_DISABLE"] = ",".join(off)
    else:
        del env["OPENCV_CPU_DISABLE"]
    return env


def apply(environ: dict | None = None) -> dict:
    """Set the pinned variables in ``os.environ`` (for child processes); returns what was set.

    Call it before starting kernels or worker processes. It has no effect on numpy or cv2 already
    imported in this interpreter.
    """
    env = pinned_env(environ)
    os.environ.update(env)
    return env


def _main() -> int:
    args = []
    for k, v in pinned_env().items():
        args += ["--env", k, v]  # no spaces in the values: the shell splits on them
    sys.stdout.write(" ".join(args) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
