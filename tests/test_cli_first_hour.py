"""The first hour of a user (issue 17), command-line items: --weights that are no checkpoint,
gcnet register's refusals, warnings and pictures (--plot, --show), gcnet demo's picture and
the units on the plots. Training's items are in tests/test_train.py, the thread bound in
tests/test_threads.py."""

from __future__ import annotations

import pickle
import zipfile

import numpy as np
import pytest

from gcnet import cli


def one_error_line(capsys, command: str) -> str:
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"gcnet {command}: error: "), err
    return err[0]


# ------------------------------------------------------------- --weights that are no checkpoint


def _not_checkpoints(folder):
    """Files a user might pass as --weights by mistake, each with what the message must say."""
    np.save(folder / "cloud.npy", np.zeros((5, 3)))
    np.savez(folder / "clouds.npz", a=np.zeros(3))
    (folder / "notes.txt").write_text("these are not weights\n")
    (folder / "empty.pt").write_bytes(b"")
    (folder / "noise.pt").write_bytes(bytes(range(200, 256)) * 20)
    with zipfile.ZipFile(folder / "other.zip", "w") as archive:
        archive.writestr("readme", "x")
    (folder / "cut.pt").write_bytes(b"PK\x03\x04" + b"\x00" * 40)
    with open(folder / "plain.pkl", "wb") as f:
        pickle.dump({"a": 1}, f, protocol=4)
    return {"cloud.npy": "it is a NumPy .npy array", "clouds.npz": "it is a NumPy .npz archive",
            "notes.txt": "it is a text file", "empty.pt": "the file is empty",
            "noise.pt": "it is neither a torch zip archive nor a pickle",
            "other.zip": "it is a zip archive without a torch checkpoint's data.pkl",
            "cut.pt": "it is a damaged zip archive (cut short?)",
            "plain.pkl": "a pickle that is not a torch checkpoint"}


def test_a_file_that_is_not_a_checkpoint_says_what_it_is(tmp_path):
    pytest.importorskip("torch")
    from gcnet.model.checkpoint import load_checkpoint

    for name, why in _not_checkpoints(tmp_path).items():
        with pytest.raises(ValueError) as info:
            load_checkpoint(tmp_path / name)
        assert str(info.value) == f"{tmp_path / name}: not a readable gcnet checkpoint ({why})"
    with pytest.raises(ValueError, match="a folder, not a checkpoint file"):
        load_checkpoint(tmp_path)


def test_a_checkpoint_holding_objects_is_refused_without_torchs_unsafe_advice(tmp_path):
    torch = pytest.importorskip("torch")
    from gcnet.model.checkpoint import load_checkpoint

    torch.save({"model": {"w": np.zeros(3)}}, tmp_path / "numpy-inside.pt")
    with pytest.raises(ValueError) as info:
        load_checkpoint(tmp_path / "numpy-inside.pt")
    message = str(info.value)
    assert message.startswith(f"{tmp_path / 'numpy-inside.pt'}: not a readable gcnet checkpoint (it holds Python "
                              "objects (numpy.")
    assert "weights_only" not in message and "trust" not in message and "\n" not in message


def test_register_with_weights_that_are_no_checkpoint_is_one_line_exit_2(tmp_path, capsys):
    pytest.importorskip("torch")
    rng = np.random.default_rng(0)
    np.save(tmp_path / "a.npy", rng.random((100, 3)))
    np.save(tmp_path / "b.npy", rng.random((100, 3)))
    (tmp_path / "w.pth").write_text("model weights go here\n")
    assert cli.main(["register", str(tmp_path / "a.npy"), str(tmp_path / "b.npy"), "--method", "gcnet",
                     "--weights", str(tmp_path / "w.pth")]) == 2
    line = one_error_line(capsys, "register")
    assert line.endswith(f"{tmp_path / 'w.pth'}: not a readable gcnet checkpoint (it is a text file)")
