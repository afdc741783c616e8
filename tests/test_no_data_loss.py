"""No input or earlier output is ever replaced by accident (issue 26): same-file outputs are
refused before any work, every writer is atomic (a failure mid-write keeps the old file and
names the path), output paths are checked before the registration, ``--out -`` is stdout."""

from __future__ import annotations

import errno
import os

import numpy as np
import pytest

from gcnet import _atomic, cli, io


@pytest.fixture
def clouds(tmp_path, rng):
    source = rng.random((300, 3))
    io.write_points(tmp_path / "a.ply", source)
    io.write_points(tmp_path / "tgt.ply", source + [0.5, -1.0, 2.0])
    return tmp_path / "a.ply", tmp_path / "tgt.ply"


@pytest.fixture
def no_registration(monkeypatch):
    from gcnet import api

    def must_not_run(*args, **kwargs):
        raise AssertionError("the registration ran although an output is refused")

    monkeypatch.setattr(api, "register", must_not_run)


def _bytes(paths):
    return {p: p.read_bytes() for p in paths}


# ------------------------------------------------------------------ same-file outputs


@pytest.mark.parametrize("argv, named", [
    (["--out", "{a}"], ("--out", "the source")),
    (["--out", "{tgt}"], ("--out", "the target")),
    (["--save-aligned", "{a}"], ("--save-aligned", "the source")),
    (["--plot", "{tgt}"], ("--plot", "the target")),
    (["--out", "{d}/same.ply", "--save-aligned", "{d}/same.ply"], ("--out", "--save-aligned")),
])
def test_an_output_onto_an_input_or_another_output_is_refused_before_any_work(clouds, tmp_path, capsys,
                                                                             no_registration, argv, named):
    a, tgt = clouds
    before = _bytes([a, tgt])
    argv = [arg.format(a=a, tgt=tgt, d=tmp_path) for arg in argv]
    assert cli.main(["register", str(a), str(tgt), *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and all(word in err for word in named), err
    assert _bytes([a, tgt]) == before
    assert not (tmp_path / "same.ply").exists()


def test_a_link_to_the_source_is_the_source(clouds, tmp_path, capsys, no_registration):
    a, tgt = clouds
    os.symlink(a, tmp_path / "link.ply")
    os.link(a, tmp_path / "hard.ply")
    before = a.read_bytes()
    for name in ("link.ply", "hard.ply"):
        assert cli.main(["register", str(a), str(tgt), "--save-aligned", str(tmp_path / name)]) == 2
        assert "the source" in capsys.readouterr().err
    assert a.read_bytes() == before


# ------------------------------------------------------------ outputs checked up front


@pytest.mark.parametrize("argv, words", [
    (["--out", "{d}/T.txt", "--save-aligned", "{d}/al.txt"], ("--save-aligned", ".ply")),
    (["--out", "/proc/version"], ("--out", "/proc/version")),
    (["--out", "{d}"], ("--out", "folder")),
    (["--save-aligned", "-"], ("--save-aligned", "standard output")),
])
def test_a_bad_output_path_is_refused_before_registering_and_nothing_is_written(clouds, tmp_path, capsys,
                                                                               no_registration, argv, words):
    a, tgt = clouds
    argv = [arg.format(d=tmp_path) for arg in argv]
    listing = sorted(os.listdir(tmp_path))
    assert cli.main(["register", str(a), str(tgt), *argv]) == 2
    err = capsys.readouterr().err
    assert all(word in err for word in words), err
    assert sorted(os.listdir(tmp_path)) == listing  # no T.txt left behind, no temporary file


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root writes anywhere")
def test_an_unwritable_folder_is_refused_before_registering(clouds, tmp_path, capsys, no_registration):
    a, tgt = clouds
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        assert cli.main(["register", str(a), str(tgt), "--out", str(locked / "T.txt")]) == 2
    finally:
        locked.chmod(0o700)
    err = capsys.readouterr().err
    assert "cannot write" in err and str(locked) in err


def test_out_dash_writes_the_pose_to_stdout_and_the_report_to_stderr(tmp_path, capsys, monkeypatch):
    from gcnet.data.synthetic import indoor_pair
    from gcnet.transforms import relative_rotation_error

    source, target, T_gt, _ = indoor_pair(3, (0.6, 1.0))
    io.write_points(tmp_path / "s.npy", source)
    io.write_points(tmp_path / "t.npy", target)
    monkeypatch.chdir(tmp_path)
    assert cli.main(["register", "s.npy", "t.npy", "--out", "-"]) == 0
    captured = capsys.readouterr()
    assert not (tmp_path / "-").exists()
    (tmp_path / "T.txt").write_text(captured.out)
    T = io.read_pose(tmp_path / "T.txt")  # stdout is exactly a pose file, nothing else
    assert relative_rotation_error(T[:3, :3], T_gt[:3, :3]) < 15
    assert "converged: True" in captured.err and "T_target_source" in captured.err


def test_out_dash_with_json_is_refused(clouds, capsys, no_registration):
    a, tgt = clouds
    assert cli.main(["register", str(a), str(tgt), "--out", "-", "--json"]) == 2
    assert "standard output" in capsys.readouterr().err


# ------------------------------------------------------------------- atomic writers


class _DiskFull:
    """Makes os.fsync (the last step before the rename) fail as a full disk would."""

    def __init__(self, monkeypatch):
        monkeypatch.setattr(_atomic.os, "fsync", self)

    def __call__(self, fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def _pose(shift):
    T = np.eye(4)
    T[:3, 3] = shift
    return T


WRITERS = {
    "ply": ("old.ply", lambda p, k: io.write_points(p, np.full((5, 3), float(k)))),
    "pcd": ("old.pcd", lambda p, k: io.write_points(p, np.full((5, 3), float(k)))),
    "xyz": ("old.xyz", lambda p, k: io.write_points(p, np.full((5, 3), float(k)))),
    "npy": ("old.npy", lambda p, k: io.write_points(p, np.full((5, 3), float(k)))),
    "pose": ("T.txt", lambda p, k: io.write_pose(p, _pose([k, 0, 0]))),
    "gt.log": ("gt.log", lambda p, k: io.write_gt_log(p, [(0, 1, 2, _pose([k, 0, 0]))])),
    "picture": ("pair.png", lambda p, k: __import__("gcnet.viz", fromlist=["x"]).plot_before_after(
        np.full((4, 3), float(k)) + np.eye(4, 3), np.eye(4, 3), np.eye(4), p)),
}


@pytest.mark.parametrize("kind", sorted(WRITERS))
def test_a_failure_mid_write_keeps_the_old_file_and_names_it(kind, tmp_path, monkeypatch):
    name, write = WRITERS[kind]
    path = tmp_path / name
    write(path, 1)
    old = path.read_bytes()
    with monkeypatch.context() as m:
        _DiskFull(m)
        with pytest.raises(OSError) as caught:
            write(path, 2)
    assert caught.value.errno == errno.ENOSPC and str(path) in str(caught.value)
    assert path.read_bytes() == old
    assert os.listdir(tmp_path) == [name]  # the temporary file is gone
    write(path, 2)  # and a write that succeeds replaces it
    assert path.read_bytes() != old


def test_a_writer_that_raises_midway_leaves_the_old_file(tmp_path):
    path = tmp_path / "x.txt"
    path.write_text("old\n")
    with pytest.raises(RuntimeError):
        with _atomic.atomic_open(path, "w", encoding="ascii") as f:
            f.write("new, half written")
            raise RuntimeError("killed")
    assert path.read_text() == "old\n" and os.listdir(tmp_path) == ["x.txt"]


def test_an_atomic_write_keeps_the_mode_of_the_file_it_replaces(tmp_path):
    path = tmp_path / "x.txt"
    path.write_text("old\n")
    path.chmod(0o640)
    _atomic.write_text(path, "new\n")
    assert path.read_text() == "new\n" and (path.stat().st_mode & 0o777) == 0o640


def test_a_checkpoint_save_that_fails_keeps_the_previous_checkpoint(tmp_path, monkeypatch):
    torch = pytest.importorskip("torch")
    from gcnet.model import checkpoint

    path = tmp_path / "last.pt"
    path.write_bytes(b"previous checkpoint")

    def fail(payload, target):
        with open(target, "wb") as f:
            f.write(b"half")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(torch, "save", fail)

    class Tiny(torch.nn.Module):
        config = type("C", (), {"to_dict": staticmethod(lambda: {})})()

    with pytest.raises(OSError, match="last.pt"):
        checkpoint.save_checkpoint(path, Tiny())
    assert path.read_bytes() == b"previous checkpoint" and os.listdir(tmp_path) == ["last.pt"]


def test_convert_weights_onto_its_own_source_is_refused(tmp_path, capsys):
    weights = tmp_path / "authors.pth"
    weights.write_bytes(b"the authors' weights")
    os.symlink(weights, tmp_path / "link.pt")
    for destination in (weights, tmp_path / "link.pt"):
        assert cli.main(["convert-weights", str(weights), str(destination)]) == 2
        err = capsys.readouterr().err
        assert "is the SOURCE" in err and str(weights) in err
    assert weights.read_bytes() == b"the authors' weights"


def test_an_atomic_write_through_a_symbolic_link_keeps_the_link(tmp_path):
    (tmp_path / "data").mkdir()
    real = tmp_path / "data" / "T.txt"
    real.write_text("old\n")
    os.symlink(real, tmp_path / "T.txt")
    io.write_pose(tmp_path / "T.txt", _pose([1.0, 2.0, 3.0]))
    assert (tmp_path / "T.txt").is_symlink()
    np.testing.assert_array_equal(io.read_pose(real)[:3, 3], [1.0, 2.0, 3.0])
    assert sorted(os.listdir(tmp_path / "data")) == ["T.txt"]
