"""Shared helpers of ``pointfusion.data``: the format error type, atomic writes, optional imports, seed mixing."""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import Iterator, Union

import numpy as np
import torch

PathLike = Union[str, "os.PathLike[str]"]

__all__ = ["DataFormatError", "atomic_write", "require", "as_numpy", "PathLike", "check_real_dtype", "mix_seed"]


class DataFormatError(ValueError):
    """A file is corrupt, truncated or inconsistent. The message names the file and what is wrong."""

    def __init__(self, path: PathLike, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


def require(module: str, what: str):
    """Import an optional dependency, or raise an ImportError that says how to get it.

    Args:
        module: module name, e.g. ``"PIL.Image"`` or ``"h5py"``.
        what: the function that needs it, for the message.
    """
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as e:
        package = {"PIL": "pillow"}.get(module.split(".")[0], module.split(".")[0])
        raise ImportError(f"{what} needs the optional package '{package}': pip install pointfusion[io] "
                          f"(or pip install {package})") from e


@contextlib.contextmanager
def atomic_write(path: PathLike, mode: str = "wb") -> Iterator:
    """Open a temporary file beside ``path``; on success it replaces ``path`` in one step (``os.replace``).

    A crash or an exception mid-write leaves any previous file untouched and no partial file behind.

    Args:
        path: the final file path. Its folder must exist.
        mode: ``"wb"`` or ``"w"``.

    Yields:
        The open temporary file object.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        # mkstemp creates the file 0600; give it the mode a plain open() would (0666 less the umask, usually 0644)
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _umask() -> int:
    mask = os.umask(0o022)  # the only portable way to read it is to set it; restored at once
    os.umask(mask)
    return mask


def as_numpy(x, name: str, func: str) -> np.ndarray:
    """A numpy view/copy of a tensor or array-like (CPU, detached), for the writers."""
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().numpy()
    try:
        return np.asarray(x)
    except Exception as e:  # noqa: BLE001 - re-raised with the argument's name
        raise TypeError(f"{func}: {name} must be an array or tensor, got {type(x).__name__}") from e


def check_real_dtype(a: np.ndarray, path: PathLike, what: str) -> None:
    """DataFormatError unless ``a`` holds real numbers (bool, integer or float): a complex array would silently
    lose its imaginary part in ``astype(float32)``, and object/string arrays are not numbers at all."""
    if a.dtype.kind not in "biuf":
        raise DataFormatError(path, f"{what} must hold real numbers, got dtype {a.dtype}"
                                    + (" (complex: which part is the depth?)" if a.dtype.kind == "c" else ""))


_MASK64 = (1 << 64) - 1


def mix_seed(*values: int) -> int:
    """A 63-bit seed from integers (splitmix64 chained), for independent per-sample generators."""
    x = 0x9E3779B97F4A7C15
    for v in values:
        x = (x ^ (int(v) & _MASK64)) & _MASK64
        x = (x + 0x9E3779B97F4A7C15) & _MASK64
        z = x
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK64
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK64
        x = z ^ (z >> 31)
    return x >> 1
