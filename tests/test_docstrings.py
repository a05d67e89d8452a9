"""Every public function and class of the library has a docstring, and the docstrings' examples run (python-control
keeps the same rule in control/tests/docstrings_test.py)."""

import doctest
import importlib
import inspect
import pkgutil

import pytest

import nsomo_cosim

MODULES = sorted(m.name for m in pkgutil.walk_packages(nsomo_cosim.__path__, "nsomo_cosim."))


@pytest.mark.parametrize("name", MODULES)
def test_public_names_have_docstrings(name):
    mod = importlib.import_module(name)
    missing = [k for k in getattr(mod, "__all__", []) if (inspect.isfunction(getattr(mod, k, None)) or
                                                          inspect.isclass(getattr(mod, k, None)))
               and not inspect.getdoc(getattr(mod, k))]
    assert not missing, f"{name}: {missing} have no docstring"


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples_run(name):
    """Every module's numpydoc examples run and give what they show (a module without one passes)."""
    mod = importlib.import_module(name)
    r = doctest.testmod(mod, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert r.failed == 0, r
    if name in ("nsomo_cosim.observers", "nsomo_cosim.scoring", "nsomo_cosim.detector_eval", "nsomo_cosim.master"):
        assert r.attempted > 0, f"{name} lost its examples"
