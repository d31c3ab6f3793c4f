"""Reading a file written by ``torch.save`` without importing torch: nested dicts, lists and plain
values, with every tensor as a numpy array.

Only what ``torch.load(weights_only=True)`` accepts is read (tensors, containers, numbers and
strings); any other class named in the file is refused, so no code from the file is run. Reading
the small descriptor weights this way keeps torch, about 180 MB of memory, out of a process that
runs them with numpy.
"""

from __future__ import annotations

import collections
import pickle
import zipfile
from pathlib import Path

import numpy as np

# torch's storage classes, as named in the pickle, and the numpy type of their elements
_STORAGES = {
    "FloatStorage": np.float32, "DoubleStorage": np.float64, "HalfStorage": np.float16,
    "LongStorage": np.int64, "IntStorage": np.int32, "ShortStorage": np.int16,
    "CharStorage": np.int8, "ByteStorage": np.uint8, "BoolStorage": np.bool_,
}


class TorchFileError(ValueError):
    """The file is not a torch zip file this reader understands."""


def _rebuild_tensor(storage: np.ndarray, offset: int, size: tuple, stride: tuple, *_unused) -> np.ndarray:
    item = storage.itemsize
    view = np.lib.stride_tricks.as_strided(storage[offset:], shape=tuple(size),
                                           strides=tuple(s * item for s in stride))
    return np.array(view)  # a copy: the storage is shared by views in the file


class _Unpickler(pickle.Unpickler):
    def __init__(self, file, archive: zipfile.ZipFile, prefix: str) -> None:
        super().__init__(file)
        self._archive = archive
        self._prefix = prefix
        self._storages: dict[str, np.ndarray] = {}

    def find_class(self, module: str, name: str):
        if module == "torch._utils" and name == "_rebuild_tensor_v2":
            return _rebuild_tensor
        if module == "torch" and name in _STORAGES:
            return _STORAGES[name]
        if module == "collections" and name == "OrderedDict":
            return collections.OrderedDict
        raise TorchFileError(f"refuses {module}.{name}: only tensors and plain values are read")

    def persistent_load(self, pid):
        kind, dtype, key, _location, _numel = pid
        if kind != "storage":
            raise TorchFileError(f"unknown persistent record {kind!r}")
        if key not in self._storages:
            raw = self._archive.read(f"{self._prefix}data/{key}")
            self._storages[key] = np.frombuffer(raw, dtype=np.dtype(dtype).newbyteorder("<"))
        return self._storages[key]


def read_torch_file(path: str | Path):
    """The object saved in ``path`` by ``torch.save`` (zip format), tensors as numpy arrays.

    Raises ``TorchFileError`` for a file that is not such a zip, uses a big-endian byte order, or
    names anything but tensors and plain values.
    """
    try:
        archive = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as exc:
        raise TorchFileError(f"not a torch zip file ({exc})") from None
    with archive:
        pickles = [name for name in archive.namelist() if name.endswith("/data.pkl")]
        if len(pickles) != 1:
            raise TorchFileError("not a torch zip file (no single data.pkl)")
        prefix = pickles[0][: -len("data.pkl")]
        names = set(archive.namelist())
        if f"{prefix}byteorder" in names and archive.read(f"{prefix}byteorder").strip() != b"little":
            raise TorchFileError("written with a big-endian byte order")
        with archive.open(pickles[0]) as file:
            try:
                return _Unpickler(file, archive, prefix).load()
            except (pickle.UnpicklingError, KeyError, ValueError, TypeError, EOFError) as exc:
                if isinstance(exc, TorchFileError):
                    raise
                raise TorchFileError(f"unreadable ({type(exc).__name__}: {exc})") from None
