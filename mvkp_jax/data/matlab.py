"""Reading MATLAB .mat annotation files (v5 via scipy, v7.3/HDF5 via h5py) into one tree.

Both readers produce the same plain tree: a struct is a ``dict``, a struct array or cell
array is a ``list`` (MATLAB's linear, column-major order), a char array is a ``str`` and a
numeric array is a squeezed ``np.ndarray`` (scalars become 0-d arrays). :class:`MatStruct`
wraps a struct with the file and the field path that reached it, so every error names both,
e.g. ``.../2008_000123.mat: field 'record.objects(2).viewpoint.azimuth': missing``.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any, Mapping

import h5py
import numpy as np
import scipy.io
from scipy.io.matlab import MatReadError, mat_struct


class MatFormatError(ValueError):
    """A .mat file that cannot be read, or whose nesting is not the expected one."""

    def __init__(self, file: str | os.PathLike, field: str, problem: str):
        self.file, self.field, self.problem = str(file), field, problem
        where = f"field '{field}'" if field else "file"
        super().__init__(f"{self.file}: {where}: {problem}")


def _plain_scipy(value: Any) -> Any:
    if isinstance(value, mat_struct):
        return {name: _plain_scipy(getattr(value, name)) for name in value._fieldnames}
    if isinstance(value, np.ndarray):
        if value.dtype == object:
            return [_plain_scipy(v) for v in value.ravel(order="F")]
        if value.dtype.kind == "U":
            return "".join(value.ravel(order="F").tolist()) if value.ndim else str(value)
        return value
    if isinstance(value, str):
        return value
    if isinstance(value, (int, float, complex, np.generic)):
        return np.asarray(value)
    return value


def _h5_char(data: np.ndarray) -> str:
    return "".join(chr(c) for c in np.asarray(data).ravel() if c)


def _matlab_class(obj: h5py.Dataset | h5py.Group) -> str:
    cls = obj.attrs.get("MATLAB_class", b"")
    return cls.decode() if isinstance(cls, bytes) else str(cls)


def _plain_h5(obj: h5py.Dataset | h5py.Group, file: h5py.File) -> Any:
    """One HDF5 node of a MATLAB v7.3 file -> the plain tree (h5py axes are MATLAB's reversed)."""
    cls = _matlab_class(obj)
    if isinstance(obj, h5py.Group):
        fields = [k for k in obj.keys() if not k.startswith("#")]
        refs = {k: obj[k] for k in fields}
        # Fields of a struct array are reference datasets without a MATLAB class; a
        # reference dataset classed "cell" is a cell-array field of a scalar struct.
        if refs and all(isinstance(d, h5py.Dataset) and d.dtype == h5py.ref_dtype
                        and _matlab_class(d) != "cell" for d in refs.values()):
            # A struct array: each field holds one reference per element.
            n = next(iter(refs.values())).size
            # MATLAB's column-major linear order is h5py's row-major order (axes reversed).
            flat = {k: d[()].ravel() for k, d in refs.items()}
            return [{k: _plain_h5(file[flat[k][i]], file) for k in fields} for i in range(n)]
        return {k: _plain_h5(v, file) for k, v in refs.items()}
    if obj.attrs.get("MATLAB_empty", 0):
        return np.zeros((0,))
    data = obj[()]
    if obj.dtype == h5py.ref_dtype:  # cell array
        return [_plain_h5(file[r], file) for r in data.ravel()]
    if cls == "char":
        return _h5_char(data)
    return np.asarray(data).T


def _squeeze_tree(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _squeeze_tree(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_squeeze_tree(v) for v in value]
    return np.squeeze(value) if isinstance(value, np.ndarray) else value


def load_mat(path: str | os.PathLike, *, squeeze: bool = True) -> "MatStruct":
    """Read a .mat file (v5 or v7.3) -> its top-level variables as a :class:`MatStruct`.

    Args:
      path: the file.
      squeeze: drop singleton axes of numeric arrays (scipy's ``squeeze_me``). Pass False
        where axis positions matter; MATLAB itself drops trailing singleton axes beyond
        the 2nd.

    Raises:
      MatFormatError: naming the file when it is missing, truncated or not a .mat file.
    """
    path = Path(path)
    if not path.is_file():
        raise MatFormatError(path, "", "no such file")
    try:
        if h5py.is_hdf5(path):
            with h5py.File(path, "r") as f:
                tree = {k: _plain_h5(f[k], f) for k in f.keys() if not k.startswith("#")}
            if squeeze:
                tree = _squeeze_tree(tree)
        else:
            raw = scipy.io.loadmat(
                path, squeeze_me=squeeze, struct_as_record=False, chars_as_strings=True
            )
            tree = {k: _plain_scipy(v) for k, v in raw.items() if not k.startswith("__")}
    except (MatReadError, ValueError, OSError, TypeError, KeyError, NotImplementedError) as err:
        raise MatFormatError(path, "", f"unreadable or truncated .mat file ({err})") from err
    return MatStruct(tree, str(path), "")


@dataclasses.dataclass(frozen=True)
class MatStruct:
    """A MATLAB struct read from ``file`` and reached through ``path`` (for error messages)."""

    fields: Mapping[str, Any]
    file: str
    path: str

    def _name(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def error(self, name: str, problem: str) -> MatFormatError:
        """An error for field ``name`` of this struct."""
        return MatFormatError(self.file, self._name(name), problem)

    def has(self, name: str) -> bool:
        return name in self.fields

    def keys(self) -> list[str]:
        return list(self.fields)

    def get(self, name: str) -> Any:
        """The raw value of field ``name``; raises :class:`MatFormatError` when missing."""
        if name not in self.fields:
            raise self.error(name, f"missing (fields present: {sorted(self.fields)})")
        return self.fields[name]

    def is_empty(self, name: str) -> bool:
        """True when the field is absent or an empty MATLAB array ``[]``."""
        value = self.fields.get(name)
        if isinstance(value, np.ndarray):
            return value.size == 0
        return value is None or (isinstance(value, (list, str)) and len(value) == 0)

    def struct(self, name: str) -> "MatStruct":
        """Field ``name`` as a scalar struct (a 1x1 struct array is accepted)."""
        value = self.get(name)
        if isinstance(value, list) and len(value) == 1:
            value = value[0]
        if not isinstance(value, dict):
            raise self.error(name, f"expected a struct, got {_describe(value)}")
        return MatStruct(value, self.file, self._name(name))

    def structs(self, name: str) -> list["MatStruct"]:
        """Field ``name`` as a struct array (a scalar struct gives one element; [] none)."""
        value = self.get(name)
        if isinstance(value, dict):
            value = [value]
        elif isinstance(value, np.ndarray) and value.size == 0:
            value = []
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            raise self.error(name, f"expected a struct array, got {_describe(value)}")
        return [MatStruct(v, self.file, f"{self._name(name)}({i + 1})")
                for i, v in enumerate(value)]

    def array(self, name: str, *, size: int | None = None) -> np.ndarray:
        """Field ``name`` as a float64 array; ``size`` checks the number of elements."""
        value = self.get(name)
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise self.error(name, f"expected a numeric array, got {_describe(value)}") from None
        if size is not None and arr.size != size:
            raise self.error(name, f"expected {size} numbers, got shape {arr.shape}")
        return arr

    def scalar(self, name: str) -> float:
        """Field ``name`` as one number."""
        return float(self.array(name, size=1).reshape(()))

    def string(self, name: str) -> str:
        """Field ``name`` as a string."""
        value = self.get(name)
        if not isinstance(value, str):
            raise self.error(name, f"expected a string, got {_describe(value)}")
        return value


def _describe(value: Any) -> str:
    if isinstance(value, np.ndarray):
        return f"array {value.dtype} of shape {value.shape}"
    if isinstance(value, list):
        return f"a list of {len(value)}"
    return type(value).__name__
