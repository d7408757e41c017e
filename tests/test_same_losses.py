"""benchmarks/same_losses.py: two trees' losses compared bit for bit over a grid of options."""

import importlib.util
from pathlib import Path

import torch

_SCRIPT = Path(__file__).parents[1] / "benchmarks" / "same_losses.py"
_spec = importlib.util.spec_from_file_location("same_losses", _SCRIPT)
same_losses = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(same_losses)


def test_a_configurations_fingerprint_repeats_and_a_changed_weight_shows():
    first = same_losses.fingerprint("oscar", {"beta": 0.5})
    again = same_losses.fingerprint("oscar", {"beta": 0.5})
    assert first.keys() == again.keys() and all(torch.equal(first[k], again[k]) for k in first)
    assert {"forward/loss_conservative", "forward/priority", "conservative_loss/loss"} <= first.keys()
    assert any(key.startswith("grad/") for key in first)
    other = same_losses.fingerprint("oscar", {"beta": 0.5 + 1e-6})
    assert not torch.equal(first["forward/loss_conservative"], other["forward/loss_conservative"])


def test_the_grid_covers_each_loss_and_skips_what_is_refused():
    grid = list(same_losses.configurations())
    assert {name for name, _ in grid} == {"sacn", "oscar", "cqlh"}
    assert not any(kw.get("with_lagrange") and kw["beta"] == 0 for _, kw in grid)
    assert any(kw.get("next_state_actions") for _, kw in grid)


def save(path, values):
    torch.save({"results": {"oscar [('beta', 0.5)]": values}, "refused": []}, path)


def test_identical_files_pass_and_one_differing_bit_or_a_rename_is_named(tmp_path, capsys):
    x = torch.tensor([1.0, 2.0])
    save(tmp_path / "a.pt", {"forward/q_ood": x, "grad/w": x})
    save(tmp_path / "b.pt", {"forward/q_ood": x.clone(), "grad/w": x.clone()})
    assert same_losses.compare(tmp_path / "a.pt", tmp_path / "b.pt", {}) == 0
    assert "1 configurations identical bit for bit" in capsys.readouterr().out
    save(tmp_path / "c.pt", {"forward/q_ood": x, "grad/w": torch.nextafter(x, x + 1)})
    assert same_losses.compare(tmp_path / "a.pt", tmp_path / "c.pt", {}) == 1
    assert "differs in grad/w" in capsys.readouterr().out
    save(tmp_path / "d.pt", {"forward/q_conservative": x, "grad/w": x})
    assert same_losses.compare(tmp_path / "a.pt", tmp_path / "d.pt", {}) == 1
    assert same_losses.compare(tmp_path / "a.pt", tmp_path / "d.pt", {"q_ood": "q_conservative"}) == 0
