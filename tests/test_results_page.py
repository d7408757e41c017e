"""benchmarks/RESULTS.md's report blocks are what ``oscar-report`` prints over the kept run dirs.

Each heading that names its command, ``(`oscar-report <globs>`, as printed ...)``, is followed by
the report's output in the next fenced block; the run dirs are in benchmarks/runs/.
"""

import re

import pytest
from conftest import ROOT, run_report

RESULTS = ROOT / "benchmarks" / "RESULTS.md"
_HEADING = re.compile(r"^#+ .*\(`oscar-report ([^`]+)`, as printed", re.M)


def report_blocks() -> dict[str, list[str]]:
    """The globs of each such heading -> the lines of the fenced block after it."""
    text = RESULTS.read_text()
    blocks = {}
    for match in _HEADING.finditer(text):
        start = text.index("```\n", match.end()) + len("```\n")
        blocks[match.group(1)] = text[start : text.index("```\n", start)].splitlines()
    return blocks


def test_the_studies_blocks_are_found():
    assert {
        "benchmarks/runs/pairing-*",
        "benchmarks/runs/size-*",
        "benchmarks/runs/long-*-medium-replay-*",
    } <= set(report_blocks())


@pytest.mark.slow
@pytest.mark.parametrize(("globs", "block"), list(report_blocks().items()))
def test_the_block_is_what_the_report_prints(globs, block, tmp_path):
    run_dirs = sorted(path for pattern in globs.split() for path in ROOT.glob(pattern))
    assert run_dirs, f"no run dirs match {globs}"
    result = run_report(*run_dirs, "--out", tmp_path)
    assert result.returncode == 0, result.stderr[-2000:]
    printed = [line for line in result.stdout.splitlines() if not line.startswith("wrote ")]
    assert printed == block
