"""Shared pieces of the ``pointfusion`` subcommands (:mod:`pointfusion.cli`): the two error types and exit
statuses, the argument checks (``--device``, ``--out``, files, ``--intrinsics``, ``--image-size``, the depth
options), checkpoint loading and the depth options' parser entries.

Each check raises :class:`UsageError` (exit status 2) or :class:`DataError` (1) with the one-line message
``pointfusion CMD: --ARG VALUE: what is wrong``. Imports are lazy: torch and numpy load only when a check needs them.
"""
from __future__ import annotations

import argparse

import contextlib
import sys
from pathlib import Path
from typing import List, Optional

EXIT_USAGE, EXIT_DATA, EXIT_INTERRUPTED = 2, 1, 130


class UsageError(ValueError):
    """A bad argument: exit status 2."""


class DataError(ValueError):
    """Inputs that are there but unusable (corrupt, inconsistent): exit status 1."""


@contextlib.contextmanager
def _about(flag: str, value):
    """Re-raise a file's DataFormatError as a DataError naming the argument and its value."""
    from .data import DataFormatError

    try:
        yield
    except DataFormatError as e:
        inner = "" if Path(e.path) == Path(str(value)) else f"{e.path}: "
        raise DataError(f"{flag} {value}: {inner}{e.problem}") from e


# ---- argument checks -------------------------------------------------------------------------------------------------
def _device_arg(text: str, cmd: str):
    """A torch.device that exists here, else a UsageError naming --device."""
    import torch

    try:
        dev = torch.device(text)
    except (RuntimeError, ValueError) as e:
        raise UsageError(f"pointfusion {cmd}: --device {text}: not a device (cpu, cuda, cuda:1, ...): {e}") from e
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            why = ("this torch has no CUDA support" if torch.version.cuda is None
                   else f"torch.cuda.is_available() is False (torch built for CUDA {torch.version.cuda})")
            raise UsageError(f"pointfusion {cmd}: --device {text}: no CUDA device here ({why}); use --device cpu")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise UsageError(f"pointfusion {cmd}: --device {text}: only {torch.cuda.device_count()} CUDA device(s)")
    elif dev.type == "mps" and not (hasattr(torch.backends, "mps") and torch.backends.mps.is_available()):
        raise UsageError(f"pointfusion {cmd}: --device {text}: MPS is not available here; use --device cpu")
    return dev


def _out_dir_arg(text: str, cmd: str) -> Path:
    """Creates --out (and its parents) and checks that a file can be written there, before any real work."""
    import tempfile

    out = Path(text)
    if out.exists() and not out.is_dir():
        raise UsageError(f"pointfusion {cmd}: --out {text}: exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as e:
        raise UsageError(f"pointfusion {cmd}: --out {text}: cannot write there ({e.strerror or e})") from e
    return out


def _file_arg(text: str, flag: str, cmd: str, *, folder_ok: bool = False) -> Path:
    p = Path(text)
    if not p.exists():
        raise UsageError(f"pointfusion {cmd}: {flag} {text}: no such file or directory")
    if p.is_dir() and not folder_ok:
        raise UsageError(f"pointfusion {cmd}: {flag} {text}: is a folder, not a file")
    return p


def _positive(value: Optional[float], flag: str, cmd: str, *, minimum: float = 0.0) -> Optional[float]:
    import math

    if value is not None and not (math.isfinite(value) and value > minimum):
        raise UsageError(f"pointfusion {cmd}: {flag} {value:g}: must be a finite number > {minimum:g}")
    return value


def _invalid_arg(text: Optional[str], cmd: str):
    if text is None:
        return (65535,)
    if text.strip().lower() in ("", "none"):
        return ()
    try:
        vals = tuple(int(t) for t in text.replace(",", " ").split())
    except ValueError:
        vals = None
    if not vals or any(not 0 < v <= 65535 for v in vals):
        raise UsageError(f"pointfusion {cmd}: --depth-invalid {text!r}: expected stored values 1..65535, comma-"
                         "separated, or 'none' (0 is always invalid)")
    return vals


def _depth_rule(args, cmd: str) -> dict:
    """depth_scale, max_depth and invalid from --sensor, --depth-scale, --max-depth and --depth-invalid."""
    from .data import depth_convention

    conv = {}
    if getattr(args, "sensor", None):
        try:
            conv = depth_convention(args.sensor)
        except ValueError as e:
            raise UsageError(f"pointfusion {cmd}: --sensor {args.sensor}: {e}") from e
    scale = _positive(args.depth_scale, "--depth-scale", cmd)
    max_depth = _positive(args.max_depth, "--max-depth", cmd)
    return {"depth_scale": scale if scale is not None else conv.get("scale"),
            "max_depth": max_depth if max_depth is not None else conv.get("max_depth"),
            "invalid": _invalid_arg(args.depth_invalid, cmd) if args.depth_invalid is not None
            else tuple(conv.get("invalid", (65535,)))}


def _load_checkpoint(args, cmd: str, device):
    """(model, checkpoint folder); a checkpoint that is there but does not load is a DataError."""
    import pickle

    from .checkpoint import CheckpointError
    from .inference import _cached_model, checkpoint_path

    try:
        ckpt_dir = checkpoint_path(args.checkpoint)
    except FileNotFoundError as e:
        raise UsageError(f"pointfusion {cmd}: --checkpoint {args.checkpoint or '(default)'}: {e}") from e
    try:
        return _cached_model(ckpt_dir, device), ckpt_dir
    except (CheckpointError, pickle.UnpicklingError, EOFError) as e:
        raise DataError(f"pointfusion {cmd}: --checkpoint {args.checkpoint or ckpt_dir}: {e}") from e


# ---- values: numbers, intrinsics, sizes, lists -----------------------------------------------------------------------
def _numbers(text: str) -> Optional[List[float]]:
    try:
        return [float(t) for t in text.replace(",", " ").split()]
    except ValueError:
        return None


def _intrinsics_arg(text: str, cmd: str, flag: str = "--intrinsics"):
    """``fx,fy,cx,cy``, 9 numbers (row-major 3x3) or a file -> [3, 3]."""
    import numpy as np

    nums = _numbers(text)
    if nums is None or not nums:
        p = Path(text)
        if not p.is_file():
            raise UsageError(f"pointfusion {cmd}: {flag} {text}: neither numbers (fx,fy,cx,cy) nor an existing file")
        from .data import read_intrinsics
        with _about(flag, text):
            return np.asarray(read_intrinsics(p), dtype=np.float64)
    if len(nums) == 4:
        fx, fy, cx, cy = nums
        K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=np.float64)
    elif len(nums) == 9:
        K = np.array(nums, dtype=np.float64).reshape(3, 3)
    else:
        raise UsageError(f"pointfusion {cmd}: {flag} {text!r}: expected 4 numbers (fx,fy,cx,cy), 9 (a 3x3 "
                         f"matrix, row-major) or a file; got {len(nums)} numbers")
    if not (np.isfinite(K).all() and K[0, 0] > 0 and K[1, 1] > 0 and np.allclose(K[2], [0, 0, 1])):
        raise UsageError(f"pointfusion {cmd}: {flag} {text!r}: not a pinhole matrix [[fx, s, cx], "
                         f"[0, fy, cy], [0, 0, 1]] with fx, fy > 0")
    return K


def _size_arg(text: str, cmd: str):
    nums = _numbers(text)
    if not nums or len(nums) != 2 or min(nums) < 8 or any(n != int(n) for n in nums):
        raise UsageError(f"pointfusion {cmd}: --image-size must be H,W (integers >= 8), got {text!r}")
    return int(nums[0]), int(nums[1])


def _list_arg(text: str) -> List[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


# ---- progress lines and shared parser entries ------------------------------------------------------------------------
def _note(cmd: str):
    def note(msg: str) -> None:
        print(f"pointfusion {cmd}: {msg}", file=sys.stderr, flush=True)
    return note


def _depth_options(p) -> None:
    p.add_argument("--sensor", help="depth conventions of a sensor: kinect, 7scenes, tum, scannet, realsense, arkit, "
                                    "kitti (scale, invalid values, max depth; see the README's table)")
    p.add_argument("--max-depth", dest="max_depth", type=float,
                   help="metres; deeper depth pixels are invalid (default: --sensor's, else no limit)")
    p.add_argument("--depth-invalid", dest="depth_invalid",
                   help="stored depth values meaning 'no measurement' besides 0, comma-separated, or 'none' "
                        "(default 65535, Kinect's and 7-Scenes' code)")


def _max_side_arg(text: str):
    """--max-side of predict and eval: 'auto', 0 or 'full' (full size), an integer >= 8, or a comma-separated list
    of those (the model runs at each; a tuple)."""
    items = text.split(",")
    sides = []
    for item in items:
        item = item.strip()
        if item in ("auto", "full"):
            sides.append(0 if item == "full" else item)
            continue
        try:
            side = int(item)
        except ValueError:
            side = -1
        if side < 0 or 0 < side < 8:
            raise argparse.ArgumentTypeError(f"{text!r}: expected 'auto', 0 or 'full' (full size), an integer >= 8, "
                                             "or a comma-separated list of those (e.g. auto,full)")
        sides.append(side)
    return sides[0] if len(sides) == 1 else tuple(sides)
