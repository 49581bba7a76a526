"""pointfusion.ops.sample_support against its oracle pointfusion.reference.sample_support: the same indices for
the same seed (duplicates, exact zeros on both sides of the truncation, tiny and coincident clouds, NaN points,
lengths). CPU, a second."""
import pytest
import torch

from pointfusion import reference
from pointfusion.ops import sample_support


def clouds():
    g = torch.Generator().manual_seed(0)
    base = torch.randn(3, 200, 3, generator=g, dtype=torch.float64)
    nan = base.clone()
    nan[:, ::7] = float("nan")
    yield "gaussian", base, None
    yield "float32", base.float(), torch.tensor([200, 57, 0])
    yield "duplicates", (base * 3).round() / 4, torch.tensor([150, 200, 3])
    yield "tiny", base * 1e-30, None
    yield "coincident", torch.ones(2, 40, 3), None
    yield "nan", nan, torch.tensor([200, 100, 9])
    yield "empty", torch.zeros(2, 0, 3), None


@pytest.mark.parametrize("method", ["quantized", "random", "fps"])
@pytest.mark.parametrize("n", [0, 1, 16, 64, 250])
def test_sample_support_matches_the_reference(method, n):
    for name, pts, lengths in clouds():
        for seed in (0, 3):
            got = sample_support(pts, n, lengths=lengths, method=method, seed=seed)
            want = reference.sample_support(pts, n, lengths=lengths, method=method, seed=seed)
            assert torch.equal(got, want), (name, seed)
