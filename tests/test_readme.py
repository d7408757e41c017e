"""The README's TorchRL-loop snippet runs as written."""

import re
from pathlib import Path

from conftest import make_ted

from oscar_torchrl import save_d4rl_hdf5

README = Path(__file__).resolve().parents[1] / "README.md"


def readme_snippet():
    text = README.read_text()
    match = re.search(r"<!-- snippet:start -->\n```python\n(.*?)```\n<!-- snippet:end -->", text, re.S)
    assert match, "README lost its snippet markers"
    return match.group(1)


def test_snippet_is_at_most_40_lines():
    assert len(readme_snippet().strip().splitlines()) <= 40


def test_snippet_trains_on_a_d4rl_file(tmp_path, capsys):
    path = save_d4rl_hdf5(make_ted(n=300, obs_dim=6, act_dim=2), tmp_path / "tiny.hdf5")
    namespace = {}
    exec(compile(readme_snippet(), "README.md", "exec"), namespace)
    actor = namespace["train_oscar"](str(path), vae_steps=20, steps=3)
    assert "q_conservative" in capsys.readouterr().out
    import torch
    from tensordict import TensorDict

    out = actor(TensorDict({"observation": torch.randn(4, 6)}, [4]))
    assert out["action"].shape == (4, 2) and out["action"].abs().max() <= 1


def test_ci_runs_the_readmes_test_command():
    readme_commands = [
        line
        for line in README.read_text().splitlines()
        if "pytest" in line and line.startswith("python -m venv")
    ]
    ci = (README.parent / ".ci" / "run").read_text()
    assert len(readme_commands) == 1 and readme_commands[0] in ci.splitlines()
