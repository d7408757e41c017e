"""The environment the README installs: torchrl's C++ extension loads, so all of TorchRL works."""

import importlib


def test_torchrls_extension_loads_and_its_segment_trees_work():
    """torchrl._torchrl holds the segment trees behind prioritized replay; a torch that torchrl was
    not built against leaves it unloadable, and PrioritizedSampler unusable (pyproject.toml's pins)."""
    extension = importlib.import_module("torchrl._torchrl")
    tree = extension.SumSegmentTreeFp32(8)
    tree[3] = 2.0
    tree[5] = 1.0
    assert tree.query(0, 8) == 3.0
