"""The shared op tester: what every pointfusion op's test file checks, written once.

An op's test file describes the op in an :class:`OpSpec` and instantiates the tester as a class::

    class TestDensifyOp(OpTester):
        spec = OpSpec(name="densify", call=..., reference=..., samples=..., errors=[...], ...)

and pytest collects these checks from it (each skips where the spec gives it nothing to run, saying why):

- ``test_kernels_registered``: the CPU and Meta (fake) kernels, Autograd when differentiable, CUDA where a GPU
  is present, and the reference fallback is off (a missing kernel must never pass through the fallback:
  docs/conventions.md, reference implementations and the fallback).
- ``test_matches_reference[device-dtype-variant]``: every sample's values against the reference (run on the CPU).
- ``test_grad_matches_reference[device]``: gradients against the reference's, float64; or, for an op without
  gradient, that no output requires grad.
- ``test_gradcheck``: ``torch.autograd.gradcheck`` (and gradgradcheck when asked) in float64 on the CPU.
- ``test_opcheck[device]``: ``torch.library.opcheck`` of the raw op on each opcheck sample, and of the op's
  private ops (``_<name>_backward``) on theirs (``private_opcheck_samples``).
- ``test_compile_fullgraph[device]``: ``torch.compile(fullgraph=True)``, static and dynamic shapes, equal to eager.
- ``test_cpu_cuda_parity[dtype]``: the same samples on CPU and CUDA (skips without CUDA), and their gradients
  when the spec gives ``parity_grad_tol``.
- ``test_errors[case]`` and ``test_fake_kernel_errors[case]``: every error message of the raw op, of the public
  wrapper, and of the fake kernel (its twin under FakeTensorMode; cases that read values, or that only one
  backend's kernels check, are left to the kernels).

The op-specific tests (hand-computed values, ties, edge cases, properties) stay as plain functions next to it.
An op whose value tests are its own subclasses :class:`OpErrorTester` instead: registration and error messages.
A public entry composed in Python of other ops, with no dispatcher op of its own (``pointfusion.ops.fkaconv``
over ``fkaconv_stats`` and ``fkaconv_aggregate``), is a ``composite`` spec: its errors run through
``error_call``, eagerly and on fake tensors (its shape, dtype and device checks must not read values, or
torch.compile could not trace them), and ``also_registered`` names the ops whose kernels it needs.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable, Iterable, Optional, Sequence

import pytest
import torch
from torch.utils._pytree import tree_map_only

import pointfusion

from conftest import CUDA_SKIP, HAS_CUDA


@dataclasses.dataclass
class Sample:
    """One call of the public wrapper: ``call(*args, **kwargs)``; ``reference(*args, **kwargs)`` likewise."""

    args: tuple
    kwargs: dict = dataclasses.field(default_factory=dict)

    def to(self, device) -> "Sample":
        move = lambda a: a.to(device) if isinstance(a, torch.Tensor) else a  # noqa: E731
        return Sample(tuple(move(a) for a in self.args), {k: move(v) for k, v in self.kwargs.items()})


@dataclasses.dataclass
class ErrorCase:
    """One error of the raw op: ``args()`` builds its arguments; ``exc`` and ``msg`` (a regex searched after
    ``"pointfusion::<op>: "``) are what it must raise. ``reads_values``: the check reads tensor values (the CPU
    kernel runs it, the fake kernel cannot), so it is not expected of the fake kernel. ``backend_only``: a limit
    of one backend's kernels (e.g. the CPU kernels' largest S), which the fake kernel does not check either.
    The arguments may hold tensors inside lists, tuples and dicts (a weights dict); the fake test converts them
    all."""

    args: Callable[[], tuple]
    exc: type
    msg: str
    reads_values: bool = False
    backend_only: bool = False

    @property
    def fake(self) -> bool:
        """Whether the fake kernel raises it too."""
        return not (self.reads_values or self.backend_only)

    def __repr__(self) -> str:  # the test id
        return self.msg


def _outputs(out) -> list:
    """The tensors of an op's result (a tensor, a tuple or a NamedTuple of tensors)."""
    return [out] if isinstance(out, torch.Tensor) else [o for o in out if isinstance(o, torch.Tensor)]


def default_compare(out, ref, sample: Sample) -> None:
    """Every output tensor close to the reference's (torch's default tolerances of the dtype)."""
    got, want = _outputs(out), _outputs(ref)
    assert len(got) == len(want)
    for g, w in zip(got, want):
        assert g.shape == w.shape and g.dtype == w.dtype, (g.shape, w.shape, g.dtype, w.dtype)
        torch.testing.assert_close(g.cpu(), w.cpu())


@dataclasses.dataclass
class OpSpec:
    """What the tester needs of one op (see the module docstring for what it runs).

    Attributes:
        name: the op, ``torch.ops.pointfusion.<name>``; error messages start with ``pointfusion::<name>: ``.
        call: the public wrapper, ``call(*sample.args, **sample.kwargs)``.
        reference: the oracle with the signature of ``call`` (pointfusion.reference); run on CPU copies.
        samples: ``samples(device, dtype, **variant)`` -> the samples of the value test.
        variants: keyword arguments of ``samples``, one value test each (densify: one per ``sectors``).
        dtypes: the dtypes of the value and parity tests.
        compare: ``compare(out, ref, sample)`` asserts that an output matches the reference.
        grad_args: positions in ``sample.args`` of the differentiable inputs; empty: the op has no gradient,
            and the tester checks that none of its outputs requires grad.
        grad_samples: ``grad_samples(device)`` -> small samples for the gradient tests (gradcheck turns them to
            float64; default: ``samples(device, torch.float64)``).
        gradcheck_samples: ``gradcheck_samples("cpu")`` -> the samples of gradcheck (default: the grad samples).
        grad_of: ``grad_of(out)`` -> the tensors whose gradients are checked (default: the floating outputs);
            e.g. knn masks its +inf distances of missing neighbours.
        grad_tol: ``torch.testing.assert_close`` tolerances of the gradients against the reference's.
        gradgradcheck: also run ``gradgradcheck`` (double backward).
        opcheck_samples: ``opcheck_samples(device)`` -> argument tuples of the raw op for ``opcheck``.
        compile: ``compile(device)`` -> ``(fn, [args, ...])``: ``fn(*args[0])`` is compiled with
            ``fullgraph=True`` static and dynamic; the other argument tuples (new shapes) run through the dynamic
            graph. Every output must equal eager exactly.
        parity_samples: ``parity_samples(dtype)`` -> CPU samples for the CPU/CUDA parity test (None: the op's
            file has its own parity tests).
        parity_compare: ``parity_compare(cuda_out, cpu_out, sample)`` (default ``compare``).
        parity_grad_tol: ``parity_grad_tol(dtype)`` -> ``assert_close`` tolerances; when given, the parity test also
            compares the gradients (of ``grad_of`` w.r.t. ``grad_args``, one random cotangent) of the two backends.
        private_opcheck_samples: ``private_opcheck_samples(device)`` -> ``(op name, args)`` pairs: ``opcheck`` of the
            op's private ops (``_<name>_backward``, which have no spec of their own) in ``test_opcheck``.
        errors: the error cases of the raw op.
        error_call: ``error_call(*raw_args)`` calls the public wrapper with the raw op's arguments, so each error
            case is also checked through it (None: raw op only). For a composite, the entry itself.
        kernels: dispatch keys that must have a kernel (CUDA is added when a GPU is present).
        composite: ``name`` is a public entry composed in Python of other ops, with no
            ``torch.ops.pointfusion.<name>`` (its checks raise ``pointfusion::<name>: ...`` all the same): the error
            cases run through ``error_call``, and their fake twins through it on fake tensors.
        also_registered: further dispatcher ops that must have the same kernels: the op's private ops
            (``_<name>_backward``) or, for a composite, the ops it runs.
    """

    name: str
    call: Optional[Callable] = None
    reference: Optional[Callable] = None
    samples: Optional[Callable[..., Iterable[Sample]]] = None
    variants: Sequence[dict] = ({},)
    dtypes: Sequence[torch.dtype] = (torch.float32, torch.float64)
    compare: Callable[[Any, Any, Sample], None] = default_compare
    grad_args: Sequence[int] = ()
    grad_samples: Optional[Callable[[str], Iterable[Sample]]] = None
    gradcheck_samples: Optional[Callable[[str], Iterable[Sample]]] = None
    grad_of: Optional[Callable[[Any], Sequence[torch.Tensor]]] = None
    grad_tol: dict = dataclasses.field(default_factory=dict)
    gradgradcheck: bool = False
    opcheck_samples: Optional[Callable[[str], Iterable[tuple]]] = None
    compile: Optional[Callable[[str], tuple]] = None
    parity_samples: Optional[Callable[[torch.dtype], Iterable[Sample]]] = None
    parity_compare: Optional[Callable[[Any, Any, Sample], None]] = None
    parity_grad_tol: Optional[Callable[[torch.dtype], dict]] = None
    private_opcheck_samples: Optional[Callable[[str], Iterable[tuple[str, tuple]]]] = None
    errors: Sequence[ErrorCase] = ()
    error_call: Optional[Callable] = None
    kernels: Sequence[str] = ("CPU", "Meta")
    composite: bool = False
    also_registered: Sequence[str] = ()

    def __post_init__(self):
        if self.composite and self.error_call is None:
            raise ValueError(f"OpSpec {self.name}: a composite entry needs error_call (it has no raw op)")

    @property
    def op(self):
        """The raw op, ``torch.ops.pointfusion.<name>.default``; None for a composite entry."""
        return None if self.composite else getattr(torch.ops.pointfusion, self.name).default

    @property
    def registered(self) -> list[str]:
        """The dispatcher ops whose kernels ``test_kernels_registered`` checks."""
        return ([] if self.composite else [self.name]) + [o for o in self.also_registered if o != self.name]

    @property
    def prefix(self) -> str:
        return f"pointfusion::{self.name}: .*"


class OpErrorTester:
    """The registration and error-message checks alone, for an op whose value tests are written out in its file
    (the spec then needs only ``name``, ``errors``, ``error_call`` and ``kernels``)."""

    spec: OpSpec

    def pytest_generate_tests(self, metafunc):
        # pytest calls this for every test method of the class: the dtypes and error cases come from the spec.
        spec = type(self).spec
        if "dtype" in metafunc.fixturenames:
            metafunc.parametrize("dtype", list(spec.dtypes), ids=[str(d).replace("torch.", "") for d in spec.dtypes])
        if "variant" in metafunc.fixturenames:
            ids = [",".join(f"{k}={v}" for k, v in v.items()) or "all" for v in spec.variants]
            metafunc.parametrize("variant", list(spec.variants), ids=ids)
        if "error_case" in metafunc.fixturenames:
            cases = list(spec.errors)
            if metafunc.function.__name__ == "test_fake_kernel_errors":
                cases = [c for c in cases if c.fake]
            metafunc.parametrize("error_case", cases, ids=[repr(c) for c in cases])

    # ---- registration --------------------------------------------------------------------------------------------
    def test_kernels_registered(self):
        spec = self.spec
        keys = list(spec.kernels) + (["Autograd"] if spec.grad_args else []) + (["CUDA"] if HAS_CUDA else [])
        info = pointfusion.info()["ops"]
        assert spec.registered, f"{spec.name}: no op to check"
        for op in spec.registered:
            for key in keys:
                assert torch._C._dispatch_has_kernel_for_dispatch_key(f"pointfusion::{op}", key), (op, key)
            assert "CPU" in info[op], op
        assert not pointfusion._config.reference_requested()

    # ---- error messages: the raw op, the wrapper, the fake kernel ----------------------------------------------------
    def test_errors(self, error_case):
        spec = self.spec
        args = error_case.args()
        if spec.op is not None:
            with pytest.raises(error_case.exc, match=spec.prefix + error_case.msg):
                spec.op(*args)
        if spec.error_call is not None:
            with pytest.raises(error_case.exc, match=spec.prefix + error_case.msg):
                spec.error_call(*args)

    def test_fake_kernel_errors(self, error_case):
        # the fake kernel (torch.compile / meta) raises the same errors as the C++ checks; a composite entry's
        # Python checks raise theirs on fake tensors too (they read no values)
        from torch._subclasses.fake_tensor import FakeTensorMode

        spec = self.spec
        args = error_case.args()
        call = spec.op if spec.op is not None else spec.error_call
        with FakeTensorMode() as mode:
            fake = tree_map_only(torch.Tensor, mode.from_tensor, args)
            with pytest.raises(error_case.exc, match=spec.prefix + error_case.msg):
                call(*fake)


class OpTester(OpErrorTester):
    """Every shared check; a test file subclasses it as ``Test<Op>`` with a class attribute ``spec``."""

    # ---- values and gradients against the reference --------------------------------------------------------------
    def test_matches_reference(self, device, dtype, variant):
        spec = self.spec
        n = 0
        for s in spec.samples(device, dtype, **variant):
            out = spec.call(*s.args, **s.kwargs)
            cpu = s.to("cpu")
            spec.compare(out, spec.reference(*cpu.args, **cpu.kwargs), s)
            n += 1
        assert n > 0, "no samples"

    def _grad_samples(self, device):
        spec = self.spec
        return spec.grad_samples(device) if spec.grad_samples else spec.samples(device, torch.float64)

    @staticmethod
    def _with_grad(s: Sample, positions) -> tuple[list, list]:
        args = list(s.args)
        leaves = []
        for i in positions:
            args[i] = args[i].detach().clone().requires_grad_()
            leaves.append(args[i])
        return args, leaves

    def test_grad_matches_reference(self, device):
        spec = self.spec
        for s in self._grad_samples(device):
            if not spec.grad_args:  # an op without gradient: its outputs never require grad
                args = [a.detach().clone().requires_grad_() if isinstance(a, torch.Tensor) and a.is_floating_point()
                        else a for a in s.args]
                assert not any(o.requires_grad for o in _outputs(spec.call(*args, **s.kwargs)))
                continue
            args, leaves = self._with_grad(s, spec.grad_args)
            outs = self._grad_of(spec.call(*args, **s.kwargs))
            gens = [torch.Generator().manual_seed(k) for k in range(len(outs))]
            cot = [torch.randn(o.shape, generator=g, dtype=o.dtype).to(o.device) for o, g in zip(outs, gens)]
            got = torch.autograd.grad(outs, leaves, cot, allow_unused=True)
            cpu = s.to("cpu")
            rargs, rleaves = self._with_grad(cpu, spec.grad_args)
            routs = self._grad_of(spec.reference(*rargs, **cpu.kwargs))
            want = torch.autograd.grad(routs, rleaves, [c.cpu() for c in cot], allow_unused=True)
            for g, w in zip(got, want):
                if w is None:
                    assert g is None or not g.any()
                else:
                    torch.testing.assert_close(g.cpu(), w, **spec.grad_tol)

    def _grad_of(self, out) -> list:
        if self.spec.grad_of is not None:
            return list(self.spec.grad_of(out))
        return [o for o in _outputs(out) if o.requires_grad]

    def test_gradcheck(self):
        spec = self.spec
        if not spec.grad_args:
            pytest.skip(f"{spec.name} has no gradient (test_grad_matches_reference checks that)")
        samples = spec.gradcheck_samples("cpu") if spec.gradcheck_samples else self._grad_samples("cpu")
        for s in samples:
            s = Sample(tuple(a.double() if isinstance(a, torch.Tensor) and a.is_floating_point() else a
                             for a in s.args), s.kwargs)
            args, leaves = self._with_grad(s, spec.grad_args)

            def fn(*xs, args=args, kwargs=s.kwargs):
                full = list(args)
                for i, x in zip(spec.grad_args, xs):
                    full[i] = x
                return tuple(self._grad_of(spec.call(*full, **kwargs)))

            assert torch.autograd.gradcheck(fn, tuple(leaves))
            if spec.gradgradcheck:
                assert torch.autograd.gradgradcheck(fn, tuple(leaves))

    # ---- torch.library.opcheck, torch.compile ---------------------------------------------------------------------
    def test_opcheck(self, device):
        spec = self.spec
        if spec.opcheck_samples is None and spec.private_opcheck_samples is None:
            pytest.skip("no opcheck samples")
        for args in spec.opcheck_samples(device) if spec.opcheck_samples is not None else ():
            torch.library.opcheck(spec.op, args)
        n = 0
        for name, args in spec.private_opcheck_samples(device) if spec.private_opcheck_samples is not None else ():
            assert name in spec.also_registered, f"{name} must be in also_registered of {spec.name}"
            torch.library.opcheck(getattr(torch.ops.pointfusion, name).default, args)
            n += 1
        assert spec.private_opcheck_samples is None or n > 0, "no private opcheck samples"

    def test_compile_fullgraph(self, device):
        spec = self.spec
        if spec.compile is None:
            pytest.skip("no compile case")
        fn, cases = spec.compile(device)
        eager = fn(*cases[0])
        for dynamic in (False, True):
            out = torch.compile(fn, fullgraph=True, backend="aot_eager", dynamic=dynamic)(*cases[0])
            assert all(torch.equal(a, b) for a, b in zip(_outputs(out), _outputs(eager)))
        for args in cases[1:]:
            out = torch.compile(fn, fullgraph=True, backend="aot_eager", dynamic=True)(*args)
            assert all(torch.equal(a, b) for a, b in zip(_outputs(out), _outputs(fn(*args))))

    # ---- CPU / CUDA parity -------------------------------------------------------------------------------------------
    @CUDA_SKIP
    @pytest.mark.cuda
    def test_cpu_cuda_parity(self, dtype):
        spec = self.spec
        if spec.parity_samples is None:
            pytest.skip(f"the parity tests of {spec.name} are in its test file")
        compare = spec.parity_compare or spec.compare
        for s in spec.parity_samples(dtype):
            cpu = spec.call(*s.args, **s.kwargs)
            g = s.to("cuda")
            compare(spec.call(*g.args, **g.kwargs), cpu, s)
            if spec.parity_grad_tol is not None:
                self._grad_parity(s, g, spec.parity_grad_tol(dtype))

    def _vjp(self, s: Sample, cotangents=None) -> tuple[list, list]:
        """Gradients of ``grad_of(call(s))`` w.r.t. ``grad_args`` for the given cotangents (default: seeded
        random, made on the CPU); returns (gradients, cotangents on the CPU)."""
        spec = self.spec
        args, leaves = self._with_grad(s, spec.grad_args)
        outs = self._grad_of(spec.call(*args, **s.kwargs))
        if cotangents is None:
            gens = [torch.Generator().manual_seed(k) for k in range(len(outs))]
            cotangents = [torch.randn(o.shape, generator=g, dtype=o.dtype) for o, g in zip(outs, gens)]
        grads = torch.autograd.grad(outs, leaves, [c.to(o.device) for c, o in zip(cotangents, outs)],
                                    allow_unused=True)
        return list(grads), cotangents

    def _grad_parity(self, cpu_sample: Sample, other: Sample, tol: dict) -> None:
        """The gradients on ``other``'s device equal the CPU's (within ``tol``; None or 0 both where unused)."""
        assert self.spec.grad_args, f"{self.spec.name}: parity_grad_tol needs grad_args"
        want, cot = self._vjp(cpu_sample)
        got, _ = self._vjp(other, cot)
        for i, (g, w) in enumerate(zip(got, want)):
            if w is None:
                assert g is None or not g.any(), i
            else:
                torch.testing.assert_close(g.cpu(), w, **tol, msg=lambda m, i=i: f"gradient {i}: {m}")
