"""The numpydoc "Examples" of the public functions a researcher calls run as doctests.

Each module listed must hold examples, and every example must give the output it shows
(calibrate_stereo recovers a known baseline, cavity_areas a known area, register_rigid a known
rotation, the NACA geometry its closed forms).
"""
import doctest
import importlib

import pytest

MODULES = ["cavilib.calibration", "cavilib.silhouette", "cavilib.foil", "cavilib.summary"]


@pytest.mark.parametrize("name", MODULES)
def test_examples(name):
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0, f"{name} has no Examples"
    assert result.failed == 0
