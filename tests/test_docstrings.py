"""Every docstring example in the package runs as written (doctest)."""

import doctest
import importlib
import pkgutil

import pytest

import oscar_torchrl

MODULES = sorted(
    name
    for _, name, _ in pkgutil.walk_packages(oscar_torchrl.__path__, "oscar_torchrl.")
    if not name.endswith("__main__")
)


def test_the_documented_modules_have_examples():
    examples = {
        name
        for name in MODULES
        if any(t.examples for t in doctest.DocTestFinder().find(importlib.import_module(name)))
    }
    assert {
        "oscar_torchrl.objectives.oscar",
        "oscar_torchrl.transforms",
        "oscar_torchrl.data.buffers",
    } <= examples


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples_run(name):
    result = doctest.testmod(
        importlib.import_module(name), optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE
    )
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples failed in {name}"
