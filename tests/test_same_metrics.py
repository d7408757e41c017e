"""benchmarks/same_metrics.py: two trees' runs compared cell for cell, timings aside."""

import importlib.util
import json
from pathlib import Path

_SCRIPT = Path(__file__).parents[1] / "benchmarks" / "same_metrics.py"
_spec = importlib.util.spec_from_file_location("same_metrics", _SCRIPT)
same_metrics = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(same_metrics)


def write_run(root, name, q_data="1.5", steps_per_s="30.1", column="q_data", wall=10.0):
    job = root / name
    job.mkdir(parents=True)
    (job / "metrics.csv").write_text(
        f"step,kind,{column},normalized_score,steps_per_s\n50,train,{q_data},,{steps_per_s}\n50,eval,,2.3,\n"
    )
    (job / "summary.json").write_text(json.dumps({"final_normalized_score": 2.3, "wall_time_s": wall}))


def test_the_same_run_with_other_timings_is_identical_and_one_cell_is_not(tmp_path, capsys):
    write_run(tmp_path / "a", "oscar")
    write_run(tmp_path / "b", "oscar", steps_per_s="12.0", wall=99.0)
    assert same_metrics.main([str(tmp_path / "a"), str(tmp_path / "b")]) == 0
    assert "oscar: identical" in capsys.readouterr().out
    write_run(tmp_path / "c", "oscar", q_data="1.5000001")
    assert same_metrics.main([str(tmp_path / "a"), str(tmp_path / "c")]) == 1
    assert "step 50 train q_data: 1.5 != 1.5000001" in capsys.readouterr().out


def test_a_renamed_column_is_compared_under_its_new_name_and_a_missing_job_fails(tmp_path, capsys):
    write_run(tmp_path / "a", "oscar", column="q_ood")
    write_run(tmp_path / "b", "oscar", column="q_conservative")
    assert same_metrics.main([str(tmp_path / "a"), str(tmp_path / "b")]) == 1
    assert (
        same_metrics.main([str(tmp_path / "a"), str(tmp_path / "b"), "--rename", "q_ood=q_conservative"]) == 0
    )
    write_run(tmp_path / "b", "cql")
    assert (
        same_metrics.main([str(tmp_path / "a"), str(tmp_path / "b"), "--rename", "q_ood=q_conservative"]) == 1
    )
    assert "cql: in " in capsys.readouterr().out


def test_a_column_the_newer_tree_adds_is_left_out_only_when_named(tmp_path, capsys):
    write_run(tmp_path / "a", "oscar")
    write_run(tmp_path / "b", "oscar")
    (tmp_path / "b" / "oscar" / "metrics.csv").write_text(
        "step,kind,q_data,q_bias,normalized_score,steps_per_s\n50,train,1.5,,,30.1\n50,eval,,-0.2,2.3,\n"
    )
    assert same_metrics.main([str(tmp_path / "a"), str(tmp_path / "b")]) == 1
    assert "step 50 eval q_bias: None != -0.2" in capsys.readouterr().out
    assert same_metrics.main([str(tmp_path / "a"), str(tmp_path / "b"), "--added", "q_bias"]) == 0


def test_a_column_the_newer_tree_drops_is_left_out_only_where_it_held_no_value(tmp_path, capsys):
    write_run(tmp_path / "a", "sac-n", column="beta", q_data="0.0")
    (tmp_path / "a" / "sac-n" / "summary.json").write_text(
        json.dumps({"final_normalized_score": 2.3, "beta": 0.0, "with_lagrange": False, "ood_alpha": None})
    )
    write_run(tmp_path / "b", "sac-n", column="q_other", q_data="")
    dirs = [str(tmp_path / "a"), str(tmp_path / "b")]
    assert same_metrics.main(dirs) == 1
    assert "step 50 train beta: 0.0 != None" in capsys.readouterr().out
    assert same_metrics.main([*dirs, "--dropped", "beta", "--dropped", "with_lagrange"]) == 0
    write_run(tmp_path / "c", "sac-n", column="beta", q_data="0.5")  # a value that is lost
    assert same_metrics.main([str(tmp_path / "c"), dirs[1], "--dropped", "beta"]) == 1
    assert "step 50 train beta: 0.5 != None" in capsys.readouterr().out
    # where B writes the column it is compared as any other
    assert same_metrics.main([str(tmp_path / "c"), str(tmp_path / "a"), "--dropped", "beta"]) == 1
    assert "step 50 train beta: 0.5 != 0.0" in capsys.readouterr().out
