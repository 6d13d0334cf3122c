"""Root conftest: pin the SIMD level before numpy or cv2 is imported (see cavilib/simd.py).

It applies to pytest itself and to the notebook kernels nbval starts, so a test gives the same
numbers on machines with and without AVX-512.
"""
import sys

if "numpy" not in sys.modules and "cv2" not in sys.modules:
    from cavilib import simd

    simd.apply()
