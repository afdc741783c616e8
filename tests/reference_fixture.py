"""Access to the authors' GCNet parity fixture in ``shared/data/reference-gcnet-3dmatch``.

The fixture was made by running the authors' release (random weights, seed 0) on the pair
3dmatch-redkitchen-6-0: its state dict under the release's key names, the input batch its data
pipeline built, and its outputs. Nothing here computes anything of our own: it only reads.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from conftest import DATA_DIR, needs_shared_data

FIXTURE_DIR = DATA_DIR / "reference-gcnet-3dmatch"
PAIR_DIR = DATA_DIR / "pairs" / "3dmatch-redkitchen-6-0"
NUM_LEVELS = 4

# No synthetic stand-in can replace this fixture: its values are the authors' code's outputs.
# Without it, a skip says what would have been compared (conftest.needs_shared_data).
RELEASE = "the authors' GCNet release (seed-0 weights, run on 3dmatch-redkitchen-6-0)"


def require_fixture(what: str = f"compare with the outputs of {RELEASE}") -> Path:
    """The fixture folder, or a skip saying ``what`` would have run ("would <what>")."""
    return needs_shared_data(what, "reference-gcnet-3dmatch", "reference_outputs.npz").parent


def state_dict():
    """The release's state dict (96 float32 tensors under its key names)."""
    import torch

    with np.load(require_fixture(f"load the state dict of {RELEASE}") / "reference_state_dict.npz") as data:
        return {k: torch.from_numpy(data[k].copy()) for k in data.files}


def inputs() -> dict[str, np.ndarray]:
    what = f"compare with the input batch (points, neighbours, pools per level) of {RELEASE}"
    with np.load(require_fixture(what) / "reference_inputs.npz") as data:
        return {k: data[k] for k in data.files}


def outputs() -> dict[str, np.ndarray]:
    with np.load(require_fixture() / "reference_outputs.npz") as data:
        return {k: data[k] for k in data.files}


def shapes(config_name: str) -> dict:
    """``shapes_<name>.json``: the release's parameter counts and state-dict shapes."""
    what = f"compare the {config_name} model's parameter counts, state-dict shapes and configuration with those of {RELEASE}"
    return json.loads((require_fixture(what) / f"shapes_{config_name}.json").read_text())


def batch():
    """The release's collated inputs as this project's batch dict (docs/model_interfaces.md)."""
    import torch

    arrays = inputs()
    levels = range(NUM_LEVELS)
    return {
        "points": [torch.from_numpy(arrays[f"points_l{l}"]) for l in levels],
        "lengths": [torch.from_numpy(arrays[f"stacked_lengths_l{l}"].astype(np.int64)) for l in levels],
        "neighbors": [torch.from_numpy(arrays[f"neighbors_l{l}"]) for l in levels],
        "subsampling": [torch.from_numpy(arrays[f"pools_l{l}"]) for l in levels[:-1]],
        "upsampling": [torch.from_numpy(arrays[f"upsamples_l{l}"]) for l in levels[:-1]],
        "features": torch.from_numpy(arrays["feats"]),
        "normals": torch.from_numpy(arrays[f"normals_l{NUM_LEVELS - 1}"]),
    }
