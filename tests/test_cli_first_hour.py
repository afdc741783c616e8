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


# ------------------------------------------------------------------ gcnet register: refusals


@pytest.fixture
def register_calls(monkeypatch):
    """Every api.register call the command makes, with its result."""
    from gcnet import api

    calls = []
    real = api.register

    def spy(*args, **kwargs):
        calls.append(real(*args, **kwargs))
        return calls[-1]

    monkeypatch.setattr(api, "register", spy)
    return calls


def unrelated_pair(folder, scale=1.0):
    """Two clouds no pose aligns (so the verdict is 'not converged'), the target ``scale`` times larger."""
    rng = np.random.default_rng(11)
    np.save(folder / "a.npy", rng.random((2000, 3)))
    np.save(folder / "b.npy", (rng.random((2000, 3)) * 1.2 + 3.0) * scale)
    return str(folder / "a.npy"), str(folder / "b.npy")


@pytest.mark.parametrize("dtype", [np.int32, np.int64, np.uint16, np.float16])
@pytest.mark.parametrize("which", [0, 1])
def test_an_integer_or_float16_npy_is_read_exactly_as_its_float64_values(tmp_path, capsys, register_calls, dtype, which):
    """The command line reads any numeric .npy, converted exactly as register() converts an
    array: the oracle is the same command on the float64 file of the same values."""
    files = list(unrelated_pair(tmp_path))
    values = (np.load(files[which]) * 100).astype(dtype)
    np.save(files[which], values.astype(np.float64))
    assert cli.main(["register", *files]) == 1  # unrelated clouds: not converged, but a pose
    np.save(files[which], values)
    assert cli.main(["register", *files]) == 1
    assert "error" not in capsys.readouterr().err
    oracle, got = register_calls
    assert np.array_equal(got.transformation, oracle.transformation)
    assert got.score == oracle.score


@pytest.mark.parametrize("dtype", [np.bool_, np.complex64])
@pytest.mark.parametrize("which", [0, 1])
def test_a_npy_of_no_real_numbers_is_refused_naming_the_file(tmp_path, capsys, register_calls, dtype, which):
    files = list(unrelated_pair(tmp_path))
    np.save(files[which], (np.load(files[which]) > 0.5).astype(dtype))
    assert cli.main(["register", *files]) == 2
    line = one_error_line(capsys, "register")
    assert files[which] in line and np.dtype(dtype).name in line
    assert register_calls == []  # refused before any work


def test_a_npy_integer_beyond_2_to_the_53_is_refused_naming_the_file(tmp_path, capsys, register_calls):
    files = list(unrelated_pair(tmp_path))
    values = (np.load(files[1]) * 100).astype(np.int64)
    values[9, 0] = 2**53 + 1  # float64 would round it
    np.save(files[1], values)
    assert cli.main(["register", *files]) == 2
    line = one_error_line(capsys, "register")
    assert files[1] in line and "2**53" in line
    assert register_calls == []


# ----------------------------------------------------------- gcnet register: unit mismatch


def test_clouds_1000x_apart_get_a_unit_warning_on_stderr(tmp_path, capsys):
    files = unrelated_pair(tmp_path, scale=1000.0)
    assert cli.main(["register", *files, "--json"]) == 1
    captured = capsys.readouterr()
    err = captured.err.splitlines()
    a, b = np.load(files[0]), np.load(files[1])
    ratio = np.linalg.norm(np.ptp(b, axis=0)) / np.linalg.norm(np.ptp(a, axis=0))
    assert err[0].startswith(f"gcnet register: warning: the target is {ratio:.0f}x larger than the source")
    assert "(millimetres and metres?)" in err[0] and "different units" in err[0]
    assert err[1].startswith("gcnet register: not converged")
    import json

    json.loads(captured.out)  # stdout stays the JSON alone


def test_the_unit_warning_names_the_bigger_cloud_and_a_likely_pair_of_units():
    from gcnet.cli.register import unit_warning

    cube = np.array([[0.0, 0, 0], [1, 1, 1]])
    assert unit_warning(cube, cube * 19.9) is None  # verification's threshold: 20x
    assert unit_warning(cube, cube) is None
    assert unit_warning(cube, np.zeros((5, 3))) is None  # a point has no size to compare
    text = unit_warning(cube * 100, cube)
    assert text.startswith("gcnet register: warning: the source is 100x larger than the target")
    assert "(centimetres and metres?)" in text
    assert "(millimetres and inches?)" in unit_warning(cube, cube * 25.4)
    assert "?)" not in unit_warning(cube, cube * 60)  # no common pair of units is 60x apart
    assert "the target is 60x larger" in unit_warning(cube, cube * 60)


def test_clouds_of_one_size_get_no_warning(tmp_path, capsys):
    assert cli.main(["register", *unrelated_pair(tmp_path, scale=5.0)]) == 1
    assert "warning" not in capsys.readouterr().err


# --------------------------------------------------------------------- gcnet register --plot


def test_plot_draws_the_inlier_correspondences_in_input_units():
    from matplotlib.collections import LineCollection
    import matplotlib.pyplot as plt
    from gcnet import transforms, viz

    rng = np.random.default_rng(0)
    source = rng.random((500, 3))
    T = transforms.from_rotation_translation(transforms.random_rotation(rng), [1.0, 2.0, 3.0])
    target = transforms.apply(T, source)
    src_corr, tgt_corr = source[:40], target[:40] + rng.normal(0, 0.5, (40, 3)) * (np.arange(40) % 2)[:, None]
    mask = np.arange(40) % 2 == 0  # the even rows are exact: the inliers
    fig = viz.before_after_figure(source, target, T, src_corr_points=src_corr, tgt_corr_points=tgt_corr,
                                   inlier_mask=mask)
    try:
        axes = fig.axes
        assert [ax.get_xlabel() for ax in axes] == ["x (input units)"] * 4
        assert [ax.get_ylabel() for ax in axes] == ["y (input units)", "y (input units)", "z (input units)",
                                                    "z (input units)"]
        for ax, (column, (i, j)) in zip(axes, [(0, (0, 1)), (1, (0, 1)), (0, (0, 2)), (1, (0, 2))]):
            (lines,) = [c for c in ax.collections if isinstance(c, LineCollection)]
            segments = np.array(lines.get_segments())
            ends = src_corr[mask] if column == 0 else transforms.apply(T, src_corr[mask])
            np.testing.assert_allclose(segments[:, 0], ends[:, [i, j]])
            np.testing.assert_allclose(segments[:, 1], tgt_corr[mask][:, [i, j]])
        # After the right pose the inlier lines have no length.
        after = np.array(axes[1].collections[-1].get_segments())
        assert np.abs(after[:, 0] - after[:, 1]).max() < 1e-9
    finally:
        plt.close(fig)
    fig = viz.before_after_figure(source, target, T, unit="m")
    try:
        assert fig.axes[0].get_xlabel() == "x (m)" and fig.axes[2].get_ylabel() == "z (m)"
        assert not any(isinstance(c, LineCollection) for ax in fig.axes for c in ax.collections)
    finally:
        plt.close(fig)
    with pytest.raises(ValueError, match="inlier_mask has 3 entries for 40 correspondences"):
        viz.before_after_figure(source, target, T, src_corr_points=src_corr, tgt_corr_points=tgt_corr,
                                inlier_mask=mask[:3])
    # the old keywords still draw the same lines, with a DeprecationWarning
    with pytest.warns(DeprecationWarning, match="src_corr_points"):
        fig = viz.before_after_figure(source, target, T, source_corr=src_corr, target_corr=tgt_corr, inlier_mask=mask)
    try:
        (lines,) = [c for c in fig.axes[0].collections if isinstance(c, LineCollection)]
        np.testing.assert_allclose(np.array(lines.get_segments())[:, 1], tgt_corr[mask][:, [0, 1]])
    finally:
        plt.close(fig)


@pytest.fixture
def plots(monkeypatch):
    """The keyword arguments of every before/after picture drawn (the real picture is still written)."""
    from gcnet import viz

    calls = []
    real = viz.before_after_figure

    def spy(*args, **kwargs):
        calls.append(dict(kwargs, T_target_source=args[2]))
        return real(*args, **kwargs)

    monkeypatch.setattr(viz, "before_after_figure", spy)
    return calls


def is_png(path) -> bool:
    return path.is_file() and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000


def test_register_plot_is_written_for_an_untrusted_pose_too(tmp_path, capsys, register_calls, plots):
    picture, pose = tmp_path / "pair.png", tmp_path / "T.txt"
    assert cli.main(["register", *unrelated_pair(tmp_path), "--plot", str(picture), "--out", str(pose)]) == 1
    out = capsys.readouterr().out
    assert is_png(picture) and f"before/after picture: {picture}" in out
    assert not pose.exists()  # the untrusted pose is still not written
    (result,) = register_calls
    (drawn,) = plots
    assert drawn["unit"] == "input units" and "NOT converged" in drawn["title"]
    np.testing.assert_array_equal(drawn["T_target_source"], result.transformation)
    assert drawn["src_corr_points"] is result.info["src_corr_points"]
    assert drawn["tgt_corr_points"] is result.info["tgt_corr_points"]
    assert drawn["inlier_mask"] is result.inlier_mask


def test_register_plot_of_a_trusted_pose(tmp_path, capsys, register_calls, plots):
    from gcnet.data.synthetic import indoor_pair

    source, target, _, _ = indoor_pair(3, (0.6, 1.0))
    np.save(tmp_path / "s.npy", source)
    np.save(tmp_path / "t.npy", target)
    picture = tmp_path / "pair.png"
    assert cli.main(["register", str(tmp_path / "s.npy"), str(tmp_path / "t.npy"), "--plot", str(picture),
                     "--json"]) == 0
    import json

    assert json.loads(capsys.readouterr().out)["converged"] is True  # --json: stdout is the JSON alone
    assert is_png(picture)
    (result,) = register_calls
    assert plots[0]["inlier_mask"] is result.inlier_mask and result.inlier_mask.sum() >= 3
    assert "converged, score" in plots[0]["title"]


@pytest.mark.parametrize("plot, expected", [("missing/pair.png", "the folder"), ("pair.txt", "name a picture file")])
def test_register_plot_to_a_bad_path_is_refused_before_registering(tmp_path, capsys, register_calls, plot, expected):
    assert cli.main(["register", *unrelated_pair(tmp_path), "--plot", str(tmp_path / plot)]) == 2
    assert expected in one_error_line(capsys, "register")
    assert register_calls == []


# --------------------------------------------------------------------- gcnet register --show


def test_show_without_a_display_is_one_line_before_registering(tmp_path, capsys, register_calls, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr("sys.platform", "linux")
    assert cli.main(["register", *unrelated_pair(tmp_path), "--show"]) == 2
    line = one_error_line(capsys, "register")
    assert "no display (neither DISPLAY nor WAYLAND_DISPLAY is set)" in line and "--plot" in line
    assert register_calls == []


def test_show_without_open3d_names_the_extra(tmp_path, capsys, register_calls, monkeypatch):
    import sys

    monkeypatch.setenv("DISPLAY", ":99")
    monkeypatch.setitem(sys.modules, "open3d", None)  # import open3d now fails
    assert cli.main(["register", *unrelated_pair(tmp_path), "--show"]) == 2
    line = one_error_line(capsys, "register")
    assert "gcnet register --show needs open3d" in line and "pip install 'gcnet[open3d]'" in line
    assert register_calls == []


def test_show_opens_the_aligned_pair_with_its_inliers(tmp_path, capsys, register_calls, monkeypatch):
    o3d = pytest.importorskip("open3d")
    from gcnet import transforms

    monkeypatch.setenv("DISPLAY", ":99")
    shown = []
    monkeypatch.setattr(o3d.visualization, "draw_geometries", lambda geometries, **kw: shown.append(geometries))
    from gcnet.data.synthetic import indoor_pair

    source, target, _, _ = indoor_pair(3, (0.6, 1.0))
    np.save(tmp_path / "s.npy", source)
    np.save(tmp_path / "t.npy", target)
    assert cli.main(["register", str(tmp_path / "s.npy"), str(tmp_path / "t.npy"), "--show"]) == 0
    (result,) = register_calls
    ((fixed, moved, lines),) = shown
    np.testing.assert_allclose(np.asarray(fixed.points), target)
    np.testing.assert_allclose(np.asarray(moved.points), transforms.apply(result.transformation, source))
    k = int(result.inlier_mask.sum())
    assert len(lines.lines) == min(k, 300)
    ends = np.asarray(lines.points)
    inliers = result.info["tgt_corr_points"][result.inlier_mask]
    assert np.isin(ends[len(lines.lines):], inliers).all()


# --------------------------------------------------------------------------------- gcnet demo


def test_demo_writes_its_picture_where_asked_in_metres(tmp_path, capsys, plots):
    picture = tmp_path / "pictures" / "mine.png"
    picture.parent.mkdir()
    assert cli.main(["demo", "--seed", "1", "--out", str(picture)]) == 0
    assert is_png(picture) and f"before/after picture: {picture}" in capsys.readouterr().out
    (drawn,) = plots
    assert drawn["unit"] == "m"
    assert drawn["inlier_mask"] is not None and drawn["inlier_mask"].sum() >= 3
    assert len(drawn["src_corr_points"]) == len(drawn["inlier_mask"]) == len(drawn["tgt_corr_points"])


def test_demo_to_a_folder_that_does_not_exist_is_refused_before_the_work(tmp_path, capsys, register_calls):
    assert cli.main(["demo", "--out", str(tmp_path / "missing" / "d.png")]) == 2
    assert f"the folder {tmp_path / 'missing'} does not exist" in one_error_line(capsys, "demo")
    assert register_calls == []
