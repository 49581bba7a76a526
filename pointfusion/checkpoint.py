"""Checkpoints: atomic, ``torch.load(weights_only=True)``-safe, optionally bfloat16 and sharded, SHA-256 verified.

A checkpoint is a **directory** (what :class:`pointfusion.train.Trainer` writes, what
:func:`pointfusion.load_model` and ``--resume`` read)::

    step_00001875/
      config.json                  the resolved training config (JSON; human-readable)
      model.index.json             shard list with SHA-256 and bytes, dtype, model config, progress
      model.pt                     weights: a flat {name: tensor} dict (or model-00001-of-00003.pt ... when sharded)
      optimizer.index.json + optimizer*.pt   Adam moments as a flat {name: tensor} dict (training state only)
      master.index.json + master*.pt         float32 weights, only when the model shards are stored in bf16
      training_state.pt            progress, optimizer hyper-parameters, scheduler, RNG states (small)

The training state's containers are built here too: :func:`rng_state` / :func:`set_rng_state` (torch CPU and CUDA,
numpy, python generators as tensors, numbers and lists) and :func:`flatten_optimizer_state` /
:func:`unflatten_optimizer_state` (an optimizer ``state_dict`` as the flat ``{"<param id>.<name>": tensor}`` dict
stored in ``optimizer*.pt`` plus the non-tensor entries and param groups kept in ``training_state.pt``).

Every ``.pt`` file holds only tensors, numbers, strings, lists, tuples and dicts, so it loads with
``torch.load(path, weights_only=True)``; weights are saved from the unwrapped module (no ``module.`` prefix).
Every file is written to a temporary name and moved into place with ``os.replace``; the whole directory is
assembled under a temporary name first and renamed in one step, then ``latest.json`` in the parent folder is
replaced to point at it. A crash at any moment leaves either the previous checkpoint or the new one, complete.

Sharding (``max_shard_bytes``) packs tensors greedily, in state-dict order, into files under the limit (the limit
covers the file, container overhead included); one tensor larger than the limit is an error. The index records
each file's SHA-256, checked on load (a truncated or altered shard is reported by name).
"""
from __future__ import annotations

import hashlib
import json
import os
import random
import shutil
from pathlib import Path
from typing import IO, Any, Callable, Dict, Mapping, Optional, Tuple, Union

import numpy as np
import torch
from torch import Tensor

__all__ = ["FORMAT", "atomic_save", "atomic_write_text", "sha256_file", "save_tensors", "load_tensors", "read_index",
           "strip_prefixes", "write_checkpoint_dir", "resolve_checkpoint", "read_latest", "dtype_from_name",
           "rng_state", "set_rng_state", "flatten_optimizer_state", "unflatten_optimizer_state", "CheckpointError"]

PathLike = Union[str, os.PathLike]

FORMAT = "pointfusion-checkpoint"
VERSION = 1
LATEST = "latest.json"
# Bytes a torch.save zip archive adds around the tensor data: per-record headers and 64-byte alignment, the
# pickle, the central directory. Measured (torch 2.13) at about 300 B per tensor + 1.6 KiB per file, plus up to 63 B
# of alignment per tensor; the margins below are about 2x that, and every written shard is checked anyway.
_PER_TENSOR_OVERHEAD = 640
_PER_FILE_OVERHEAD = 4096
_DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}


class CheckpointError(ValueError):
    """A checkpoint is missing, incomplete, corrupt or of another format; the message names the file."""


def _tmp_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # some platforms cannot open directories
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _atomic_write(path: PathLike, write: Callable[[IO], Any], mode: str, **open_kw: Any) -> None:
    """``write(f)`` into a temporary file beside ``path``, flushed and fsynced, then ``os.replace``-d onto ``path``
    (readers never see a partial file; on an error the temporary file is removed and ``path`` is untouched)."""
    path = Path(path)
    tmp = _tmp_name(path)
    try:
        with open(tmp, mode, **open_kw) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def atomic_save(obj: Any, path: PathLike) -> None:
    """``torch.save(obj, path)`` through a temporary file and ``os.replace`` (readers never see a partial file)."""
    _atomic_write(path, lambda f: torch.save(obj, f), "wb")


def atomic_write_text(path: PathLike, text: str) -> None:
    """Writes a text file (UTF-8) through a temporary file and ``os.replace``."""
    _atomic_write(path, lambda f: f.write(text), "w", encoding="utf-8")


def sha256_file(path: PathLike) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def strip_prefixes(state_dict: Mapping[str, Tensor]) -> Dict[str, Tensor]:
    """Removes the ``module.`` (DataParallel/DDP) and ``_orig_mod.`` (``torch.compile``) prefixes of every key."""
    out = {}
    for k, v in state_dict.items():
        while k.startswith(("module.", "_orig_mod.")):
            k = k.split(".", 1)[1]
        out[k] = v
    return out


def _standalone(t: Tensor, dtype: Optional[torch.dtype]) -> Tensor:
    """A contiguous CPU copy owning its storage (``torch.save`` of a view would store the whole base storage)."""
    t = t.detach()
    if dtype is not None and t.is_floating_point():
        t = t.to(dtype)
    return t.to("cpu", copy=True).contiguous()


def save_tensors(folder: PathLike, stem: str, tensors: Mapping[str, Tensor], *,
                 max_shard_bytes: Optional[int] = None, dtype: Optional[torch.dtype] = None,
                 metadata: Optional[dict] = None) -> dict:
    """Writes a flat ``{name: tensor}`` dict as ``stem.pt`` (or shards) plus ``stem.index.json``.

    Args:
        folder: existing directory.
        stem: file name stem (``"model"`` gives ``model.pt`` / ``model-00001-of-00002.pt`` and ``model.index.json``).
        tensors: flat dict of tensors (any device; copied to the CPU).
        max_shard_bytes: shard so that every file is smaller than this many bytes; None for a single file.
        dtype: cast floating-point tensors to this dtype (e.g. ``torch.bfloat16``); integer tensors are kept.
        metadata: JSON-serialisable dict stored in the index (e.g. the model config).

    Returns:
        The index dict (also written to ``stem.index.json``).

    Raises:
        CheckpointError: a single tensor does not fit in ``max_shard_bytes``, or a written shard exceeds it.
    """
    folder = Path(folder)
    items = [(k, _standalone(v, dtype)) for k, v in tensors.items()]
    groups: list = [[]]
    size = _PER_FILE_OVERHEAD
    for name, t in items:
        need = t.numel() * t.element_size() + _PER_TENSOR_OVERHEAD
        if max_shard_bytes is not None:
            if need + _PER_FILE_OVERHEAD > max_shard_bytes:
                raise CheckpointError(f"save_tensors: tensor {name!r} ({need} bytes) does not fit in a shard of "
                                      f"max_shard_bytes={max_shard_bytes}")
            if groups[-1] and size + need > max_shard_bytes:
                groups.append([])
                size = _PER_FILE_OVERHEAD
        groups[-1].append((name, t))
        size += need
    n = len(groups)
    shards = []
    for i, group in enumerate(groups):
        fname = f"{stem}.pt" if n == 1 else f"{stem}-{i + 1:05d}-of-{n:05d}.pt"
        path = folder / fname
        atomic_save({k: t for k, t in group}, path)
        nbytes = path.stat().st_size
        if max_shard_bytes is not None and nbytes >= max_shard_bytes:
            raise CheckpointError(f"save_tensors: shard {path} is {nbytes} bytes, not below "
                                  f"max_shard_bytes={max_shard_bytes} (container overhead underestimated)")
        shards.append({"file": fname, "sha256": sha256_file(path), "bytes": nbytes, "tensors": [k for k, _ in group]})
    index = {"format": FORMAT, "version": VERSION, "stem": stem,
             "dtype": str(dtype).replace("torch.", "") if dtype is not None else None,
             "num_tensors": len(items), "total_bytes": sum(s["bytes"] for s in shards), "shards": shards,
             "metadata": metadata or {}}
    atomic_write_text(folder / f"{stem}.index.json", json.dumps(index, indent=1) + "\n")
    return index


def read_index(folder: PathLike, stem: str) -> dict:
    """Reads and checks ``stem.index.json`` of a checkpoint directory."""
    path = Path(folder) / f"{stem}.index.json"
    if not path.is_file():
        raise CheckpointError(f"checkpoint {folder}: {path.name} is missing (not a pointfusion checkpoint "
                              "directory, or an incomplete copy)")
    try:
        index = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise CheckpointError(f"checkpoint index {path}: not valid JSON ({e})") from e
    if index.get("format") != FORMAT or not isinstance(index.get("shards"), list):
        raise CheckpointError(f"checkpoint index {path}: format is {index.get('format')!r}, expected {FORMAT!r}")
    if index.get("version", 0) > VERSION:
        raise CheckpointError(f"checkpoint index {path}: version {index['version']} is newer than this pointfusion "
                              f"reads ({VERSION}); upgrade pointfusion")
    return index


def load_tensors(folder: PathLike, stem: str, *, verify: bool = True,
                 map_location: Union[str, torch.device] = "cpu") -> Tuple[Dict[str, Tensor], dict]:
    """Reads the tensors written by :func:`save_tensors`.

    Args:
        folder: the checkpoint directory.
        stem: the file stem (``"model"``).
        verify: check each shard's SHA-256 against the index first.
        map_location: where to load the tensors.

    Returns:
        (tensors, index): the flat dict in the saved order (dtype as stored) and the index dict.

    Raises:
        CheckpointError: the index or a shard is missing, a checksum differs, or a shard's tensors differ from the
            index.
    """
    folder = Path(folder)
    index = read_index(folder, stem)
    out: Dict[str, Tensor] = {}
    for shard in index["shards"]:
        path = folder / shard["file"]
        if not path.is_file():
            raise CheckpointError(f"checkpoint {folder}: shard {shard['file']} listed in {stem}.index.json is "
                                  "missing")
        if verify:
            got = sha256_file(path)
            if got != shard["sha256"]:
                raise CheckpointError(f"checkpoint shard {path}: SHA-256 {got} does not match {shard['sha256']} "
                                      f"in {stem}.index.json (corrupt or truncated file)")
        part = torch.load(path, map_location=map_location, weights_only=True)
        if not isinstance(part, dict) or list(part) != list(shard["tensors"]):
            raise CheckpointError(f"checkpoint shard {path}: its tensors differ from those listed in "
                                  f"{stem}.index.json")
        out.update(part)
    return out, index


# ---- checkpoint directories ------------------------------------------------------------------------------------
def write_checkpoint_dir(root: PathLike, name: str, parts: Mapping[str, Any], *, keep_last: int = 0) -> Path:
    """Assembles a checkpoint directory atomically and points ``root/latest.json`` at it.

    Args:
        root: the checkpoints folder (created if needed).
        name: directory name of this checkpoint (e.g. ``"step_00000100"``); an existing one is replaced.
        parts: ``{file name: content}``; a content is ``str`` (written as text), a callable ``f(folder)`` that
            writes its own files there (e.g. :func:`save_tensors`), or any other object (``torch.save``).
        keep_last: keep only this many checkpoint directories listed in ``latest.json``'s history (0: keep all).

    Returns:
        The final directory path.
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    for stale in root.glob(".*.tmp-*"):  # left by a process killed while writing
        shutil.rmtree(stale, ignore_errors=True) if stale.is_dir() else stale.unlink(missing_ok=True)
    final = root / name
    tmp = root / f".{name}.tmp-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    for fname, content in parts.items():
        if callable(content):
            content(tmp)
        elif isinstance(content, str):
            atomic_write_text(tmp / fname, content)
        else:
            atomic_save(content, tmp / fname)
    _fsync_dir(tmp)
    if final.exists():  # the same step saved again (e.g. at a stop right after a periodic save)
        old = root / f".{name}.old-{os.getpid()}"
        os.replace(final, old)
        os.replace(tmp, final)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, final)
    _fsync_dir(root)
    history = [h for h in _read_latest_file(root).get("history", []) if h != name and (root / h).is_dir()]
    history.append(name)
    if keep_last > 0:
        for old_name in history[:-keep_last]:
            shutil.rmtree(root / old_name, ignore_errors=True)
        history = history[-keep_last:]
    atomic_write_text(root / LATEST, json.dumps({"latest": name, "history": history}, indent=1) + "\n")
    return final


def _read_latest_file(root: Path) -> dict:
    path = root / LATEST
    if not path.is_file():
        return {}
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{path}: not valid JSON ({e})") from e


def read_latest(root: PathLike) -> Optional[Path]:
    """The latest complete checkpoint directory under ``root`` (per ``latest.json``), or None."""
    root = Path(root)
    name = _read_latest_file(root).get("latest")
    if name is None or not (root / name).is_dir():
        return None
    return root / name


def resolve_checkpoint(path: PathLike) -> Path:
    """Finds the checkpoint directory a user path means.

    Accepts a checkpoint directory, a file inside one (``model.index.json``, ``model.pt``, ``config.json``), a
    checkpoints folder with ``latest.json``, or a training output directory (its ``checkpoints/latest.json``).

    Raises:
        FileNotFoundError: nothing there, or no checkpoint found in it.
    """
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"checkpoint {p}: no such file or directory")
    if p.is_file():
        p = p.parent
    if (p / "model.index.json").is_file():
        return p
    for root in (p, p / "checkpoints"):
        if (root / LATEST).is_file():
            latest = read_latest(root)
            if latest is not None:
                return latest
    raise FileNotFoundError(f"checkpoint {path}: no model.index.json there, and no checkpoints/latest.json "
                            "pointing at one (give a checkpoint directory such as RUN/checkpoints/step_00001000)")


def dtype_from_name(name: str, what: str) -> torch.dtype:
    """``"float32"`` / ``"bfloat16"`` / ``"float16"`` -> torch dtype; errors name the setting ``what``."""
    if name not in _DTYPES:
        raise ValueError(f"{what}: must be one of {sorted(_DTYPES)}, got {name!r}")
    return _DTYPES[name]


# ---- training state (weights_only-safe containers) ------------------------------------------------------------------
def rng_state() -> dict:
    """The torch (CPU and every CUDA device), numpy and python RNG states as tensors, numbers, strings and lists
    (so ``training_state.pt`` loads with ``weights_only=True``); :func:`set_rng_state` restores them."""
    np_state = np.random.get_state()
    py_state = random.getstate()
    return {"torch": torch.get_rng_state(),
            "cuda": list(torch.cuda.get_rng_state_all()) if torch.cuda.is_available() else [],
            "numpy": {"kind": np_state[0], "keys": torch.from_numpy(np_state[1].astype(np.int64)),
                      "pos": int(np_state[2]), "has_gauss": int(np_state[3]), "cached_gaussian": float(np_state[4])},
            "python": {"version": py_state[0], "state": list(py_state[1]), "gauss_next": py_state[2]}}


def set_rng_state(state: dict) -> None:
    """Restores the generators saved by :func:`rng_state`. The CUDA states are restored only when this process
    sees as many CUDA devices as the saving one did (otherwise the CUDA generators are left as they are)."""
    torch.set_rng_state(state["torch"])
    if state["cuda"] and torch.cuda.is_available() and len(state["cuda"]) == torch.cuda.device_count():
        torch.cuda.set_rng_state_all(state["cuda"])
    n = state["numpy"]
    np.random.set_state((n["kind"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"],
                         n["cached_gaussian"]))
    p = state["python"]
    random.setstate((p["version"], tuple(p["state"]), p["gauss_next"]))


def flatten_optimizer_state(state_dict: Mapping[str, Any]) -> Tuple[Dict[str, Tensor], dict]:
    """Splits an optimizer ``state_dict()`` for storage.

    Returns:
        ``(tensors, rest)``: ``tensors`` the flat ``{"<param id>.<name>": tensor}`` dict of the per-parameter state
        (Adam's moments and steps; written with :func:`save_tensors`), ``rest`` = ``{"param_groups": ...,
        "extra": {"<param id>.<name>": non-tensor value}}`` (small; kept in ``training_state.pt``).
    """
    flat: Dict[str, Tensor] = {}
    extra: Dict[str, Any] = {}
    for pid, st in state_dict["state"].items():
        for k, v in st.items():
            (flat if isinstance(v, Tensor) else extra)[f"{pid}.{k}"] = v
    return flat, {"param_groups": state_dict["param_groups"], "extra": extra}


def unflatten_optimizer_state(tensors: Mapping[str, Tensor], rest: Mapping[str, Any]) -> dict:
    """The optimizer ``state_dict`` that :func:`flatten_optimizer_state` split into ``(tensors, rest)``."""
    state: Dict[int, dict] = {}
    for key, v in list(tensors.items()) + list(rest["extra"].items()):
        pid, name = key.split(".", 1)
        state.setdefault(int(pid), {})[name] = v
    return {"state": state, "param_groups": rest["param_groups"]}
