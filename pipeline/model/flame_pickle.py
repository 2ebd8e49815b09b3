"""A restricted unpickler for FLAME model files (``generic_model.pkl``, FLAME 2020 / 2023).

Real FLAME pickles were written under Python 2 with chumpy arrays and a scipy sparse matrix.
This unpickler rebuilds numpy arrays, scipy sparse matrices and stand-ins for chumpy arrays
and refuses every other global, so a crafted pickle cannot run code (``os.system``, ``eval``,
``builtins.open`` …): loading it raises `UserError` before anything is called.

It also never hands a real numpy or scipy object to the pickle machine: the globals it allows
resolve to proxies (`_DtypeProxy`, `_ArrayProxy`, `_SparseProxy`) whose pickled state is checked
and then rebuilt through public constructors. So a pickle cannot forge a dtype (``BUILD`` state
on ``numpy.dtype`` could otherwise make an object-field dtype that reads attacker bytes as
pointers), cannot set a sparse matrix's ``__dict__`` past ``check_format``, and cannot make an
array larger than the bytes it came from.
"""

from __future__ import annotations

import pickle
import re
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import UserError

_ALLOWED: dict[tuple[str, str], Any] = {}
_PLAIN_DTYPE = re.compile(r"^[<>|=]?[biufc]\d{1,2}$")
_MAX_DEPTH = 32


def _allow(module: str, name: str, obj: Any) -> None:
    _ALLOWED[(module, name)] = obj


class ChumpyStub:
    """Stands in for ``chumpy.ch.Ch``: keeps the pickled state; the array is in ``x``."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        pass

    def __setstate__(self, state: Any) -> None:
        if isinstance(state, dict):
            self.__dict__.update(state)
        else:
            self.__dict__["x"] = state

    def to_numpy(self) -> np.ndarray:
        """The wrapped array (chumpy keeps it in ``x``); numeric only."""
        if "x" not in self.__dict__:
            raise ValueError("chumpy object without an 'x' array")
        return _numeric_array(_resolve(self.__dict__["x"], 0), "chumpy x")


class _DtypeProxy:
    """``numpy.dtype(spec, align, copy)`` of a plain numeric type; its BUILD state only sets the byte order."""

    def __init__(self, spec: Any = None, align: Any = False, copy: Any = True) -> None:
        if isinstance(spec, bytes):
            spec = spec.decode("latin1")
        if not isinstance(spec, str) or not _PLAIN_DTYPE.match(spec):
            raise pickle.UnpicklingError(f"refused dtype {spec!r} (only plain numeric dtypes without fields)")
        dtype = np.dtype(spec)
        if dtype.kind not in "biufc" or dtype.fields is not None or dtype.subdtype is not None:
            raise pickle.UnpicklingError(f"refused dtype {spec!r} (only plain numeric dtypes without fields)")
        self.value = dtype

    def __setstate__(self, state: Any) -> None:
        value = self.__dict__.get("value")
        if value is None:
            raise pickle.UnpicklingError("refused dtype built without a type")
        if not isinstance(state, tuple) or len(state) < 8 or state[0] not in (3, 4):
            raise pickle.UnpicklingError("refused dtype state (expected a version 3/4 tuple)")
        _version, endian, subarray, names, fields = state[:5]
        if subarray is not None or names is not None or fields is not None:
            raise pickle.UnpicklingError("refused dtype state with fields or a subarray")
        if endian not in ("<", ">", "|", "="):
            raise pickle.UnpicklingError(f"refused dtype byte order {endian!r}")
        if endian in "<>" and value.itemsize > 1:
            self.value = value.newbyteorder(endian)


class _ArrayProxy:
    """``numpy.ndarray``: rebuilt from its state by `np.frombuffer` after checking the size."""

    value: np.ndarray | None = None

    def __setstate__(self, state: Any) -> None:
        if not isinstance(state, tuple) or len(state) != 5:
            raise pickle.UnpicklingError("refused ndarray state (expected version, shape, dtype, order, bytes)")
        _version, shape, dtype, fortran, raw = state
        self.value = _array_from_bytes(raw, dtype, shape, "F" if fortran else "C")


def _shape_of(shape: Any) -> tuple[int, ...]:
    if isinstance(shape, int):
        shape = (shape,)
    if not isinstance(shape, tuple) or len(shape) > _MAX_DEPTH:
        raise pickle.UnpicklingError(f"refused array shape {shape!r}")
    if not all(isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape):
        raise pickle.UnpicklingError(f"refused array shape {shape!r}")
    return tuple(shape)


def _array_from_bytes(raw: Any, dtype: Any, shape: Any, order: str) -> np.ndarray:
    """A numeric array over exactly ``raw``'s bytes, copied out of the pickle's buffer."""
    if not isinstance(dtype, _DtypeProxy) or dtype.__dict__.get("value") is None:
        raise pickle.UnpicklingError("refused ndarray without a plain numeric dtype")
    shape = _shape_of(shape)
    if isinstance(raw, str):
        raw = raw.encode("latin1")
    if isinstance(raw, pickle.PickleBuffer):
        raw = raw.raw()
    if not isinstance(raw, (bytes, bytearray, memoryview)):
        raise pickle.UnpicklingError(f"refused ndarray data of type {type(raw).__name__}")
    count = 1
    for n in shape:
        count *= n
    want = count * dtype.value.itemsize
    have = memoryview(raw).nbytes
    if want != have:
        raise pickle.UnpicklingError(f"refused ndarray of shape {shape} {dtype.value}: needs {want} bytes, has {have}")
    return np.frombuffer(raw, dtype=dtype.value, count=count).reshape(shape, order=order).copy(order=order)


def _reconstruct(cls: Any, shape: Any = (0,), typecode: Any = b"b") -> _ArrayProxy:
    """``numpy._core.multiarray._reconstruct``: an empty proxy that the following BUILD fills."""
    if cls is not _ArrayProxy:
        raise pickle.UnpicklingError("refused _reconstruct of anything but numpy.ndarray")
    return _ArrayProxy()


def _frombuffer(buf: Any, dtype: Any, shape: Any, order: Any = "C") -> _ArrayProxy:
    """``numpy._core.numeric._frombuffer`` of protocol-5 pickles."""
    proxy = _ArrayProxy()
    proxy.value = _array_from_bytes(buf, dtype, shape, "F" if order == "F" else "C")
    return proxy


def _numpy_scalar(dtype: Any, data: Any = None) -> int | float | complex | bool:
    """A pickled numpy scalar as the Python number it holds."""
    if not isinstance(dtype, _DtypeProxy) or dtype.__dict__.get("value") is None:
        raise pickle.UnpicklingError("refused scalar without a plain numeric dtype")
    if data is None:
        return dtype.value.type(0).item()
    return _array_from_bytes(data, dtype, (), "C").item()


class _SparseProxy:
    """A scipy sparse matrix: rebuilt through its constructor and ``check_format(full_check=True)``."""

    fmt = ""
    value: Any = None

    def __setstate__(self, state: Any) -> None:
        import scipy.sparse as sp

        if not isinstance(state, dict):
            raise pickle.UnpicklingError(f"refused {self.fmt}_matrix state of type {type(state).__name__}")
        shape = state.get("_shape", state.get("shape"))
        if not (isinstance(shape, tuple) and len(shape) == 2 and all(isinstance(n, int) and n >= 0 for n in shape)):
            raise pickle.UnpicklingError(f"refused {self.fmt}_matrix shape {shape!r}")
        data = _numeric_array(_resolve(state.get("data"), 0), f"{self.fmt}_matrix data")
        try:
            if self.fmt == "coo":
                coords = state.get("coords") or (state.get("row"), state.get("col"))
                row, col = (_index_array(_resolve(c, 0), "coo_matrix coords") for c in coords)
                if row.shape != data.shape or col.shape != data.shape:
                    raise ValueError("coords and data differ in length")
                if data.size and (row.min() < 0 or row.max() >= shape[0] or col.min() < 0 or col.max() >= shape[1]):
                    raise ValueError("coordinates out of range")
                self.value = sp.coo_matrix((data, (row, col)), shape=shape)
            else:
                indices = _index_array(_resolve(state.get("indices"), 0), f"{self.fmt}_matrix indices")
                indptr = _index_array(_resolve(state.get("indptr"), 0), f"{self.fmt}_matrix indptr")
                cls = sp.csc_matrix if self.fmt == "csc" else sp.csr_matrix
                matrix = cls((data, indices, indptr), shape=shape)
                matrix.check_format(full_check=True)
                self.value = matrix
        except (ValueError, TypeError, IndexError) as err:
            raise pickle.UnpicklingError(f"refused {self.fmt}_matrix: {err}") from err


class _CscProxy(_SparseProxy):
    fmt = "csc"


class _CsrProxy(_SparseProxy):
    fmt = "csr"


class _CooProxy(_SparseProxy):
    fmt = "coo"


def _numeric_array(value: Any, what: str) -> np.ndarray:
    if isinstance(value, (list, tuple)):
        value = np.asarray(value)
    if not isinstance(value, np.ndarray) or value.dtype.kind not in "biufc":
        raise pickle.UnpicklingError(f"refused {what}: expected a numeric array")
    return value


def _index_array(value: Any, what: str) -> np.ndarray:
    arr = _numeric_array(value, what)
    if arr.dtype.kind not in "iu" or arr.ndim != 1:
        raise pickle.UnpicklingError(f"refused {what}: expected a 1-d integer array")
    return arr


def _reconstructor(cls: Any, base: Any, state: Any = None) -> Any:
    """``copyreg._reconstructor`` of protocol-0/1 pickles, for chumpy and sparse classes only."""
    if base is not object or state is not None:
        raise pickle.UnpicklingError("refused copyreg._reconstructor with a base other than object")
    if cls is ChumpyStub or cls in (_CscProxy, _CsrProxy, _CooProxy):
        return object.__new__(cls)
    raise pickle.UnpicklingError(f"refused copyreg._reconstructor of {getattr(cls, '__name__', cls)!r}")


def _resolve(value: Any, depth: int) -> Any:
    """Replace proxies by the numpy / scipy objects they rebuilt, down to a fixed depth."""
    if depth > _MAX_DEPTH:
        raise pickle.UnpicklingError(f"refused data nested deeper than {_MAX_DEPTH} levels")
    if isinstance(value, (_ArrayProxy, _SparseProxy)):
        if value.value is None:
            raise pickle.UnpicklingError(f"refused {type(value).__name__.strip('_')} without its data")
        return value.value
    if isinstance(value, _DtypeProxy):
        return value.value
    if isinstance(value, ChumpyStub):
        return value.to_numpy()
    if isinstance(value, list):
        return [_resolve(v, depth + 1) for v in value]
    if isinstance(value, tuple):
        return tuple(_resolve(v, depth + 1) for v in value)
    if isinstance(value, dict):
        return {k: _resolve(v, depth + 1) for k, v in value.items()}
    if isinstance(value, (set, frozenset)):
        return value
    if value is None or isinstance(value, (bool, int, float, complex, str, bytes)):
        return value
    raise pickle.UnpicklingError(f"refused object of type {type(value).__name__}")


def _register_defaults() -> None:
    for mod in ("numpy.core.multiarray", "numpy._core.multiarray"):
        _allow(mod, "_reconstruct", _reconstruct)
        _allow(mod, "scalar", _numpy_scalar)
    _allow("_codecs", "encode", _latin1_encode)
    for mod in ("numpy.core.numeric", "numpy._core.numeric"):
        _allow(mod, "_frombuffer", _frombuffer)
    _allow("numpy", "ndarray", _ArrayProxy)
    _allow("numpy", "dtype", _DtypeProxy)
    _allow("copy_reg", "_reconstructor", _reconstructor)
    _allow("copyreg", "_reconstructor", _reconstructor)
    for builtin_module in ("__builtin__", "builtins"):
        for plain_type in (object, set, frozenset):
            _allow(builtin_module, plain_type.__name__, plain_type)
    for name, proxy in (("csc_matrix", _CscProxy), ("csr_matrix", _CsrProxy), ("coo_matrix", _CooProxy)):
        short = name.split("_")[0]
        for mod in ("scipy.sparse", f"scipy.sparse.{short}", f"scipy.sparse._{short}"):
            _allow(mod, name, proxy)


def _latin1_encode(text: str, encoding: str = "latin1") -> bytes:
    """``_codecs.encode`` as protocol-2 pickles of bytes use it, limited to latin-1 text."""
    if encoding not in ("latin1", "latin-1") or not isinstance(text, str):
        raise pickle.UnpicklingError(f"refused _codecs.encode with encoding {encoding!r}")
    return text.encode("latin1")


class FlameUnpickler(pickle.Unpickler):
    """Unpickler that only rebuilds numpy/scipy-sparse/chumpy data (see module docstring)."""

    def find_class(self, module: str, name: str) -> Any:
        if module.split(".")[0] == "chumpy":
            return ChumpyStub
        obj = _ALLOWED.get((module, name))
        if obj is None:
            raise pickle.UnpicklingError(
                f"refused global {module}.{name} (only numpy arrays, scipy sparse matrices and chumpy arrays)"
            )
        return obj


def load_flame_pickle(path: str | Path) -> dict[str, Any]:
    """Load a FLAME pickle as a dict of numpy arrays / scipy sparse matrices.

    Raises:
        UserError: the file is unreadable, is not a FLAME dict, asks for a forbidden global, holds
            an array whose size does not match its bytes, or needs more memory than there is.
    """
    path = Path(path)
    if not _ALLOWED:
        _register_defaults()
    try:
        with path.open("rb") as fh:
            data = FlameUnpickler(fh, encoding="latin1").load()
        if not isinstance(data, dict):
            raise UserError(f"{path}: expected a dict of FLAME arrays, got {type(data).__name__}")
        out = {str(key): _resolve(value, 1) for key, value in data.items()}
    except pickle.UnpicklingError as err:
        raise UserError(f"{path}: not loaded: {err}") from err
    except MemoryError as err:
        raise UserError(f"{path}: not loaded: the pickle asks for more memory than there is") from err
    except RecursionError as err:
        raise UserError(f"{path}: not loaded: the pickle is nested too deeply") from err
    except (EOFError, ValueError, TypeError, AttributeError, IndexError, KeyError, OverflowError) as err:
        raise UserError(f"{path}: not a readable FLAME pickle ({type(err).__name__}: {err})") from err
    return out
