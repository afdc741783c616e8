"""The gcnet command line (gcnet/cli/): --version, demo, main() without arguments, the shared
options (--quiet on every sub-command, help and defaults on every option, the method options
read back as register() keywords) and register --json."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from importlib import metadata

import gcnet
import numpy as np
import pytest
from gcnet import cli
from scipy.spatial.transform import Rotation
from gcnet.cli import options


def run_gcnet(*args, cwd, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "gcnet", *args], capture_output=True, text=True, cwd=cwd, timeout=timeout
    )


def test_version(tmp_path):
    result = run_gcnet("--version", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0] == f"gcnet {gcnet.__version__}"
    assert "native extension: loaded" in result.stdout
    assert "NOT loaded" not in result.stdout


def test_demo(tmp_path):
    result = run_gcnet("demo", "--seed", "1", "--out", "pair.png", cwd=tmp_path)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "result: OK" in result.stdout
    png = (tmp_path / "pair.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


def test_demo_bad_argument_is_an_error(tmp_path):
    result = run_gcnet("demo", "--seed", "many", cwd=tmp_path)
    assert result.returncode != 0
    assert "--seed" in result.stderr


def test_main_without_arguments_prints_help(capsys):
    assert cli.main([]) == 0
    out = capsys.readouterr().out
    assert "usage: gcnet" in out and "demo" in out


@pytest.mark.slow
def test_main_demo_reports_the_true_error(capsys, tmp_path):
    # The printed errors must match an independent comparison with the ground truth.


    from gcnet.data.synthetic import indoor_pair

    assert cli.main(["demo", "--seed", "2", "--out", str(tmp_path / "d.png")]) == 0
    out = capsys.readouterr().out
    printed = float(out.split("rotation error ")[1].split(" deg")[0])
    source, target, T_gt, _ = indoor_pair(2, overlap=(0.4, 0.8))
    T = gcnet.register(source, target, seed=2).transformation
    angle = np.degrees(Rotation.from_matrix(T[:3, :3] @ T_gt[:3, :3].T).magnitude())
    assert abs(printed - angle) < 0.01
    assert angle < 15


# -------------------------------------------------------------------------------- register --json


def numpy_typed_result(source, target):
    """A result whose fields hold numpy scalars, as methods built on numpy produce them; its
    pose is the true one and it reports its correspondences' points, so gcnet can verify it."""
    from gcnet.result import RegistrationResult

    T = np.eye(4)
    T[:3, 3] = [0.5, -1.0, 2.0]
    return RegistrationResult(
        transformation=T, fitness=np.float32(0.75), inlier_rmse=np.float64(0.01),
        correspondences=np.array([[0, 1], [1, 2], [2, 0]], np.int64), inlier_mask=np.array([True, False, True]),
        num_iterations=np.int64(42), converged=np.bool_(True), timings={"ransac": np.float32(0.5)},
        info={"voxel_size": 0.05, "points": np.zeros((2, 3)), "method": "numpy-typed",
              "src_corr_points": np.asarray(source), "tgt_corr_points": np.asarray(target)})


@pytest.fixture
def cloud_files(tmp_path, rng):
    source = rng.random((200, 3))
    np.save(tmp_path / "source.npy", source)
    np.save(tmp_path / "target.npy", source + [0.5, -1.0, 2.0])
    return str(tmp_path / "source.npy"), str(tmp_path / "target.npy")


def check_json_is_the_result(printed: str, result) -> None:
    payload = json.loads(printed)
    for key, value in payload.items():
        assert hasattr(result, key), f"JSON key {key!r} is not a RegistrationResult attribute"
        expected = getattr(result, key)
        if key == "info":  # arrays are left out of the JSON; the rest is the attribute's
            expected = {k: v for k, v in expected.items() if not isinstance(v, np.ndarray)}
        if isinstance(expected, np.ndarray):
            np.testing.assert_array_equal(np.asarray(value), expected)
        else:  # JSON round-trips floats exactly
            assert value == expected, key
    assert {"T_target_source", "converged", "num_inliers", "num_correspondences"} <= set(payload)


def test_register_json_keys_are_result_attributes_with_their_values(cloud_files, capsys):
    from gcnet import methods

    returned = []

    def factory(**options):
        def method(source, target):
            returned.append(numpy_typed_result(source, target))
            return returned[-1]
        return method

    methods.register_method("numpy-typed", factory)
    try:
        assert cli.main(["register", *cloud_files, "--method", "numpy-typed", "--json"]) == 0, capsys.readouterr().err
    finally:
        methods.unregister_method("numpy-typed")
    check_json_is_the_result(capsys.readouterr().out, returned[0])


def test_register_json_of_a_real_run(cloud_files, capsys, monkeypatch):
    from gcnet import api

    returned = []
    real_register = api.register

    def spy(*args, **kwargs):
        returned.append(real_register(*args, **kwargs))
        return returned[-1]

    monkeypatch.setattr(api, "register", spy)
    assert cli.main(["register", *cloud_files, "--json", "--seed", "3"]) in (0, 1)
    check_json_is_the_result(capsys.readouterr().out, returned[0])


# ------------------------------------------------------------------------ register: trust


@pytest.fixture
def unrelated_files(tmp_path):
    """Two clouds that share nothing: no pose aligns them, so none may be trusted."""
    rng = np.random.default_rng(11)
    np.save(tmp_path / "a.npy", rng.random((3000, 3)))
    np.save(tmp_path / "b.npy", rng.random((3000, 3)) * 1.2 + 3.0)
    return str(tmp_path / "a.npy"), str(tmp_path / "b.npy")


def test_register_on_a_failed_pair_exits_1_writes_nothing_and_says_why(unrelated_files, tmp_path, capsys):
    pose, aligned = tmp_path / "T.txt", tmp_path / "aligned.ply"
    status = cli.main(["register", *unrelated_files, "--out", str(pose), "--save-aligned", str(aligned)])
    err = capsys.readouterr().err
    assert status == 1
    assert not pose.exists() and not aligned.exists()
    assert "not converged: " in err and "--write-anyway" in err
    assert err.count("\n") == 1  # one line


def test_write_anyway_writes_the_untrusted_pose_and_still_exits_1(unrelated_files, tmp_path, capsys):
    pose = tmp_path / "T.txt"
    assert cli.main(["register", *unrelated_files, "--out", str(pose), "--write-anyway", "--json"]) == 1
    printed = json.loads(capsys.readouterr().out)
    assert printed["converged"] is False and printed["info"]["reason"]
    np.testing.assert_allclose(np.loadtxt(pose), np.array(printed["T_target_source"]), atol=1e-8)


def test_a_trusted_pose_exits_0_and_is_written(tmp_path, capsys):
    from gcnet.data.synthetic import indoor_pair

    source, target, T_gt, _ = indoor_pair(3, (0.6, 1.0))
    np.save(tmp_path / "s.npy", source)
    np.save(tmp_path / "t.npy", target)
    pose = tmp_path / "T.txt"
    assert cli.main(["register", str(tmp_path / "s.npy"), str(tmp_path / "t.npy"), "--out", str(pose)]) == 0
    T = np.loadtxt(pose)
    assert np.degrees(Rotation.from_matrix(T[:3, :3] @ T_gt[:3, :3].T).magnitude()) < 15
    assert "converged: True" in capsys.readouterr().out


def test_min_score_one_rejects_even_a_right_pose(tmp_path, capsys):
    from gcnet.data.synthetic import indoor_pair

    source, target, _, _ = indoor_pair(3, (0.6, 1.0))
    np.save(tmp_path / "s.npy", source)
    np.save(tmp_path / "t.npy", target)
    assert cli.main(["register", str(tmp_path / "s.npy"), str(tmp_path / "t.npy"), "--min-score", "1"]) == 1
    assert "min_score=1" in capsys.readouterr().err


@pytest.mark.parametrize("option", ["--out", "--save-aligned"])
def test_an_output_folder_that_does_not_exist_is_refused_before_registering(cloud_files, tmp_path, capsys,
                                                                             monkeypatch, option):
    from gcnet import api

    def must_not_run(*args, **kwargs):
        raise AssertionError("registration ran although the output cannot be written")

    monkeypatch.setattr(api, "register", must_not_run)
    assert cli.main(["register", *cloud_files, option, str(tmp_path / "missing" / "x.txt")]) == 2
    err = capsys.readouterr().err
    assert "does not exist" in err and option in err


# -------------------------------------------------------------------------------- the parser

# The arguments each sub-command requires; the test below fails when a command is added
# without an entry here.
MINIMAL_ARGV = {
    "demo": [],
    "register": ["a.ply", "b.ply"],
    "synth": ["--out", "pairs"],
    "eval": ["--data", "pairs", "--out", "results"],
    "train": ["--data", "pairs"],
    "convert-weights": ["in.pth", "out.pt"],
    "batch": ["pairs.txt", "--out", "out"],
    "multiway": ["a.ply", "b.ply", "--out", "trajectory.log"],
}


def subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    (action,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(action.choices)


def test_every_command_is_a_module_of_the_cli_package():
    assert set(subcommands(cli.build_parser())) == set(MINIMAL_ARGV)
    assert all(name.startswith("gcnet.cli.") for name in cli.COMMAND_MODULES)


def test_console_script_and_python_m_run_the_same_main():
    (entry,) = metadata.entry_points(group="console_scripts", name="gcnet")
    assert entry.value == "gcnet.cli:main" and entry.load() is cli.main


@pytest.mark.parametrize("command", sorted(MINIMAL_ARGV))
def test_quiet_is_one_spelling_on_every_command(command):
    parser = cli.build_parser()
    loud = parser.parse_args([command, *MINIMAL_ARGV[command]])
    quiet = parser.parse_args([command, *MINIMAL_ARGV[command], "--quiet"])
    assert options.progress(loud) and not options.progress(quiet)
    with pytest.raises(SystemExit):
        parser.parse_args([command, *MINIMAL_ARGV[command], "--no-progress"])


def test_every_option_has_help_and_shows_its_default():
    parser = cli.build_parser()
    formatter = options.HelpFormatter("gcnet")
    for name, sub in [("gcnet", parser), *subcommands(parser).items()]:
        sub.format_help()  # renders, choices read from their owners included
        for action in sub._actions:
            where = f"{name} {'/'.join(action.option_strings) or action.dest}"
            assert action.help, f"{where} has no help text"
            takes_value = action.nargs != 0 and not isinstance(action, argparse._SubParsersAction)
            if name != "gcnet" and action.option_strings and takes_value and not action.required:
                assert "default" in formatter._get_help_string(action), f"{where}'s help shows no default"


def test_shared_options_are_spelled_once():
    # --quiet and --threads read the same everywhere; register and eval take the same method options.
    commands = subcommands(cli.build_parser())

    def flags(sub):
        return {flag: (type(action), action.type, action.choices, action.default)
                for action in sub._actions for flag in action.option_strings}

    everywhere = [flags(sub) for sub in commands.values()]
    assert all(f["--quiet"] == everywhere[0]["--quiet"] for f in everywhere)
    assert len({f["--threads"] for f in everywhere if "--threads" in f}) == 1
    register, evaluate = flags(commands["register"]), flags(commands["eval"])
    for flag in ("--method", "--voxel-size", "--refine", "--weights", "--config", "--device", "--estimator"):
        assert register[flag] == evaluate[flag], flag


def test_synth_kinds_come_from_the_generators():
    from gcnet.data import synthetic

    synth = subcommands(cli.build_parser())["synth"]
    (kind,) = [a for a in synth._actions if "--kind" in a.option_strings]
    assert tuple(kind.choices) == synthetic.KINDS
    with pytest.raises(SystemExit):
        synth.parse_args(["--out", "x", "--kind", "street"])


def test_method_options_become_register_keywords():
    parser = cli.build_parser()
    args = parser.parse_args(["register", "a", "b", "--weights", "w.pth", "--config", "kitti", "--device", "cpu",
                              "--estimator", "native", "--voxel-size", "0.3", "--refine", "--seed", "5"])
    assert options.register_options(args) == {"weights": "w.pth", "config": "kitti", "device": "cpu",
                                              "estimator": "native", "voxel_size": 0.3, "refine": True, "seed": 5}
    # Left out, every method keeps its own defaults, through register and eval alike.
    assert options.register_options(parser.parse_args(["register", "a", "b"])) == {}
    assert options.register_options(parser.parse_args(["eval", "--data", "d", "--out", "o"])) == {}


def test_config_without_weights_is_an_error_naming_both(cloud_files, capsys):
    assert cli.main(["register", *cloud_files, "--config", "kitti"]) == 2
    err = capsys.readouterr().err
    assert "--config" in err and "--weights" in err


def test_synth_quiet_hides_the_progress_bar(tmp_path, capsys):
    argv = ["synth", "--kind", "object", "--pairs", "1", "--seed", "3"]
    assert cli.main([*argv, "--out", str(tmp_path / "loud")]) == 0
    assert "gcnet synth object" in capsys.readouterr().err
    assert cli.main([*argv, "--out", str(tmp_path / "quiet"), "--quiet"]) == 0
    captured = capsys.readouterr()
    assert captured.err == "" and "wrote 1 object pairs" in captured.out
