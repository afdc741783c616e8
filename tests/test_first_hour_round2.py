"""The second round of first-hour rough edges (issue 26): what a new user meets with ordinary
files and commands. Each test failed before its change."""

from __future__ import annotations

import logging
import os
import shutil
import subprocess

import numpy as np
import pytest

from gcnet import cli, io, methods
from gcnet.errors import FileFormatError


def one_error_line(capsys, command: str) -> str:
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"gcnet {command}: error: "), err
    return err[0]


# ------------------------------------------------------------------ NaN points in files


@pytest.fixture
def seen_by_the_method():
    """A registered method that records the clouds it is given and returns a fixed pose."""
    from gcnet.result import RegistrationResult

    seen = []

    def factory(**options):
        def method(source, target):
            seen.append((np.array(source), np.array(target)))
            return RegistrationResult(transformation=np.eye(4), converged=False, info={"reason": "a test method"})
        return method

    methods.register_method("records-clouds", factory)
    yield seen
    methods.unregister_method("records-clouds")


def test_nan_points_of_an_organised_pcd_are_dropped_with_a_note(tmp_path, rng, capsys, seen_by_the_method):
    points = rng.random((400, 3)) * 12
    organised = points.copy()
    organised[::4] = np.nan  # pixels without a return, as a depth camera writes them
    io.write_points(tmp_path / "cam.pcd", organised)
    io.write_points(tmp_path / "tgt.npy", points)
    cli.main(["register", str(tmp_path / "cam.pcd"), str(tmp_path / "tgt.npy"), "--method", "records-clouds"])
    err = capsys.readouterr().err
    assert "dropped 100 of 400 points of the source" in err and "cam.pcd" in err
    assert "larger than" not in err  # no unit warning from NaN extents ("nanx larger")
    source, target = seen_by_the_method[0]
    np.testing.assert_array_equal(source, points[np.arange(400) % 4 != 0])
    assert len(target) == 400


def test_a_path_given_to_register_drops_nan_points_with_a_warning(tmp_path, rng, caplog):
    from gcnet._inputs import as_cloud

    points = rng.random((50, 3))
    points[[3, 7]] = [np.nan, 0, np.inf]
    io.write_points(tmp_path / "c.ply", points)
    with caplog.at_level(logging.WARNING, logger="gcnet"):
        cloud = as_cloud(tmp_path / "c.ply", "source")
    np.testing.assert_array_equal(cloud, np.delete(points, [3, 7], axis=0))
    assert "dropped 2 of 50 points" in caplog.text and "c.ply" in caplog.text
    with pytest.raises(ValueError, match="NaN"):  # an array is the caller's own: refused, not edited
        as_cloud(points, "source")


# ------------------------------------------------------------------ methods that need weights


def test_demo_help_offers_no_method_it_cannot_run_and_refuses_gcnet(capsys):
    from gcnet.cli.demo import run_demo

    parser = cli.build_parser()
    demo = next(a for a in parser._actions if a.dest == "command").choices["demo"]
    method_help = next(a.help for a in demo._actions if a.dest == "method")
    assert "fpfh-gc" in method_help and "gcnet," not in method_help and not method_help.endswith("gcnet")
    with pytest.raises(ValueError, match=r"gcnet register SOURCE TARGET --method gcnet --weights CKPT"):
        run_demo("gcnet", 0, (0.4, 0.8), "x.png", None)


def test_register_method_gcnet_without_weights_names_the_option(tmp_path, capsys):
    np.save(tmp_path / "a.npy", np.zeros((5, 3)))
    assert cli.main(["register", str(tmp_path / "a.npy"), str(tmp_path / "a.npy"), "--method", "gcnet"]) == 2
    line = one_error_line(capsys, "register")
    assert "--method gcnet needs --weights CKPT" in line and "weights=PATH" not in line


# ------------------------------------------------------------------ text point files


@pytest.mark.parametrize("name, text", [
    ("c.csv", "1,2,3\n4,5,6\n"),
    ("c.csv", "x,y,z\n1,2,3\n4,5,6\n"),  # a spreadsheet's header row
    ("c.txt", "1 2 3\n4 5 6\n"),
    ("c.xyz", "1, 2, 3\n4, 5, 6\n"),
    ("c.xyz", "\ufeff1 2 3\n4 5 6\n"),  # a UTF-8 byte-order mark
])
def test_comma_separated_and_bom_text_points_are_read(tmp_path, name, text):
    (tmp_path / name).write_text(text, encoding="utf-8")
    np.testing.assert_array_equal(io.read_points(tmp_path / name), [[1, 2, 3], [4, 5, 6]])


def test_a_folder_named_like_a_cloud_is_called_a_folder(tmp_path):
    (tmp_path / "d.ply").mkdir()
    with pytest.raises(IsADirectoryError, match=r"d\.ply: is a folder"):
        io.read_points(tmp_path / "d.ply")


@pytest.mark.parametrize("name", ["e.ply", "e.pcd", "e.npy"])
def test_an_empty_file_is_called_empty(tmp_path, name):
    (tmp_path / name).write_bytes(b"")
    with pytest.raises(FileFormatError, match=r"the file is empty \(0 bytes\)"):
        io.read_points(tmp_path / name)


# ------------------------------------------------------------------ training


def test_ctrl_c_in_train_names_the_real_checkpoint_path(tmp_path, capsys, monkeypatch):
    from gcnet.cli import train as train_command

    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(train_command, "run", interrupted)
    out = tmp_path / "runs" / "mine"
    assert cli.main(["train", "--data", str(tmp_path), "--out", str(out)]) == 130
    err = capsys.readouterr().err
    assert f"{out}/last.pt" in err and "OUT/" not in err


def test_config_help_gives_a_measured_figure_not_minutes():
    from gcnet.cli.train import PRESET_NOTES

    assert "minutes" not in PRESET_NOTES["small"] and " s " in PRESET_NOTES["small"]


def test_the_curve_of_one_epoch_has_whole_epoch_ticks(tmp_path, monkeypatch):
    pytest.importorskip("torch")
    import matplotlib.figure

    from gcnet.train import _plot_history

    ticks = []
    real = matplotlib.figure.Figure.savefig

    def spy(fig, *args, **kwargs):
        ticks.extend(t for ax in fig.axes for t in ax.get_xticks() if ax.get_xlim()[0] <= t <= ax.get_xlim()[1])
        return real(fig, *args, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", spy)
    _plot_history([{"epoch": 1, "train_loss": 2.0, "val_loss": 2.5, "val_ir_h": 0.3}], tmp_path / "curve.png")
    assert ticks and all(float(t).is_integer() for t in ticks), ticks


# ------------------------------------------------------------------ checkpoints


@pytest.fixture
def tiny_checkpoint(tmp_path):
    pytest.importorskip("torch")
    from gcnet.model import build_model
    from gcnet.model.checkpoint import save_checkpoint

    return save_checkpoint(tmp_path / "tiny.pt", build_model("tiny", neighbor_limits=[12, 16, 16, 16]))


def _rewritten(path, change):
    import torch

    payload = torch.load(path, weights_only=True)
    key = next(k for k, v in payload["model"].items() if v.is_floating_point() and v.numel() > 1)
    payload["model"][key] = change(payload["model"][key])
    torch.save(payload, path)
    return key


@pytest.mark.parametrize("kind", ["float16", "int64", "bool"])
def test_a_checkpoint_of_other_dtypes_is_refused_naming_the_weight(tiny_checkpoint, kind):
    import torch

    from gcnet.model.checkpoint import load_model

    key = _rewritten(tiny_checkpoint, lambda t: t.to(getattr(torch, kind)))
    with pytest.raises(ValueError, match=rf"tiny\.pt: weight {key} is {kind}, the network's is float32"):
        load_model(tiny_checkpoint)


def test_nan_weights_are_refused_naming_the_checkpoint(tiny_checkpoint):
    from gcnet.model.checkpoint import load_model

    def poison(t):
        t = t.clone()
        t.view(-1)[0] = float("nan")
        return t

    key = _rewritten(tiny_checkpoint, poison)
    with pytest.raises(ValueError, match=rf"{tiny_checkpoint}: weight {key} holds NaN"):
        load_model(tiny_checkpoint)


def test_a_symlink_loop_is_called_a_loop(tmp_path):
    pytest.importorskip("torch")
    from gcnet.model.checkpoint import load_checkpoint

    os.symlink(tmp_path / "b.pt", tmp_path / "a.pt")
    os.symlink(tmp_path / "a.pt", tmp_path / "b.pt")
    with pytest.raises(FileNotFoundError, match="symbolic link loop"):
        load_checkpoint(tmp_path / "a.pt")
    os.symlink(tmp_path / "gone.pt", tmp_path / "dangling.pt")
    with pytest.raises(FileNotFoundError, match="symbolic link to a missing file"):
        load_checkpoint(tmp_path / "dangling.pt")


# ------------------------------------------------------------------ pictures


def test_one_stray_point_does_not_squash_the_view(rng):
    from gcnet.viz import view_limits

    cloud = rng.random((2000, 3)) * 2 + 100.0  # a scan far from the origin ...
    cloud[0] = 0.0  # ... with one zero return at the origin
    (x_lo, x_hi), (z_lo, z_hi) = view_limits([cloud], (0, 2))
    assert 99.0 < x_lo < 100.1 and 101.9 < x_hi < 103.0 and 99.0 < z_lo and z_hi < 103.0


def test_before_and_after_panels_share_ranges_and_both_have_a_legend(rng):
    import matplotlib.pyplot as plt

    from gcnet.viz import before_after_figure

    target = rng.random((500, 3))
    T = np.eye(4)
    T[:3, 3] = [5.0, 0.0, -3.0]  # the source starts far off: before and after differ in extent
    fig = before_after_figure(target - T[:3, 3], target, T)
    try:
        axes = np.array(fig.axes).reshape(2, 2)
        for row in axes:
            assert row[0].get_xlim() == row[1].get_xlim() and row[0].get_ylim() == row[1].get_ylim()
        assert all(ax.get_legend() is not None for ax in axes[0])
    finally:
        plt.close(fig)


# ------------------------------------------------------------------ the clone


@pytest.mark.skipif(shutil.which("git") is None, reason="needs git")
def test_the_demo_picture_is_ignored_in_a_clone():
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    if not os.path.exists(os.path.join(root, ".git")):
        pytest.skip("not a git checkout")
    assert subprocess.run(["git", "check-ignore", "-q", "gcnet-demo.png"], cwd=root).returncode == 0


# ------------------------------------------------------------------ small API gaps


def test_help_of_register_names_every_built_in_method():
    from gcnet import api

    builtin = [name for name in methods.available_methods() if methods.describe_method(name).builtin]
    assert len(builtin) >= 4
    for name in builtin:
        assert f'"{name}"' in api.register.__doc__, name


def test_io_writes_an_open3d_cloud_and_exposes_no_stricter_as_points(tmp_path, rng):
    o3d = pytest.importorskip("open3d")
    points = rng.random((20, 3))
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    io.write_points(tmp_path / "c.ply", cloud)
    np.testing.assert_array_equal(io.read_points(tmp_path / "c.ply"), points)
    assert not hasattr(io, "as_points")


def test_eval_help_shows_the_pair_folder_layout(capsys):
    with pytest.raises(SystemExit):
        cli.main(["eval", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "source.EXT and target.EXT" in text and "T_target_source.txt" in text and "optionally meta.json" in text


def test_the_not_collected_line_ends_a_quiet_run(monkeypatch):
    import conftest

    lines = []
    monkeypatch.setattr(conftest, "collect_ignore", ["test_model.py"])
    monkeypatch.setattr(conftest, "_MISSING", {"torch"})
    conftest.pytest_terminal_summary(type("Reporter", (), {"write_line": lambda self, line: lines.append(line)})())
    assert lines == ["not installed: torch (pip install '.[learned]'); not collected: test_model.py"]


def test_a_voxel_far_below_the_point_spacing_is_named_when_registration_fails(rng):
    from scipy.spatial import cKDTree

    from gcnet import api
    from gcnet.geometry import point_spacing

    source = rng.random((3000, 3))  # metre data: about 0.05 m between neighbours
    target = source + [0.1, 0.0, 0.0]
    spacing = float(np.median(cKDTree(source).query(source[::1], k=2)[0][:, 1]))
    assert point_spacing(source) == pytest.approx(spacing, rel=0.05)
    result = api.register(source, target, voxel_size=0.0001)
    assert not result.converged
    assert "voxel_size=0.0001 is far below the source's point spacing" in result.info["reason"]
