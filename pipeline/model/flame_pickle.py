"""A restricted unpickler for FLAME model files (``generic_model.pkl``, FLAME 2020 / 2023).

Real FLAME pickles were written under Python 2 with chumpy arrays and a scipy sparse matrix.
This unpickler rebuilds numpy arrays, scipy sparse matrices and stand-ins for chumpy arrays
and refuses every other global, so a crafted pickle cannot run code (``os.system``, ``eval``,
``builtins.open`` …): loading it raises `UserError` before anything is called.
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import UserError

_ALLOWED: dict[tuple[str, str], Any] = {}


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
        """The wrapped array (chumpy keeps it in ``x``)."""
        if "x" not in self.__dict__:
            raise ValueError("chumpy object without an 'x' array")
        return np.asarray(self.__dict__["x"])


def _register_defaults() -> None:
    import copyreg

    import scipy.sparse as sp
    from numpy._core.multiarray import _reconstruct

    for mod in ("numpy.core.multiarray", "numpy._core.multiarray"):
        _allow(mod, "_reconstruct", _reconstruct)
        _allow(mod, "scalar", _numpy_scalar)
    _allow("_codecs", "encode", _latin1_encode)
    from numpy._core.numeric import _frombuffer  # protocol-5 pickles of arrays

    for mod in ("numpy.core.numeric", "numpy._core.numeric"):
        _allow(mod, "_frombuffer", _frombuffer)
    _allow("numpy", "ndarray", np.ndarray)
    _allow("numpy", "dtype", np.dtype)
    _allow("copy_reg", "_reconstructor", copyreg._reconstructor)
    _allow("copyreg", "_reconstructor", copyreg._reconstructor)
    for builtin_module in ("__builtin__", "builtins"):
        for plain_type in (object, set, frozenset):
            _allow(builtin_module, plain_type.__name__, plain_type)
    for name in ("csc_matrix", "csr_matrix", "coo_matrix"):
        cls = getattr(sp, name)
        short = name.split("_")[0]
        for mod in ("scipy.sparse", f"scipy.sparse.{short}", f"scipy.sparse._{short}"):
            _allow(mod, name, cls)


def _latin1_encode(text: str, encoding: str = "latin1") -> bytes:
    """``_codecs.encode`` as protocol-2 pickles of bytes use it, limited to latin-1 text."""
    if encoding not in ("latin1", "latin-1") or not isinstance(text, str):
        raise pickle.UnpicklingError(f"refused _codecs.encode with encoding {encoding!r}")
    return text.encode("latin1")


def _numpy_scalar(dtype: np.dtype, data: bytes | None = None) -> Any:
    """Rebuild a pickled numpy scalar without calling anything but numpy."""
    if data is None:
        return dtype.type(0)
    if isinstance(data, str):
        data = data.encode("latin1")
    return np.frombuffer(data, dtype=dtype, count=1)[0]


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
        UserError: the file is unreadable, is not a FLAME dict, or asks for a forbidden global.
    """
    path = Path(path)
    if not _ALLOWED:
        _register_defaults()
    try:
        with path.open("rb") as fh:
            data = FlameUnpickler(fh, encoding="latin1").load()
    except pickle.UnpicklingError as err:
        raise UserError(f"{path}: not loaded: {err}") from err
    except (EOFError, ValueError, TypeError, AttributeError, IndexError, KeyError) as err:
        raise UserError(f"{path}: not a readable FLAME pickle ({type(err).__name__}: {err})") from err
    if not isinstance(data, dict):
        raise UserError(f"{path}: expected a dict of FLAME arrays, got {type(data).__name__}")
    out: dict[str, Any] = {}
    for key, value in data.items():
        out[str(key)] = value.to_numpy() if isinstance(value, ChumpyStub) else value
    return out
