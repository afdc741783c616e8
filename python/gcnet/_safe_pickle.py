"""Unpickling numpy arrays from untrusted files: only the globals numpy needs are admitted.

3DMatch fragments (``cloud_bin_*.pth``) are pickled numpy arrays, sometimes inside a
``torch.save`` container. A pickle can name any importable callable (``os.system``) and have
it called while loading, so ``pickle.load`` on a downloaded file runs code of the file's
choosing. Here ``find_class`` hands out only the functions that rebuild ndarrays, dtypes and
numpy scalars, and both torch containers (the legacy run of pickles and the zip archive) are
opened without importing torch.

Those functions are wrapped so that a file cannot make numpy allocate more than it holds, nor
hand numpy a state it would crash on: an array is built only from its bytes (``_reconstruct``
only for an empty array that its state then fills; never ``ndarray(shape)`` from a bare shape),
the state must hold exactly ``prod(shape) * itemsize`` bytes, and dtypes are plain numbers and
booleans (no object, structured, string or subarray dtypes: numpy segfaults on an object array
whose state is shorter than its shape). The pure-Python unpickler is used because it lets the
BUILD step check a state before numpy's ``__setstate__`` sees it.
"""

from __future__ import annotations

import functools
import importlib
import math
import pickle
import struct
import zipfile

import numpy as np

# This module parses files: whatever escapes it is a statement about a file (the CLI reports it so).
PARSES_FILES = True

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


_DTYPE_KINDS = "biufc"  # bool, integers, floats, complex


class _NdarrayName:
    """What the name ``numpy.ndarray`` unpickles to: accepted only as ``_reconstruct``'s first
    argument. Calling it (``ndarray((10**8, 3))``) would allocate from a bare shape."""

    def __call__(self, *args, **kwargs):
        raise ForbiddenGlobal("refusing to call numpy.ndarray: arrays are built from their data, never from a bare shape")

    def __repr__(self) -> str:
        return "numpy.ndarray"


_NDARRAY = _NdarrayName()


def _check_dtype(dtype, what: str) -> np.dtype:
    if not isinstance(dtype, np.dtype):
        raise pickle.UnpicklingError(f"{what}: expected a numpy dtype, found {type(dtype).__name__}")
    if dtype.kind not in _DTYPE_KINDS or dtype.hasobject or dtype.fields is not None or dtype.subdtype is not None:
        raise ForbiddenGlobal(f"refusing dtype {dtype}: only numeric and boolean arrays are unpickled")
    return dtype


def _dtype(spec, align=False, copy=True):
    # always a copy: the BUILD that follows sets its byte order in place, which on a shared
    # builtin dtype (copy=False) would change float64 for the whole process
    if not isinstance(spec, str):
        raise ForbiddenGlobal(f"refusing numpy.dtype({spec!r:.40}): only dtypes named by a string are unpickled")
    return _check_dtype(np.dtype(spec, align=bool(align), copy=True), "numpy.dtype")


def _reconstruct(subtype, shape, typecode):
    # numpy pickles an array as _reconstruct(ndarray, (0,), b"b") and then a state with its data
    if subtype is not _NDARRAY:
        raise ForbiddenGlobal(f"refusing _reconstruct of {subtype!r:.40}: only plain ndarrays are unpickled")
    if not isinstance(shape, tuple) or not all(type(d) is int and d >= 0 for d in shape) or math.prod(shape) != 0:
        raise ForbiddenGlobal(f"refusing _reconstruct with shape {shape!r:.40}: arrays are built from their data, "
                              "never from a bare shape")
    return _numpy_internal("multiarray")._reconstruct(np.ndarray, (0,), b"b")


def _scalar(dtype, data=None):
    _check_dtype(dtype, "scalar")
    if not isinstance(data, bytes) or len(data) != dtype.itemsize:
        raise pickle.UnpicklingError(f"a numpy scalar of dtype {dtype} needs {dtype.itemsize} bytes of data")
    return _numpy_internal("multiarray").scalar(dtype, data)


def _frombuffer(buffer, dtype, shape, order):
    _check_dtype(dtype, "_frombuffer")
    return _numpy_internal("numeric")._frombuffer(buffer, dtype, shape, order)


def _check_array_state(state) -> None:
    # (version, shape, dtype, is_fortran, raw bytes), version optional (numpy writes 1)
    if not isinstance(state, tuple) or len(state) not in (4, 5):
        raise pickle.UnpicklingError("malformed ndarray state")
    shape, dtype, fortran, raw = state[-4:]
    if not isinstance(shape, tuple) or not all(type(d) is int and d >= 0 for d in shape):
        raise pickle.UnpicklingError(f"malformed ndarray shape {shape!r:.40}")
    _check_dtype(dtype, "ndarray state")
    need = math.prod(shape) * dtype.itemsize
    if not isinstance(raw, (bytes, bytearray)) or len(raw) != need:
        have = len(raw) if isinstance(raw, (bytes, bytearray)) else type(raw).__name__
        raise pickle.UnpicklingError(f"an ndarray of shape {shape} and dtype {dtype} needs {need} bytes of data, "
                                     f"the file holds {have}")
    if not isinstance(fortran, bool):
        raise pickle.UnpicklingError("malformed ndarray state (is_fortran)")


def _check_dtype_state(dtype: np.dtype, state) -> None:
    # what numpy writes for a plain dtype: (3, byte order, None, None, None, -1, -1, 0), the
    # byte order "|" for one-byte types and "<" / ">" (or "=") for the others
    orders = ("|",) if dtype.itemsize == 1 else ("<", ">", "=")
    if not (isinstance(state, tuple) and len(state) == 8 and state[0] == 3 and state[1] in orders
            and state[2:] == (None, None, None, -1, -1, 0)):
        raise ForbiddenGlobal(f"refusing dtype state {state!r:.60} for {dtype}: only plain numeric dtypes are unpickled")


@functools.lru_cache(maxsize=1)
def _allowed() -> dict:
    allowed = {("numpy", "ndarray"): _NDARRAY, ("numpy", "dtype"): _dtype, ("_codecs", "encode"): _latin1_encode}
    for package in ("numpy.core", "numpy._core"):
        allowed[(f"{package}.multiarray", "_reconstruct")] = _reconstruct
        allowed[(f"{package}.multiarray", "scalar")] = _scalar
        allowed[(f"{package}.numeric", "_frombuffer")] = _frombuffer
    return allowed


class _NumpyOnlyUnpickler(pickle._Unpickler):
    dispatch = dict(pickle._Unpickler.dispatch)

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

    def load_build(self):
        # check the state before numpy's __setstate__ sees it (see the module docstring)
        if len(self.stack) < 2:
            raise pickle.UnpicklingError("BUILD on an empty stack")
        instance, state = self.stack[-2], self.stack[-1]
        if type(instance) is np.ndarray:
            _check_array_state(state)
        elif isinstance(instance, np.dtype):
            _check_dtype_state(instance, state)
        else:
            raise ForbiddenGlobal(f"refusing to set the state of a {type(instance).__name__}")
        pickle._Unpickler.load_build(self)

    dispatch[pickle.BUILD[0]] = load_build

    def load_frame(self):
        # protocol 4+ frames say how many bytes follow; the stock unpickler does not check that
        # they do, so a file cut (or a byte lost) inside the last frame still unpickled, shifted
        (size,) = struct.unpack("<Q", self.read(8))
        self._unframer.load_frame(size)
        held = len(self._unframer.current_frame.getbuffer())
        if held != size:
            raise pickle.UnpicklingError(f"truncated: a frame declares {size} bytes, the file holds {held}")

    dispatch[pickle.FRAME[0]] = load_frame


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
                    return _whole(member, _unpickle(member))
        stream.seek(0)
        first = _unpickle(stream)
        if type(first) is int and first == _TORCH_LEGACY_MAGIC:
            _unpickle(stream)  # protocol version
            _unpickle(stream)  # sys_info: endianness and type sizes
            value = _unpickle(stream)
            keys = _unpickle(stream)  # the keys of the storages that follow: none for numpy arrays
            if keys != []:
                raise ForbiddenGlobal("the file holds torch storages; only numpy arrays are read")
            return _whole(stream, value)
        return _whole(stream, first)


def _whole(stream, value):
    """``value``, if the pickle that gave it ended where ``stream`` ends (else bytes are amiss)."""
    if stream.read(1):
        raise pickle.UnpicklingError("bytes follow the end of the pickle (a damaged or concatenated file)")
    return value
