"""Training: checkpoints, resume, validation metrics, the CLI, and DDP replicas on CPU."""

import json
import os
import socket
import subprocess
import sys

import numpy as np
import pytest
import torch

from gcnet.data.pair_folder import PairFolder, write_pair
from gcnet.model import get_config
from gcnet.model.checkpoint import load_checkpoint, load_model
from gcnet.train import TrainOptions, match_metrics, train

from test_model import _rigid, _room_corner

TINY = get_config("tiny", neighbor_limits=[12, 16, 16, 16], max_points=2500)


@pytest.fixture(scope="module")
def pairs(tmp_path_factory):
    root = tmp_path_factory.mktemp("pairs")
    for i in range(4):
        T = _rigid(10 + i)
        src = _room_corner(900, i)
        tgt = _room_corner(900, 50 + i) @ T[:3, :3].T + T[:3, 3]
        write_pair(root / f"p{i}", src, tgt, T)
    return root


def test_match_metrics_against_a_direct_count():
    """Descriptors = target-frame positions for half the source points, noise for the rest:
    the inlier ratio is then known."""
    rng = np.random.default_rng(0)
    tgt = rng.uniform(0, 1, (200, 3))
    src = tgt.copy()  # identity ground truth
    feats = np.vstack([src, tgt]).astype(np.float32)
    feats[:100] = rng.uniform(5, 6, (100, 3))  # the first 100 source points match nothing nearby
    out = {f"feats_{n}": torch.tensor(feats) for n in "hml"}
    batch = {"lengths": [torch.tensor([200, 200])], "points": [torch.tensor(np.vstack([src, tgt]), dtype=torch.float32)],
             "T_target_source": torch.eye(4)}
    metrics = match_metrics(out, batch, TINY.replace(eval_inlier_threshold=0.01), num_points=200)
    nearest = np.linalg.norm(feats[:100, None] - feats[None, 200:], axis=-1).argmin(1)
    expected_bad = np.mean(np.linalg.norm(src[:100] - tgt[nearest], axis=1) < 0.01)
    assert metrics["ir_h"] == pytest.approx((100 + 100 * expected_bad) / 200)
    assert metrics["fmr_h"] == 1.0


@pytest.mark.slow
def test_train_writes_checkpoints_history_and_resumes(pairs, tmp_path):
    data = PairFolder(pairs)
    options = TrainOptions(out_dir=tmp_path, epochs=1, steps_per_epoch=2, max_val_pairs=1, progress=False, seed=1)
    model = train(TINY.replace(neighbor_limits=None), data, data, options)
    state = load_checkpoint(tmp_path / "last.pt")
    assert state["epoch"] == 0 and len(state["history"]) == 1
    record = state["history"][0]
    assert record["steps"] == 2 and np.isfinite(record["train_loss"]) and 0 <= record["val_ir_h"] <= 1
    # Calibrated neighbour limits travel with the weights.
    limits = state["config"]["inputs"]["neighbor_limits"]
    assert limits is not None and len(limits) == TINY.inputs.num_levels
    assert load_model(tmp_path / "best.pt").config.inputs.neighbor_limits == limits
    for key, value in model.state_dict().items():
        torch.testing.assert_close(value, state["model"][key])
    assert (tmp_path / "curve.png").stat().st_size > 0
    assert json.loads((tmp_path / "history.json").read_text())[0]["epoch"] == 1

    resumed = train(TINY, data, None, TrainOptions(out_dir=tmp_path, epochs=2, steps_per_epoch=1, resume="auto",
                                                   progress=False))
    state = load_checkpoint(tmp_path / "last.pt")
    assert state["epoch"] == 1 and [h["epoch"] for h in state["history"]] == [1, 2]
    assert state["config"]["inputs"]["neighbor_limits"] == limits  # the checkpoint's config wins on resume
    assert resumed.config.inputs.neighbor_limits == limits


def test_train_rejects_bad_setups(pairs, tmp_path):
    with pytest.raises(ValueError, match="empty"):
        train(TINY, [], None, TrainOptions(out_dir=tmp_path, progress=False))
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="no CUDA device"):
            train(TINY, PairFolder(pairs), None, TrainOptions(out_dir=tmp_path, device="cuda", progress=False))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_ddp_two_cpu_processes_keep_identical_replicas(pairs, tmp_path):
    """torchrun, gloo backend, 2 processes, each on its own pairs: after the steps the
    parameters of both replicas must agree exactly (checked by all-gather in train)."""
    yaml_path = tmp_path / "tiny.yaml"
    TINY.save_yaml(yaml_path)
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_addr", "127.0.0.1",
           "--master_port", str(_free_port()), "-m", "gcnet", "train", "--data", str(pairs), "--config", str(yaml_path),
           "--epochs", "2", "--steps-per-epoch", "2", "--out", str(tmp_path / "run"), "--quiet", "--threads", "1"]
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    history = json.loads((tmp_path / "run" / "history.json").read_text())
    assert [h["world_size"] for h in history] == [2, 2]
    assert all(h["replica_spread"] == 0.0 and h["steps"] == 2 for h in history)
    # The replicas really trained (the weights moved from their initialisation).
    torch.manual_seed(0)
    trained = load_model(tmp_path / "run" / "last.pt")
    from gcnet.model import build_model

    fresh = build_model(TINY)
    moved = [not torch.equal(a, b) for a, b in zip(trained.state_dict().values(), fresh.state_dict().values())]
    assert any(moved)


# ------------------------------------------------------- the first hour (issue 17): gcnet train


def test_an_out_dir_holding_a_run_is_refused_and_left_as_it_was(pairs, tmp_path):
    (tmp_path / "history.json").write_text('[{"epoch": 7}]')
    (tmp_path / "last.pt").write_bytes(b"old")
    with pytest.raises(ValueError, match=r"already holds a training run \(last\.pt, history\.json\).*--resume auto"
                                         r".*--overwrite"):
        train(TINY, PairFolder(pairs), None, TrainOptions(out_dir=tmp_path, epochs=1, steps_per_epoch=1,
                                                          progress=False))
    assert (tmp_path / "history.json").read_text() == '[{"epoch": 7}]' and (tmp_path / "last.pt").read_bytes() == b"old"
    # resume="auto" with no last.pt to resume does not start over silently either.
    (tmp_path / "last.pt").unlink()
    with pytest.raises(ValueError, match="no last.pt to resume: replace it with --overwrite"):
        train(TINY, PairFolder(pairs), None, TrainOptions(out_dir=tmp_path, resume="auto", progress=False))
    assert (tmp_path / "history.json").read_text() == '[{"epoch": 7}]'


@pytest.mark.slow
def test_overwrite_replaces_the_run_and_each_epoch_is_one_line(pairs, tmp_path, caplog):
    """overwrite=True: the old files go (a stale best.pt must not pass for the new run's); the
    log holds one human line per epoch, its numbers the history's, and a last line naming the
    best checkpoint."""
    import re

    (tmp_path / "history.json").write_text('[{"epoch": 7}]')
    (tmp_path / "best.pt").write_bytes(b"stale")
    (tmp_path / "curve.png").write_bytes(b"stale")
    data = PairFolder(pairs)
    options = TrainOptions(out_dir=tmp_path, epochs=2, steps_per_epoch=1, max_val_pairs=1, progress=False,
                           overwrite=True)
    with caplog.at_level("INFO", logger="gcnet.train"):
        train(TINY, data, data, options)
    history = json.loads((tmp_path / "history.json").read_text())
    assert [h["epoch"] for h in history] == [1, 2]
    assert load_checkpoint(tmp_path / "best.pt")["epoch"] in (0, 1)
    lines = [r.getMessage() for r in caplog.records if r.name == "gcnet.train" and r.getMessage().startswith(
        ("epoch", "best"))]
    assert len(lines) == 3, lines
    for line, h in zip(lines, history):
        assert re.fullmatch(r"epoch \d/2: loss \d+\.\d{3}, val loss \d+\.\d{3}, val IR \d+\.\d %, "
                            r"val FMR \d+\.\d %, \d+\.\d s", line), line
        assert line.startswith(f"epoch {h['epoch']}/2: loss {h['train_loss']:.3f}, val loss {h['val_loss']:.3f}, "
                               f"val IR {100 * h['val_ir_h']:.1f} %, val FMR {100 * h['val_fmr_h']:.1f} %")
    best = max(history, key=lambda h: h["val_ir_h"])
    assert lines[2] == (f"best checkpoint: {tmp_path / 'best.pt'} (epoch {best['epoch']}, "
                        f"val IR {100 * best['val_ir_h']:.1f} %)")
    assert load_checkpoint(tmp_path / "best.pt")["epoch"] == best["epoch"] - 1


def test_epoch_line_without_validation_and_with_skipped_pairs():
    from gcnet.train import best_line, epoch_line

    record = {"epoch": 3, "train_loss": 0.41249, "seconds": 8.06, "steps": 10, "skipped": 2}
    assert epoch_line(record, 12) == "epoch 3/12: loss 0.412, 8.1 s, 2 of 10 pairs skipped (non-finite loss)"
    history = [dict(record, epoch=1, train_loss=0.5), record, dict(record, epoch=4, train_loss=0.45)]
    assert best_line(history, "runs/x") == "best checkpoint: runs/x/best.pt (epoch 3, no validation: lowest " \
                                           "training loss 0.412)"
    assert best_line([], "runs/x") is None


def test_the_config_help_gives_each_presets_true_size():
    from gcnet.cli.train import PRESET_NOTES
    from gcnet.model import build_model
    from gcnet.model.config import PRESETS
    import re

    assert set(PRESET_NOTES) == set(PRESETS)
    for name, note in PRESET_NOTES.items():
        config = get_config(name)
        config = config.replace(neighbor_limits=[16] * config.inputs.num_levels)
        millions = sum(p.numel() for p in build_model(config).parameters()) / 1e6
        stated = re.search(r"(\d+(?:\.\d+)?) M parameters", note).group(1)
        assert f"{millions:.{len(stated.partition('.')[2])}f}" == stated, (name, millions, note)
    assert "CPU" in PRESET_NOTES["small"] and "GPU" in PRESET_NOTES["3dmatch"]


def test_cli_train_without_config_on_a_cpu_names_the_config_that_fits(tmp_path, capsys):
    from gcnet import cli

    assert cli.main(["train", "--data", str(tmp_path / "nowhere"), "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err[0] == ("gcnet train: no --config: training 3dmatch (the paper's indoor network, 8.9 M parameters: "
                      "for a GPU) on the CPU; --config small fits a CPU")
    assert len(err) == 2 and err[1].startswith("gcnet train: error: ")
    # Named explicitly, no note.
    assert cli.main(["train", "--data", str(tmp_path / "nowhere"), "--config", "small"]) == 2
    assert "no --config" not in capsys.readouterr().err


def test_cli_train_into_a_used_out_is_one_line_exit_2(pairs, tmp_path, capsys):
    from gcnet import cli

    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "history.json").write_text("[]")
    argv = ["train", "--data", str(pairs), "--config", "tiny", "--out", str(tmp_path / "run"), "--quiet"]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "already holds a training run (history.json)" in err[0], err
    assert cli.main(argv + ["--resume", "auto", "--overwrite"]) == 2
    assert "give one of them" in capsys.readouterr().err
    assert (tmp_path / "run" / "history.json").read_text() == "[]"
