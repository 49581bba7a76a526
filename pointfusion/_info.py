"""``pointfusion.info()``: what was built and what is running."""
from __future__ import annotations

import platform

import torch

from ._loader import build_facts

_KEYS = ("CPU", "CUDA", "Meta", "Autograd", "AutocastCUDA", "AutocastCPU")


def registered_ops() -> list[str]:
    """The ops of the ``pointfusion`` library as the dispatcher knows them (schemas of csrc/pointfusion.cpp and
    any op defined from Python), without the namespace: each public op followed by its ``_..._backward`` ops."""
    names = [n.split("::", 1)[1] for n in torch._C._dispatch_get_all_op_names() if n.startswith("pointfusion::")]
    return sorted(names, key=lambda n: (n.lstrip("_"), n))


def _kernels(op: str) -> list[str]:
    name = f"pointfusion::{op}"
    return [key for key in _KEYS if torch._C._dispatch_has_kernel_for_dispatch_key(name, key)]


def info() -> dict:
    """Build and runtime facts: built backends, CUDA architectures, versions, and each op's kernels.

    Returns:
        dict with keys ``version``, ``torch`` (running), ``built_with_torch``, ``backends`` (e.g. ["cpu", "cuda"]),
        ``cuda_architectures`` (e.g. ["90-real"]), ``cuda_compiler``, ``torch_cuda``, ``cuda_available``,
        ``devices``, ``cxx``, ``python`` and ``ops`` ({op: [dispatch keys with a kernel]}).
    """
    from . import __version__, _C, ops  # noqa: F401  (ops: the Python-side registrations info() lists)

    facts = build_facts()
    native = _C.build_info() if _C is not None else {}
    out = {
        "version": __version__,
        "torch": torch.__version__,
        "built_with_torch": facts.get("torch_version"),
        "backends": (["cpu"] + (["cuda"] if facts.get("with_cuda") else [])) if _C is not None else [],
        "cuda_architectures": facts.get("cuda_architectures", []),
        "cuda_compiler": facts.get("cuda_compiler_version") or None,
        "torch_cuda": torch.version.cuda,
        "cuda_available": torch.cuda.is_available(),
        "devices": [torch.cuda.get_device_name(i) for i in range(torch.cuda.device_count())]
        if torch.cuda.is_available() else [],
        "cxx": native.get("cxx", facts.get("cxx_compiler")),
        "python": platform.python_version(),
        "ops": {op: _kernels(op) for op in registered_ops()} if _C is not None else {},
    }
    return out
