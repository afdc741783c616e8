"""GCNet checkpoints: this project's own, and the authors' released weights.

A native checkpoint is a ``torch.save`` dict:
  format      "gcnet-checkpoint", version 3 (version 2 holds the same weights with the config
              as one flat dict, which GCNetConfig.from_dict still reads; version 1 held the
              network before it matched the authors' release, and its weights fit no current module)
  config      GCNetConfig.to_dict() (nested: name + one mapping per section), including the
              calibrated ``inputs.neighbor_limits``
  model       the network's state_dict (KPConv kernel points included)
  optimizer, scheduler, epoch, step, use_saliency, best, history   (training state, optional)

An authors' checkpoint (zhulf0804/GCNet) is a state dict under the release's key names,
possibly nested (``{"model": ...}``) and possibly with a ``module.`` prefix; it carries no
configuration, so the paper configuration is recognised from its shapes or named by the
caller (:mod:`gcnet.model.reference_weights`).

Every file is read with ``torch.load(weights_only=True)``: only tensors and builtin containers
are accepted, so a checkpoint from an untrusted source cannot run code while it loads.
"""

from __future__ import annotations

import errno
import re
import warnings
import zipfile
from pathlib import Path

import torch

from .._atomic import atomic_path
from .config import GCNetConfig, as_config
from .gcnet import GCNet
from .reference_weights import convert_reference, looks_like_reference, unwrap_reference

__all__ = ["save_checkpoint", "load_checkpoint", "load_model", "model_from_checkpoint", "convert_reference_checkpoint",
           "from_authors"]

FORMAT = "gcnet-checkpoint"
VERSION = 3
# The oldest version whose weights fit the current modules (its config is flat; from_dict reads it).
OLDEST_VERSION = 2


def save_checkpoint(path, model: GCNet, **state) -> Path:
    """Write ``model`` (weights + config) and any training ``state`` to ``path`` atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    module = getattr(model, "module", model)  # unwrap DistributedDataParallel
    payload = {"format": FORMAT, "version": VERSION, "config": module.config.to_dict(),
               "model": module.state_dict(), **state}
    with atomic_path(path) as tmp:  # a killed or failed save keeps the previous checkpoint
        torch.save(payload, tmp)
    return path


def _not_a_checkpoint(path: Path) -> str | None:
    """Why the file at ``path`` is plainly not a torch checkpoint, from its first bytes (None
    when it may be one: a torch zip archive, or a pickle as torch's legacy format writes it)."""
    with open(path, "rb") as f:
        head = f.read(8)
    if not head:
        return "the file is empty"
    if head.startswith(b"\x93NUMPY"):
        return "it is a NumPy .npy array"
    if zipfile.is_zipfile(path):
        with zipfile.ZipFile(path) as archive:
            names = archive.namelist()
        if any(name.endswith(".npy") for name in names):
            return "it is a NumPy .npz archive"
        if not any(name.endswith("data.pkl") for name in names):
            return "it is a zip archive without a torch checkpoint's data.pkl"
        return None
    if head.startswith(b"PK\x03\x04"):
        return "it is a damaged zip archive (cut short?)"
    if head[0] != 0x80:  # every pickle torch writes starts with the PROTO opcode
        printable = all(32 <= b < 127 or b in b"\t\r\n" for b in head)
        return "it is a text file" if printable else "it is neither a torch zip archive nor a pickle"
    return None


# Where torch names the global that a weights-only load refused.
_REFUSED_GLOBAL = re.compile(r"GLOBAL ([\w.]+)")


def _read(path: Path, map_location):
    if path.is_dir():
        raise ValueError(f"{path}: a folder, not a checkpoint file")
    if not path.is_file():
        if path.is_symlink():
            try:
                path.resolve(strict=True)
                why = "a symbolic link to something that is not a file"
            except RuntimeError:  # Python < 3.13 reports a loop so
                why = "a symbolic link loop"
            except OSError as exc:
                why = "a symbolic link loop" if exc.errno == errno.ELOOP else "a symbolic link to a missing file"
            raise FileNotFoundError(f"{path}: no checkpoint there: {why}")
        raise FileNotFoundError(f"{path}: no such checkpoint")
    why = _not_a_checkpoint(path)
    if why is not None:
        raise ValueError(f"{path}: not a readable gcnet checkpoint ({why})")
    try:
        with warnings.catch_warnings():
            # torch warns about pickle protocols its weights-only reader was not written for;
            # the load below says whether it read the file.
            warnings.filterwarnings("ignore", message=".*pickle protocol", category=UserWarning)
            return torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # torch raises many types for bad or unsafe files
        # torch's own message suggests weights_only=False, which would run the file's code:
        # never repeat it. One line, in gcnet's words.
        text = str(exc)
        refused = _REFUSED_GLOBAL.search(text)
        if refused:
            reason = (f"it holds Python objects ({refused.group(1)}) beyond tensors and containers, and gcnet "
                      "reads checkpoints without running any code from them")
        elif "weights_only" in text or "Weights only" in text:
            reason = "a pickle that is not a torch checkpoint"
        else:
            first = text.splitlines()[0].strip() if text.strip() else ""
            reason = f"torch cannot read it: {type(exc).__name__}" + (f": {first}" if first else "")
        raise ValueError(f"{path}: not a readable gcnet checkpoint ({reason})") from None


def _config_of(config) -> GCNetConfig | None:
    if config is None:
        return None
    return as_config(config)


def load_checkpoint(path, map_location="cpu", *, config=None) -> dict:
    """The checkpoint dict of a native or an authors' checkpoint (see the module docstring).

    An authors' file comes back converted: ``format``/``version`` of this project, the
    ``config`` (``config`` if given — a preset name, YAML path, dict or GCNetConfig — else the
    paper configuration its shapes fit), the ``model`` state dict under this project's names,
    and ``"source": "reference"``. A native checkpoint keeps its own configuration; ``config``
    given for one must carry the same name. ``config`` of a version-2 checkpoint is the flat
    dict it was saved with (:meth:`GCNetConfig.from_dict` reads both forms).

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: not a checkpoint, unsafe content, a newer or older format, or weights whose
            keys or shapes do not fit the configuration (the message names the keys).
    """
    path = Path(path)
    payload = _read(path, map_location)
    chosen = _config_of(config)
    if isinstance(payload, dict) and payload.get("format") == FORMAT:
        version = int(payload.get("version", 0))
        if version > VERSION:
            raise ValueError(f"{path}: checkpoint version {version} is newer than this gcnet ({VERSION})")
        if version < OLDEST_VERSION:
            raise ValueError(f"{path}: checkpoint version {version} was written for gcnet's network before it "
                             "matched the authors' release; its weights do not fit this version: retrain it")
        # A native checkpoint carries its configuration (calibrated neighbour limits included),
        # which wins; config= may only name it.
        own = payload["config"].get("name")
        if chosen is not None and own != chosen.name:
            raise ValueError(f"{path}: the checkpoint's own configuration is {own!r}, not config={chosen.name!r}; "
                             "leave config out for a native checkpoint")
        return payload
    try:
        state = unwrap_reference(payload)
    except ValueError as exc:
        raise ValueError(f"{path}: not a gcnet checkpoint (no 'format': {FORMAT!r} entry) and not an authors' "
                         f"GCNet checkpoint ({exc})") from None
    if not looks_like_reference(state):
        raise ValueError(f"{path}: not a gcnet checkpoint (no 'format': {FORMAT!r} entry) and its keys are not "
                         "the authors' GCNet names (encoder_blocks.*, info_interative.*)")
    try:
        chosen, model_state = convert_reference(state, chosen)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    return {"format": FORMAT, "version": VERSION, "config": chosen.to_dict(), "model": model_state,
            "source": "reference"}


def _check_weights(weights, expected, path) -> None:
    """Refuse what load_state_dict would take silently: a tensor of another dtype (it casts
    float16, int64 or bool to float32) or with NaN / inf values (which fail much later, in a
    layer far from the file)."""
    if not isinstance(weights, dict):
        raise ValueError(f"{path}: the checkpoint's 'model' entry is a {type(weights).__name__}, not a state dict")
    for key, value in weights.items():
        want = expected.get(key)
        if want is None or not isinstance(value, torch.Tensor):
            continue  # load_state_dict names missing and unexpected keys
        if value.dtype != want.dtype:
            raise ValueError(f"{path}: weight {key} is {str(value.dtype).replace('torch.', '')}, the network's is "
                             f"{str(want.dtype).replace('torch.', '')}: not a checkpoint this gcnet wrote")
        if value.is_floating_point() and not torch.isfinite(value).all():
            raise ValueError(f"{path}: weight {key} holds NaN or infinite values (a training run that diverged?)")


def model_from_checkpoint(payload: dict, map_location="cpu", *, path="checkpoint") -> GCNet:
    """The network of a loaded checkpoint dict, weights loaded, in eval mode."""
    model = GCNet(GCNetConfig.from_dict(payload["config"]))
    _check_weights(payload["model"], model.state_dict(), path)
    try:
        model.load_state_dict(payload["model"])
    except RuntimeError as exc:
        raise ValueError(f"{path}: the weights do not fit the checkpoint's configuration ({exc})") from None
    return model.to(map_location).eval()


def load_model(path, map_location="cpu", *, config=None) -> GCNet:
    """The network of a native or an authors' checkpoint, weights loaded, in eval mode."""
    return model_from_checkpoint(load_checkpoint(path, map_location, config=config), map_location, path=path)


def from_authors(payload: dict) -> bool:
    """True for the authors' weights: read from their file, or converted by convert-weights."""
    return payload.get("source") == "reference" or "converted_from" in payload


def convert_reference_checkpoint(source, destination, *, config=None) -> Path:
    """Write an authors' checkpoint ``source`` as a native checkpoint ``destination``."""
    payload = load_checkpoint(source, config=config)
    if payload.get("source") != "reference":
        raise ValueError(f"{source}: already a native gcnet checkpoint, nothing to convert")
    model = GCNet(GCNetConfig.from_dict(payload["config"]))
    model.load_state_dict(payload["model"])
    return save_checkpoint(destination, model, converted_from=str(source))
