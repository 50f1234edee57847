"""Run the docstring examples of every robozoo module, so they cannot drift from the code."""

import doctest
import importlib
import pkgutil

import pytest

import robozoo

SKIP = ("robozoo.recipes", "robozoo.hardware")


def _modules():
    for info in pkgutil.walk_packages(robozoo.__path__, "robozoo."):
        if not info.name.startswith(SKIP):
            yield info.name


@pytest.mark.parametrize("name", sorted(_modules()))
def test_doctests(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0, f"{result.failed} doctest(s) failed in {name}"
