"""FKAConv's errors beyond the op tester (every error message of ops.fkaconv and of the raw ops, with their fake-kernel
twins, is checked by the tester: tests/test_fkaconv.py, tests/test_fkaconv_ops.py): nn.FKAConv's arguments, the
CUDA device checks and unchecked values, and the value-check switch (pointfusion.set_value_checks / value_checks /
value_checks_enabled) with its deprecated names (set_validation / validation / validation_enabled,
POINTFUSION_VALIDATE), which warn once and still work."""
from __future__ import annotations

import importlib
import warnings

import pytest
import torch
from torch.testing import assert_close

import pointfusion
from pointfusion import _config
from pointfusion.nn import FKAConv
from pointfusion.ops import fkaconv

from conftest import CUDA_SKIP
from fkaconv_cases import AGG_ARGS, STATS_ARGS, fkaconv_args, op_inputs


# ---- nn.FKAConv, CUDA ---------------------------------------------------------------------------------------------
def test_module_errors():
    with pytest.raises(ValueError, match="in_channels must be a positive int, got 0"):
        FKAConv(0, 4)
    with pytest.raises(ValueError, match="neighbors must be a positive int"):
        FKAConv(4, 4, neighbors=2.5)
    conv = FKAConv(4, 5)
    with pytest.raises(RuntimeError, match=r"pointfusion::fkaconv: weights\['cv_weight'\] must be"):
        conv(torch.randn(2, 3, 40), torch.rand(2, 3, 40))  # 3 channels into a 4-channel layer


@CUDA_SKIP
@pytest.mark.cuda
def test_fkaconv_cuda_errors_and_validation():
    a = {k: (v.cuda() if isinstance(v, torch.Tensor) else v) for k, v in fkaconv_args().items()}
    w = {k: (v.cuda() if v is not None else None) for k, v in a["weights"].items()}
    with pytest.raises(RuntimeError, match=r"pointfusion::fkaconv: x must be on the device of pos \(cuda:0\)"):
        fkaconv(a["x"].cpu(), a["pos"], a["support"], a["idx"], w)
    with pytest.raises(RuntimeError, match=r"pointfusion::fkaconv: weights\['fc1'\] must be on the device of pos"):
        fkaconv(a["x"], a["pos"], a["support"], a["idx"], {**w, "fc1": w["fc1"].cpu()})
    bad = a["idx"].clone()
    bad[0, 0, 0] = 40
    with pytest.raises(ValueError, match=r"idx must lie in \[-1, N\) = \[-1, 40\)"):
        fkaconv(a["x"], a["pos"], a["support"], bad, w)
    with pointfusion.value_checks(False):  # unchecked: out of range is memory-safe and means missing
        out, _ = fkaconv(a["x"], a["pos"], a["support"], bad, w)
    ref, _ = fkaconv(a["x"], a["pos"], a["support"], torch.where(bad >= 40, -1, bad), w)
    assert_close(out, ref)
    t = op_inputs(S=8, dtype=torch.float32, device="cuda")
    with pytest.raises(RuntimeError, match="pointfusion::fkaconv_stats: the CUDA kernels support S = 16"):
        torch.ops.pointfusion.fkaconv_stats(*(t[k] for k in STATS_ARGS))
    t = op_inputs(dtype=torch.float32, device="cuda")
    with pytest.raises(RuntimeError, match="pointfusion::fkaconv_aggregate: x must be on the device of u"):
        torch.ops.pointfusion.fkaconv_aggregate(*(t[k].cpu() if k == "x" else t[k] for k in AGG_ARGS))


# ---- the value-check switch (pointfusion._config) and its deprecated names ------------------------------------------
def _unchecked_idx_runs(mod, monkeypatch) -> bool:
    """Whether ops.fkaconv on the accelerator path (the CPU made to behave like CUDA) accepts an out-of-range idx,
    i.e. skips its syncing value checks; it then treats the index as missing."""
    a = fkaconv_args()
    N = a["pos"].shape[2]
    bad = a["idx"].clone()
    bad[0, 0, 0] = N
    with monkeypatch.context() as m:
        m.setattr(mod, "_ALWAYS_CHECKED", ())
        try:
            out, _ = fkaconv(a["x"], a["pos"], a["support"], bad, a["weights"])
        except ValueError as err:
            assert "idx must lie in [-1, N)" in str(err)
            return False
    assert_close(out, fkaconv(a["x"], a["pos"], a["support"], torch.where(bad >= N, -1, bad), a["weights"])[0])
    return True


def test_value_checks_switch(monkeypatch):
    mod = importlib.import_module("pointfusion.ops.fkaconv")  # the module (pointfusion.ops.fkaconv is the function)
    assert pointfusion.value_checks_enabled() and not _unchecked_idx_runs(mod, monkeypatch)  # on by default
    with pointfusion.value_checks(False):
        assert not pointfusion.value_checks_enabled() and not _config.syncing_checks_active()
        assert _unchecked_idx_runs(mod, monkeypatch)
    assert pointfusion.value_checks_enabled()
    pointfusion.set_value_checks(False)
    try:
        assert _unchecked_idx_runs(mod, monkeypatch)
    finally:
        pointfusion.set_value_checks(True)
    assert not _unchecked_idx_runs(mod, monkeypatch)
    on, off = {}, {"POINTFUSION_VALUE_CHECKS": "0"}
    assert _config._value_checks_from_env(on) and not _config._value_checks_from_env(off)
    assert not _config._value_checks_from_env({"POINTFUSION_VALUE_CHECKS": "false"})


def test_value_checks_deprecated_names_warn_once_and_work(monkeypatch):
    mod = importlib.import_module("pointfusion.ops.fkaconv")
    monkeypatch.setattr(_config, "_warned_deprecated", set())
    assert set(pointfusion._DEPRECATED) == set(_config.DEPRECATED_NAMES)  # the package's lazy names: the same list
    for old, new in _config.DEPRECATED_NAMES.items():
        assert old not in pointfusion.__all__ and new in pointfusion.__all__
        message = rf"pointfusion\.{old} is deprecated, use pointfusion\.{new}"
        with pytest.warns(DeprecationWarning, match=message) as rec:
            alias = getattr(pointfusion, old)
            result = alias(False) if old != "validation_enabled" else alias()
        assert len(rec) == 1 and rec[0].filename == __file__  # attributed to the caller's line
        if old == "validation":  # the context manager
            with result:
                assert not pointfusion.value_checks_enabled() and _unchecked_idx_runs(mod, monkeypatch)
            assert pointfusion.value_checks_enabled()
        elif old == "set_validation":
            try:
                assert not pointfusion.value_checks_enabled() and _unchecked_idx_runs(mod, monkeypatch)
            finally:
                pointfusion.set_value_checks(True)
        else:
            assert result is True
    with warnings.catch_warnings():  # once: the second use is silent
        warnings.simplefilter("error")
        with pointfusion.validation(False):
            assert not pointfusion.validation_enabled()
        pointfusion.set_validation(True)
        assert pointfusion.validation_enabled()
    # the old environment variable: still read (when the new one is unset), and warns once
    with pytest.warns(DeprecationWarning, match="POINTFUSION_VALIDATE is deprecated, use POINTFUSION_VALUE_CHECKS"):
        assert not _config._value_checks_from_env({"POINTFUSION_VALIDATE": "0"})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert _config._value_checks_from_env({"POINTFUSION_VALIDATE": "0", "POINTFUSION_VALUE_CHECKS": "1"})
