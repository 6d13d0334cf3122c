"""The Examples sections of the public functions a researcher calls run as written."""
import doctest
import importlib

import pytest

MODULES = ["cavilib.rp", "cavilib.rp_fit", "cavilib.features", "cavilib.summary"]


@pytest.mark.parametrize("name", MODULES)
def test_examples(name):
    mod = importlib.import_module(name)
    res = doctest.testmod(mod, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert res.failed == 0
    if name in ("cavilib.rp", "cavilib.features"):
        assert res.attempted > 0           # the module has examples (rp.solve, fit_R0, ...)
