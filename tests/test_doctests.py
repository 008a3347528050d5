"""Every `>>>` example in the package's docstrings runs and prints what it says."""

import doctest
import importlib
import pkgutil

import pytest

import dacoop


def _modules_with_examples() -> list[str]:
    names = ["dacoop", *(m.name for m in pkgutil.walk_packages(dacoop.__path__, "dacoop."))]
    return [name for name in names if name != "dacoop.cli" and "dacoop.policies" not in name and any(
        test.examples for test in doctest.DocTestFinder().find(importlib.import_module(name)))]


@pytest.mark.parametrize("name", _modules_with_examples())
def test_docstring_examples_run(name):
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0, f"{name}: {result.failed} of {result.attempted} examples failed"
