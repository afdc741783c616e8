"""method="gcnet" with the authors' weights: their estimator by default, ours on request."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import reference_fixture as ref
import gcnet
from gcnet.cli import main as cli_main

pytest.importorskip("open3d")


@pytest.fixture(scope="module")
def authors_pth(tmp_path_factory):
    ref.require_fixture(f"register with method='gcnet' and the weights of {ref.RELEASE}")
    path = tmp_path_factory.mktemp("weights") / "3dmatch.pth"
    torch.save({"state_dict": ref.state_dict()}, path)
    return path


@pytest.fixture(scope="module")
def small_pair():
    ref.require_fixture(f"register with method='gcnet' and the weights of {ref.RELEASE}")
    # Every fourth point: a sparser pair keeps the test quick; the weights are random anyway.
    return np.load(ref.PAIR_DIR / "source.npy")[::4], np.load(ref.PAIR_DIR / "target.npy")[::4]


def _check(result, pair, estimator):
    assert result.info["estimator"] == estimator
    corr = result.correspondences
    assert corr.dtype == np.int64 and corr.ndim == 2 and len(corr) > 0
    assert corr[:, 0].max() < result.info["source_points"] and corr[:, 1].max() < result.info["target_points"]
    assert len(result.inlier_mask) == len(corr)
    R = result.transformation[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-6)


@pytest.mark.slow
def test_authors_weights_use_the_authors_estimator_unless_asked(authors_pth, small_pair, tmp_path):
    src, tgt = small_pair
    _check(gcnet.register(src, tgt, method="gcnet", weights=authors_pth, num_threads=2), small_pair, "authors")
    _check(gcnet.register(src, tgt, method="gcnet", weights=authors_pth, estimator="native", num_threads=2),
           small_pair, "native")
    converted = tmp_path / "converted.pt"
    assert cli_main(["convert-weights", str(authors_pth), str(converted)]) == 0
    _check(gcnet.register(src, tgt, method="gcnet", weights=converted, num_threads=2), small_pair, "authors")
    with pytest.raises(ValueError, match="estimator"):
        gcnet.register(src, tgt, method="gcnet", weights=authors_pth, estimator="teaser")


def test_register_cli_takes_the_authors_checkpoint_and_its_config(authors_pth, small_pair, tmp_path, capsys):
    src, tgt = small_pair
    np.save(tmp_path / "s.npy", src)
    np.save(tmp_path / "t.npy", tgt)
    code = cli_main(["register", str(tmp_path / "s.npy"), str(tmp_path / "t.npy"), "--method", "gcnet",
                     "--weights", str(authors_pth), "--config", "3dmatch", "--threads", "2", "--json"])
    assert code in (0, 1)  # random weights: whether it converges says nothing here
    assert '"estimator": "authors"' in capsys.readouterr().out
    assert cli_main(["register", str(tmp_path / "s.npy"), str(tmp_path / "t.npy"), "--method", "gcnet",
                     "--weights", str(authors_pth), "--config", "kitti"]) == 2
    assert "does not fit the 'kitti' configuration" in capsys.readouterr().err
