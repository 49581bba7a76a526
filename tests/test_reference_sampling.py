"""Tests of the support sampler's reference, pointfusion.reference.sample_support (quantized, random and farthest
point sampling): valid, distinct and padded picks, determinism per seed, the voxel rounds of the quantized method,
and coverage. CPU, float64. pointfusion.ops.sample_support against it: test_sampling.py."""
import pytest
import torch

from pointfusion.reference import sample_support

DT = torch.float64
NAN, INF = float("nan"), float("inf")

METHODS = ["quantized", "random", "fps"]


def ragged_points():
    gen = torch.Generator().manual_seed(9)
    pts = torch.rand(3, 200, 3, generator=gen, dtype=DT)
    lengths = torch.tensor([200, 150, 7])
    pts[0, 5, 1] = NAN
    pts[0, 17] = INF
    pts[1, 3, 2] = -INF
    pts[1, 160:] = NAN  # padding
    pts[2, 0, 0] = NAN  # cloud 2: 6 valid points
    valid = torch.isfinite(pts).all(2) & (torch.arange(200) < lengths[:, None])
    return pts, lengths, valid


def coverage(points, chosen):
    """Largest distance from a point of the cloud to its nearest chosen point."""
    return float((points[:, None] - points[chosen][None]).norm(dim=2).amin(1).amax())


@pytest.mark.parametrize("method", METHODS)
def test_sample_support_valid_distinct_and_padded(method):
    pts, lengths, valid = ragged_points()
    n = 32
    idx = sample_support(pts, n, lengths=lengths, method=method, seed=3)
    assert idx.shape == (3, n) and idx.dtype == torch.int64
    for b in range(3):
        count = min(n, int(valid[b].sum()))
        assert (idx[b, count:] == -1).all()
        chosen = idx[b, :count]
        assert (chosen >= 0).all() and valid[b, chosen].all()
        assert len(set(chosen.tolist())) == count
    assert count == 6 and set(idx[2, :6].tolist()) == set(valid[2].nonzero().flatten().tolist())
    assert sample_support(pts, 0, lengths=lengths, method=method, seed=3).shape == (3, 0)


@pytest.mark.parametrize("method", METHODS)
def test_sample_support_is_deterministic_for_a_seed(method):
    pts, lengths, _ = ragged_points()
    a = sample_support(pts, 32, lengths=lengths, method=method, seed=5)
    assert torch.equal(a, sample_support(pts, 32, lengths=lengths, method=method, seed=5))
    assert not torch.equal(a, sample_support(pts, 32, lengths=lengths, method=method, seed=6))


@pytest.mark.parametrize("seed", range(4))
def test_quantized_first_round_takes_one_point_per_voxel(seed):
    """With at least n occupied voxels of size diag / sqrt(n), the n picks lie in n distinct voxels
    (a uniform random pick of 27 among ~47-point voxels of a 4^3 grid almost surely collides)."""
    gen = torch.Generator().manual_seed(10)
    pts = 0.1 + 0.9 * torch.rand(1, 3000, 3, generator=gen, dtype=DT)
    n = 27
    idx = sample_support(pts, n, seed=seed)[0]
    voxel = float((pts[0].amax(0) - pts[0].amin(0)).norm()) / n ** 0.5
    keys = torch.trunc(pts[0, idx] / voxel)
    assert len(set(map(tuple, keys.tolist()))) == n


def test_quantized_truncates_keys_toward_zero_and_halves_the_voxel():
    """Clusters near x = -0.3 and x = +0.3 (y, z > 0). With n = 2 or 3 the voxel size v exceeds
    0.3, so truncation (not floor) gives both clusters the key 0: round 1 picks one point, and with
    n = 2 the second pick (round 2) can come from the same cluster. With n = 3, round 2 runs at v / 2,
    where the clusters have keys -1 and 1, so it picks one point of each: both clusters, always."""
    gen = torch.Generator().manual_seed(11)
    pts = 0.05 + 0.01 * torch.rand(1, 200, 3, generator=gen, dtype=DT)
    pts[0, :100, 0] -= 0.35
    pts[0, 100:, 0] += 0.25

    def clusters(n, seed):
        return {int(i) // 100 for i in sample_support(pts, n, seed=seed)[0]}

    assert any(len(clusters(2, s)) == 1 for s in range(20))
    assert all(len(clusters(3, s)) == 2 for s in range(20))


def test_quantized_fills_n_with_duplicates_and_coincident_points():
    gen = torch.Generator().manual_seed(12)
    distinct = torch.rand(40, 3, generator=gen, dtype=DT)
    pts = distinct.repeat(5, 1)[None]  # 40 positions, 5 copies each
    idx = sample_support(pts, 100, seed=0)[0]
    assert len(set(idx.tolist())) == 100 and (idx >= 0).all()

    same = torch.full((1, 50, 3), 0.7, dtype=DT)  # zero bounding box
    idx = sample_support(same, 10, seed=0)[0]
    assert len(set(idx.tolist())) == 10 and (idx >= 0).all()
    idx = sample_support(same, 4, lengths=torch.tensor([1]), seed=0)[0]
    assert idx.tolist() == [0, -1, -1, -1]


@pytest.mark.parametrize("method", ["quantized", "fps"])
def test_sample_support_covers_both_clusters(method):
    gen = torch.Generator().manual_seed(13)
    pts = torch.rand(1, 1000, 3, generator=gen, dtype=DT)
    pts[0, 900:] += 10.0  # small far cluster: 10% of the points
    for seed in range(10):
        idx = sample_support(pts, 8, method=method, seed=seed)[0]
        assert (idx < 900).any() and (idx >= 900).any(), seed


@pytest.mark.parametrize("method", METHODS)
def test_sample_support_covers_space_better_than_first_points(method):
    gen = torch.Generator().manual_seed(14)
    pts = torch.rand(2000, 3, generator=gen, dtype=DT)
    pts = pts[pts[:, 0].argsort()]
    n = 64
    first = coverage(pts, torch.arange(n))
    chosen = sample_support(pts[None], n, method=method, seed=0)[0]
    assert coverage(pts, chosen) < 0.5 * first
