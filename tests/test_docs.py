"""docs/configuration.md's key table names keys that the run configs have."""

import re
from pathlib import Path

import pytest
from conftest import for_algo

from oscar_torchrl.train.algorithms import ALGORITHMS

CONFIGURATION = Path(__file__).resolve().parents[1] / "docs" / "configuration.md"


def table_keys() -> list[str]:
    """The keys in the first column of the doc's key table, values (``=a|b``) cut off."""
    rows = [line for line in CONFIGURATION.read_text().splitlines() if line.startswith("| `")]
    keys = []
    for row in rows:
        first_cell = re.split(r"(?<!\\)\|", row)[1]
        keys += [token.split("=")[0] for token in re.findall(r"`([^`]+)`", first_cell)]
    return [key for key in keys if "*" not in key]


def algorithms_with(key: str) -> list[str]:
    return [name for name in ALGORITHMS if for_algo(name, [key])]


def test_the_table_is_found():
    assert {"dataset.source", "loss.beta", "ood.alpha", "td3bc.alpha", "lock_wait_s"} <= set(table_keys())


@pytest.mark.parametrize("key", table_keys())
def test_each_key_in_the_table_is_in_some_algorithms_run_config(key):
    assert algorithms_with(key), f"docs/configuration.md names {key!r}, which no algorithm's run config has"


def test_a_key_of_no_algorithm_is_caught():
    assert algorithms_with("cql.next_state_actions") == []
    assert algorithms_with("loss.next_state_actions") == ["cql"]
