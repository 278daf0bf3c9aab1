"""HOI4D hand-pose pickles, loaded as untrusted input.

A pickle can run arbitrary code when loaded. :class:`RestrictedUnpickler` resolves only the globals
needed to rebuild plain numpy arrays: ``numpy.core.multiarray._reconstruct`` (numpy 2:
``numpy._core.multiarray._reconstruct``), ``numpy.ndarray``, ``numpy.dtype``, ``…multiarray.scalar``
(numpy scalars), ``…numeric._frombuffer`` (protocol-5 arrays), and ``_codecs.encode`` restricted to
latin-1 text (Python 3 pickles of protocol < 3 spell array bytes that way). Every other global
(``os.system``, ``builtins.eval``, any class) is an :class:`UnsafePickleError`. Dicts, lists, tuples,
numbers and strings need no globals.

Then :func:`read_hand_pickle` checks the keys and shapes: ``kps2D`` (21, 2) px, ``poseCoeff`` (48,),
``beta`` (10,), ``trans`` (3,) metres; a wrong shape (some real files have ``poseCoeff`` (1,)) is a
:class:`HandPoseError` naming the file.
"""

from __future__ import annotations

import io
import pickle
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ALLOWED_GLOBALS = frozenset(
    {
        ("numpy.core.multiarray", "_reconstruct"),
        ("numpy._core.multiarray", "_reconstruct"),
        ("numpy.core.multiarray", "scalar"),
        ("numpy._core.multiarray", "scalar"),
        ("numpy.core.numeric", "_frombuffer"),
        ("numpy._core.numeric", "_frombuffer"),
        ("numpy", "ndarray"),
        ("numpy", "dtype"),
    }
)
EXPECTED_SHAPES = {"kps2D": (21, 2), "poseCoeff": (48,), "beta": (10,), "trans": (3,)}
MAX_PICKLE_BYTES = 1 << 20  # real files are ~1 KB; refuse to parse anything huge


class UnsafePickleError(ValueError):
    """A pickle that asks for something other than plain data (possible code execution)."""


class HandPoseError(ValueError):
    """A hand pickle with missing keys or wrong shapes."""


_LATIN1 = frozenset({"latin1", "latin-1", "iso-8859-1", "iso8859-1", "l1"})


def latin1_encode(text: str, encoding: str = "utf-8") -> bytes:
    """``_codecs.encode`` as pickles of protocol < 3 use it for bytes, restricted to latin-1 text."""
    if encoding.lower() not in _LATIN1 or not isinstance(text, str):
        raise UnsafePickleError(f"pickle asks for _codecs.encode(..., {encoding!r}); only latin-1 text is allowed")
    return text.encode("latin-1")


class RestrictedUnpickler(pickle.Unpickler):
    """Unpickles dicts, lists, tuples, numbers, strings and numpy arrays only."""

    def find_class(self, module: str, name: str):
        if (module, name) == ("_codecs", "encode"):
            return latin1_encode
        if (module, name) in ALLOWED_GLOBALS:
            import importlib

            return getattr(importlib.import_module(module), name)
        raise UnsafePickleError(f"pickle refers to '{module}.{name}', which is not plain data; refusing to load it")


def restricted_loads(data: bytes, source: str = "<bytes>"):
    """Load untrusted pickle bytes (latin1 for Python 2 pickles); unsafe content → :class:`UnsafePickleError`."""
    try:
        return RestrictedUnpickler(io.BytesIO(data), encoding="latin1").load()
    except UnsafePickleError as exc:
        raise UnsafePickleError(f"{source}: {exc}") from None
    except Exception as exc:  # a corrupt pickle raises anything from EOFError to TypeError
        raise HandPoseError(f"{source}: not a readable pickle ({type(exc).__name__}: {exc})") from None


@dataclass(frozen=True)
class HandPickle:
    """One frame's HOI4D hand annotation (MANO parameters and the 2-D joints)."""

    kps2d: np.ndarray  # (21, 2) float64 px, full frame, x = column
    pose_coeff: np.ndarray  # (48,) axis-angle: 3 global + 45 joints (full pose, flat-hand mean)
    beta: np.ndarray  # (10,) MANO shape
    trans: np.ndarray  # (3,) m, camera frame


def read_hand_pickle(path: Path) -> HandPickle:
    """Load and validate one ``<frame>.pickle``."""
    size = path.stat().st_size
    if size > MAX_PICKLE_BYTES:
        raise HandPoseError(f"{path}: {size} bytes is far larger than a hand pickle; refusing to parse")
    obj = restricted_loads(path.read_bytes(), str(path))
    if not isinstance(obj, dict):
        raise HandPoseError(f"{path}: expected a dict of arrays, got {type(obj).__name__}")
    values = {}
    for key, shape in EXPECTED_SHAPES.items():
        if key not in obj:
            raise HandPoseError(f"{path}: missing key '{key}' (has {sorted(map(str, obj))})")
        try:
            arr = np.asarray(obj[key], dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise HandPoseError(f"{path}: '{key}' is not numeric ({exc})") from None
        if arr.shape != shape:
            if arr.size == int(np.prod(shape)):
                arr = arr.reshape(shape)
            else:
                raise HandPoseError(f"{path}: '{key}' has shape {arr.shape}, expected {shape}")
        if not np.isfinite(arr).all():
            raise HandPoseError(f"{path}: '{key}' has non-finite values")
        values[key] = arr
    return HandPickle(values["kps2D"], values["poseCoeff"], values["beta"], values["trans"])
