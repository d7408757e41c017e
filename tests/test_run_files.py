"""The run dir's schema (run_files.py): the checkpoint record's round trip, the names, the columns."""

import hashlib

import pytest
import torch

from oscar_torchrl import run_files
from oscar_torchrl.atomic import atomic_path, partial_writes, remove_partial_writes
from oscar_torchrl.manifold import StateVAE
from oscar_torchrl.train.algorithms.oscar import (
    VAE_COLUMNS,
    VAE_ROWS,
    vae_checkpoint_fields,
    vae_from_checkpoint,
)
from oscar_torchrl.train.run_dir.checkpoint import Checkpoint, CheckpointDir, load_checkpoint
from oscar_torchrl.train.run_dir.recording import MetricsRecorder

# the payload's keys as every checkpoint so far has them on disk: a resume reads older files
PAYLOAD_KEYS = {
    "step", "loss", "optimizer", "vae", "vae_config", "ood_seed", "sampler", "rng_torch", "rng_cuda",
    "scalars", "sums", "counts", "elapsed_s",
}  # fmt: skip


def record(vae=None, **changes):
    """A checkpoint record; with ``vae``, OSCAR's (its algorithm_state holds the VAE and D_ood's seed)."""
    fields = dict(
        step=60,
        loss={"w": torch.ones(2)},
        optimizer={"state": {}, "param_groups": []},
        algorithm_state={} if vae is None else {**vae_checkpoint_fields(vae), "ood_seed": 10_007},
        sampler=None,
        rng_torch=torch.get_rng_state(),
        rng_cuda=None,
        last_return=12.5,
        last_score=3.0,
        best_score=4.0,
        last_log_step=30,
        sums={"loss_actor": 1.5},
        counts={"loss_actor": 3},
        elapsed_s=7.0,
    )
    return Checkpoint(**{**fields, **changes})


def test_a_checkpoint_round_trips_through_disk_with_the_keys_it_always_had(tmp_path):
    torch.manual_seed(0)
    vae = StateVAE(6, hidden=(8, 8)).eval()
    written = record(vae)
    assert set(written.to_payload()) == PAYLOAD_KEYS  # OSCAR's: the keys every OSCAR checkpoint had
    assert set(record().to_payload()) == PAYLOAD_KEYS - {"vae", "vae_config", "ood_seed"}  # a baseline's
    path = CheckpointDir(tmp_path).save(written.to_payload(), written.step)
    assert path.name == run_files.checkpoint_name(60) == "step_000000060.pt"
    read = Checkpoint.from_payload(load_checkpoint(path))
    assert (read.step, read.algorithm_state["ood_seed"], read.last_log_step, read.sums, read.counts) == (
        60,
        10_007,
        30,
        {"loss_actor": 1.5},
        {"loss_actor": 3},
    )
    assert set(read.algorithm_state) == {"vae", "vae_config", "ood_seed"}
    rebuilt = vae_from_checkpoint(read.algorithm_state, "cpu")
    states = torch.randn(4, 6)
    torch.testing.assert_close(rebuilt(states), vae(states), rtol=0, atol=0)
    assert not rebuilt.training


def test_a_checkpoint_written_before_the_prioritized_sampler_still_reads():
    payload = record().to_payload()
    del payload["sampler"]
    read = Checkpoint.from_payload(payload)
    assert read.sampler is None and read.algorithm_state == {} and vae_from_checkpoint({}, "cpu") is None
    # a baseline's checkpoint of the versions that stored vae = None for every algorithm
    old = {**payload, "vae": None, "vae_config": None, "ood_seed": 10_007}
    assert vae_from_checkpoint(Checkpoint.from_payload(old).algorithm_state, "cpu") is None


def test_checkpoint_names_and_their_partial_writes_have_one_pattern(tmp_path):
    assert run_files.checkpoint_step(run_files.checkpoint_name(1234)) == 1234
    assert run_files.checkpoint_step("step_12.pt.tmp") is None
    target = tmp_path / run_files.checkpoint_name(5)
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        left = tmp
        assert partial_writes(tmp_path, run_files.CHECKPOINT_NAMES) == [tmp]
        raise RuntimeError  # atomic_path removes its file; a kill would leave it
    assert not left.exists() and not target.exists()
    (tmp_path / f".{target.name}.abc.tmp").write_bytes(b"half")  # what a kill leaves
    (tmp_path / ".metrics.csv.abc.tmp").write_bytes(b"other")
    remove_partial_writes(tmp_path, run_files.CHECKPOINT_NAMES)
    assert sorted(p.name for p in tmp_path.iterdir()) == [".metrics.csv.abc.tmp"]


COLUMNS = run_files.metric_columns(
    ["loss_qvalue", "q_data", "q_conservative", "q_gap", "beta"], ["q_bias"], VAE_COLUMNS
)


def test_metrics_columns_are_read_by_name(tmp_path):
    assert COLUMNS[:2] == list(run_files.KEY_COLUMNS)
    assert COLUMNS[-4:] == [run_files.STEPS_PER_S, *VAE_COLUMNS]
    recorder = MetricsRecorder(tmp_path / run_files.METRICS, COLUMNS)
    recorder.record(10, VAE_ROWS, {"vae_loss": 1.0})
    recorder.record(20, run_files.TRAIN, {"beta": 5.0, run_files.STEPS_PER_S: 100.0})
    recorder.record(20, run_files.EVAL, dict(zip(run_files.EVAL_COLUMNS, (1.0, 0.0, 2.0))))
    assert [r["kind"] for r in run_files.read_metrics(recorder.path)] == ["vae", "train", "eval"]
    (evaluation,) = run_files.read_metrics(recorder.path, kinds=(run_files.EVAL,))
    assert (evaluation["step"], evaluation["normalized_score"]) == ("20", "2")
    assert run_files.read_metrics(tmp_path / "missing.csv") == []


def test_a_run_dir_written_under_the_old_diagnostic_names_reads_under_the_new(tmp_path):
    """q_ood and conservative_gap (before the rename) read as q_conservative and q_gap: in the report's
    and the benchmarks' reads, and in a resumed run's interval sums and its rewritten metrics.csv."""
    old = tmp_path / "metrics.csv"
    old.write_text(
        "step,kind,q_data,q_ood,conservative_gap,normalized_score\n50,train,2.0,1.5,0.5,\n60,eval,,,,3.0\n"
    )
    (row,) = run_files.read_metrics(old, kinds=(run_files.TRAIN,))
    assert row["q_conservative"] == "1.5" and row["q_gap"] == "0.5" and "q_ood" not in row
    payload = record(sums={"q_ood": 3.0, "q_data": 4.0}, counts={"q_ood": 2, "q_data": 2}).to_payload()
    resumed = Checkpoint.from_payload(payload)
    assert resumed.sums == {"q_conservative": 3.0, "q_data": 4.0} and resumed.counts["q_conservative"] == 2
    recorder = MetricsRecorder(old, COLUMNS)
    recorder.truncate_after(50)  # what a resume does: the old file rewritten under today's header
    header = old.read_text().splitlines()[0].split(",")
    assert header == COLUMNS and "q_ood" not in header
    assert recorder.rows()[0]["q_conservative"] == "1.5"
    for old_name, new_name in run_files.RENAMED_METRICS.items():
        assert new_name in COLUMNS and old_name not in COLUMNS


def test_a_resumed_run_keeps_the_columns_an_earlier_version_wrote(tmp_path):
    """A metrics.csv under an earlier, wider header (every algorithm's columns) keeps its extra
    columns and their values, and each row appended reads under the file's header."""
    path = tmp_path / "metrics.csv"
    path.write_text("step,kind,q_data,q_alien,normalized_score\n50,train,2.0,7.0,\n60,eval,,,3.0\n")
    recorder = MetricsRecorder(path, COLUMNS)
    assert recorder.columns == [*COLUMNS, "q_alien"]
    recorder.truncate_after(60)
    recorder.record(70, run_files.TRAIN, {"beta": 5.0})
    rows = run_files.read_metrics(path)
    assert [(r["step"], r["q_alien"], r["beta"], r["normalized_score"]) for r in rows] == [
        ("50", "7.0", "", ""), ("60", "", "", "3.0"), ("70", "", "5", ""),
    ]  # fmt: skip
    with pytest.raises(KeyError, match="unknown metric"):
        recorder.record(80, run_files.TRAIN, {"q_other": 1.0})
    recorder.clear()  # a fresh attempt: the run's own columns only
    assert path.read_text().splitlines() == [",".join(COLUMNS)]


def test_file_sha256_reads_a_file_of_several_blocks_whole(tmp_path):
    from oscar_torchrl.data.hdf5 import file_sha256

    data = bytes(range(256)) * (3 * 4096 + 1)  # 3 MiB and 256 bytes: four 1 MiB reads
    (tmp_path / "big.bin").write_bytes(data)
    assert file_sha256(tmp_path / "big.bin") == hashlib.sha256(data).hexdigest()


def test_another_files_checksum_is_its_own_error_naming_both_digests(tmp_path):
    from oscar_torchrl.data import ChecksumMismatch, D4RLFormatError
    from oscar_torchrl.data.hdf5 import check_sha256, file_sha256

    path = tmp_path / "d.hdf5"
    path.write_bytes(b"not the file")
    sha256sums = "fd611b728e7fda802b450bbdbe84ef6e625e2a0b4df4dae2eff07e5442fdcc53"  # printf ... | sha256sum
    assert file_sha256(path) == sha256sums
    check_sha256(path, file_sha256(path).upper())  # the right one, in any case
    with pytest.raises(
        ChecksumMismatch, match=f"its sha256 is {file_sha256(path)}, not dataset.sha256=00"
    ) as err:
        check_sha256(path, "00" * 32)
    assert not isinstance(err.value, D4RLFormatError)  # the file may be a valid D4RL file: it is another one
