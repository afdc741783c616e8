"""Unpickling numpy arrays from untrusted files: only the globals numpy needs are admitted.

3DMatch fragments (``cloud_bin_*.pth``) are pickled numpy arrays, sometimes inside a
``torch.save`` container. A pickle can name any importable callable (``os.system``) and have
it called while loading, so ``pickle.load`` on a downloaded file runs code of the file's
choosing. Here ``find_class`` hands out only the functions that rebuild ndarrays, dtypes and
numpy scalars, and both torch containers (the legacy run of pickles and the zip archive) are
opened without importing torch.
"""

from __future__ import annotations

import functools
import importlib
import pickle
import zipfile

import numpy as np

# torch.save's legacy (pre-1.6) format starts with this number, then the protocol version and
# a dict of type sizes, then the object itself (torch/serialization.py: MAGIC_NUMBER).
_TORCH_LEGACY_MAGIC = 0x1950A86A20F9469CFC6C


class ForbiddenGlobal(pickle.UnpicklingError):
    """The pickle names a global outside the allow-list (or references external storage)."""


def _latin1_encode(text, encoding="utf-8"):
    # Protocol-2 pickles rebuild bytes as _codecs.encode(str, "latin1"). Other codecs
    # (zlib, bz2, ...) could be decompression bombs, so only latin-1 of a str is admitted.
    if not isinstance(text, str) or encoding not in ("latin1", "latin-1"):
        raise ForbiddenGlobal(f"refusing _codecs.encode with encoding {encoding!r}")
    return text.encode("latin1")


def _numpy_internal(submodule: str):
    # numpy >= 2 keeps these in numpy._core, numpy 1.x in numpy.core; a pickle names whichever
    # numpy wrote it, so both names map to this numpy's module.
    try:
        return importlib.import_module(f"numpy._core.{submodule}")
    except ImportError:  # pragma: no cover - numpy 1.x
        return importlib.import_module(f"numpy.core.{submodule}")


@functools.lru_cache(maxsize=1)
def _allowed() -> dict:
    multiarray = _numpy_internal("multiarray")
    numeric = _numpy_internal("numeric")
    allowed = {("numpy", "ndarray"): np.ndarray, ("numpy", "dtype"): np.dtype, ("_codecs", "encode"): _latin1_encode}
    for package in ("numpy.core", "numpy._core"):
        allowed[(f"{package}.multiarray", "_reconstruct")] = multiarray._reconstruct
        allowed[(f"{package}.multiarray", "scalar")] = multiarray.scalar
        allowed[(f"{package}.numeric", "_frombuffer")] = numeric._frombuffer
    return allowed


class _NumpyOnlyUnpickler(pickle.Unpickler):
    def find_class(self, module, name):
        found = _allowed().get((module, name))
        if found is None:
            hint = ""
            if module.startswith("torch"):
                hint = " (the file holds torch tensors; gcnet reads only numpy arrays from pickles)"
            raise ForbiddenGlobal(f"refusing to load {module}.{name}: only numpy arrays may be unpickled{hint}")
        return found

    def persistent_load(self, pid):
        # torch.save stores tensor data as persistent references to storages.
        raise ForbiddenGlobal("the file references external storages (torch tensors); only numpy arrays are read")


def _unpickle(stream):
    return _NumpyOnlyUnpickler(stream).load()


def load(path):
    """The object pickled in ``path`` (plain pickle or either torch.save format).

    Raises:
        ForbiddenGlobal: the pickle names anything but numpy's array/dtype/scalar rebuilders.
        Exception: anything else the unpickler meets in a malformed file (callers wrap it).
    """
    with open(path, "rb") as stream:
        if zipfile.is_zipfile(stream):
            with zipfile.ZipFile(stream) as archive:
                names = [n for n in archive.namelist() if n == "data.pkl" or n.endswith("/data.pkl")]
                if len(names) != 1:
                    raise pickle.UnpicklingError(f"zip archive without exactly one data.pkl (found {len(names)})")
                with archive.open(names[0]) as member:
                    return _unpickle(member)
        stream.seek(0)
        first = _unpickle(stream)
        if type(first) is int and first == _TORCH_LEGACY_MAGIC:
            _unpickle(stream)  # protocol version
            _unpickle(stream)  # sys_info: endianness and type sizes
            return _unpickle(stream)
        return first
