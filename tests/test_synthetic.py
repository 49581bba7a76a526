"""Synthetic scenes: determinism, exact depth, value ranges, sensor model, dataset wrapper, CPU/GPU code path."""
from __future__ import annotations

import pytest
import torch

from conftest import CUDA_SKIP
from pointfusion.data import SPLIT_SEED_BASE, SyntheticDataset, SyntheticScenes, depth_to_points

SIZE = (40, 56)


def _world_points(scenes: SyntheticScenes, out: dict, b: int) -> torch.Tensor:
    """The exact depth of image b back-projected to the world frame, float64 [N, 3] (valid pixels only)."""
    scene = scenes._sample(int(out["seed"][b]))
    pts = depth_to_points(out["depth_exact"][b, 0].double(), out["intrinsics"][b].double())
    return pts @ scene["R"].T + scene["cam"], scene


def _surface_distance(p: torch.Tensor, scene: dict, kind: str) -> torch.Tensor:
    """Distance of each world point to the nearest surface of the scene (analytic signed-distance functions)."""
    geo = scene["geo"]
    dists = []
    if kind == "indoor":
        size = torch.stack([geo[1, 1], geo[3, 2], geo[5, 3]])
        dists.append(torch.minimum(p.abs(), (p - size).abs()).amin(-1))
    else:
        dists.append(p[:, 1].abs())  # ground
        c, h = geo[1, 1:4], geo[1, 4:7]
        dists.append(((p[:, [0, 2]] - c[[0, 2]]).norm(dim=-1) - h[0]).abs())  # far background wall
    for row in geo:
        kind_id, c, h, yaw, active = int(row[0]), row[1:4], row[4:7], float(row[7]), row[11] > 0
        if not active or kind_id == 0 or kind_id == 4:
            continue
        rel = p - c
        if kind_id == 1:  # box, yawed about y
            cs, sn = torch.cos(torch.tensor(yaw, dtype=p.dtype)), torch.sin(torch.tensor(yaw, dtype=p.dtype))
            loc = torch.stack([cs * rel[:, 0] - sn * rel[:, 2], rel[:, 1], sn * rel[:, 0] + cs * rel[:, 2]], -1)
            q = loc.abs() - h
            sdf = q.clamp_min(0).norm(dim=-1) + q.amax(-1).clamp_max(0)
        elif kind_id == 2:  # vertical cylinder
            q = torch.stack([rel[:, [0, 2]].norm(dim=-1) - h[0], rel[:, 1].abs() - h[1]], -1)
            sdf = q.clamp_min(0).norm(dim=-1) + q.amax(-1).clamp_max(0)
        else:  # sphere
            sdf = rel.norm(dim=-1) - h[0]
        dists.append(sdf.abs())
    return torch.stack(dists, -1).amin(-1)


@pytest.mark.parametrize("kind", ["indoor", "outdoor"])
def test_depth_is_exact_on_the_hit_surfaces(kind):
    scenes = SyntheticScenes(kind, SIZE, sensor_noise=False, holes=False)
    out = scenes.render([0, 1, 2])
    for b in range(3):
        world, scene = _world_points(scenes, out, b)
        z = out["depth_exact"][b, 0][out["depth_exact"][b, 0] > 0].double()
        dist = _surface_distance(world, scene, kind)
        assert (dist <= 1e-4 * z + 1e-4).all(), f"seed {b}: {float(dist.max())} m off the nearest surface"
    if kind == "indoor":
        assert (out["depth_exact"] > 0).all()  # a closed room: every ray hits something
    # with the sensor model off the sensor depth is the exact one
    torch.testing.assert_close(out["depth"], out["depth_exact"], rtol=0, atol=0)


def test_outputs_shapes_ranges_and_intrinsics():
    out = SyntheticScenes("indoor", SIZE).render([4, 5])
    assert out["rgb"].shape == (2, 3, *SIZE) and out["rgb"].dtype == torch.float32
    assert out["depth"].shape == (2, 1, *SIZE) and out["valid"].dtype == torch.bool
    assert out["intrinsics"].shape == (2, 3, 3) and out["seed"].tolist() == [4, 5]
    assert 0 <= float(out["rgb"].min()) and float(out["rgb"].max()) <= 1
    d = out["depth"]
    assert torch.isfinite(d).all() and (d >= 0).all()
    assert torch.equal(out["valid"], d > 0) and 0.5 < float(out["valid"].float().mean()) < 1.0
    K = out["intrinsics"]
    assert (K[:, 0, 0] > 0).all() and (K[:, 0, 2] > 0).all() and (K[:, 0, 2] < SIZE[1]).all()
    assert (K[:, 2] == torch.tensor([0.0, 0.0, 1.0])).all()
    assert float(out["rgb"].std()) > 0.02  # not a blank image


def test_deterministic_per_seed_and_independent_of_the_batch():
    scenes = SyntheticScenes("indoor", SIZE)
    a = scenes.render([7, 3])
    b = SyntheticScenes("indoor", SIZE).render([3])
    for k in ("rgb", "depth", "depth_exact", "intrinsics"):
        torch.testing.assert_close(a[k][1:], b[k], rtol=0, atol=1e-6)
    c = scenes.render([8])
    assert not torch.equal(c["depth_exact"], b["depth_exact"])
    g1, g2 = torch.Generator().manual_seed(11), torch.Generator().manual_seed(11)
    x, y = scenes.render(generator=g1, batch=2), scenes.render(generator=g2, batch=2)
    assert torch.equal(x["seed"], y["seed"]) and torch.equal(x["rgb"], y["rgb"])


def test_sensor_model_noise_and_holes():
    exact = SyntheticScenes("indoor", SIZE, holes=False)
    out = exact.render(list(range(4)))
    err = out["depth"] - out["depth_exact"]
    rel = (err / out["depth_exact"]).abs()
    assert float(rel.max()) < 0.2 and float(rel.mean()) > 1e-5  # noisy, but only a little
    assert abs(float(err.mean())) < 0.01
    holes = SyntheticScenes("indoor", SIZE).render(list(range(8)))
    z = holes["depth_exact"]
    pad = torch.nn.functional.pad(z, (1, 1, 1, 1), mode="replicate")
    jump = torch.stack([(pad[..., 1 + dy:1 + dy + SIZE[0], 1 + dx:1 + dx + SIZE[1]] - z).abs()
                        for dy in (-1, 0, 1) for dx in (-1, 0, 1)]).amax(0) / z
    edge = jump > 0.1
    invalid = ~holes["valid"]
    assert edge.any() and float(invalid[edge].float().mean()) > 2 * float(invalid[~edge].float().mean())


def test_outdoor_has_sky_ground_and_far_depth():
    out = SyntheticScenes("outdoor", SIZE, holes=False).render(list(range(4)))
    z = out["depth_exact"]
    assert bool((z[:, :, 0] == 0).any())  # sky in the top row of some image
    assert bool((z[:, :, -1] > 0).all())  # ground in every bottom row
    assert float(z.max()) > 30  # street scenes reach far


def test_doorways_open_rooms_onto_deeper_space_and_keep_the_rest():
    seeds = list(range(12))
    closed = SyntheticScenes("indoor", SIZE, sensor_noise=False, holes=False).render(seeds)
    scenes = SyntheticScenes("indoor", SIZE, sensor_noise=False, holes=False, doorways=1.0)
    opened = scenes.render(seeds)
    # the intrinsics and every draw outside the doorway's own generator are the same
    assert torch.equal(opened["intrinsics"], closed["intrinsics"])
    for b in range(len(seeds)):  # exact depth on the moved walls and the partition; still a closed volume
        world, scene = _world_points(scenes, opened, b)
        z = opened["depth_exact"][b, 0].double()
        assert (_surface_distance(world, scene, "indoor") <= 1e-4 * z[z > 0] + 1e-4).all(), f"seed {b}"
        size = torch.stack([scene["geo"][1, 1], scene["geo"][3, 2], scene["geo"][5, 3]])
        assert ((scene["cam"] > 0) & (scene["cam"] < size)).all()
    assert (opened["depth_exact"] > 0).all()
    farther = (opened["depth_exact"] > 1.3 * closed["depth_exact"]).float().mean((1, 2, 3))
    assert int((farther > 0.05).sum()) >= 3  # some views look through the opening
    # doorways=0 is the scenes of before the option; 0.5 opens some rooms and leaves the others as they were
    half = SyntheticScenes("indoor", SIZE, sensor_noise=False, holes=False, doorways=0.5).render(seeds)
    same = [torch.equal(half["depth_exact"][b], closed["depth_exact"][b]) for b in range(len(seeds))]
    assert 0 < sum(same) < len(seeds)
    street = SyntheticScenes("outdoor", SIZE, doorways=1.0).render([3])  # streets have no rooms to open
    assert torch.equal(street["depth"], SyntheticScenes("outdoor", SIZE).render([3])["depth"])


def test_scene_options_and_errors():
    flat = SyntheticScenes("indoor", SIZE, max_objects=(0, 0, 0), shadows=False)
    assert flat.render([1])["rgb"].shape == (1, 3, *SIZE)
    with pytest.raises(ValueError, match="kind"):
        SyntheticScenes("space")
    with pytest.raises(ValueError, match=r"doorways must be a probability in \[0, 1\], got 1.5"):
        SyntheticScenes("indoor", SIZE, doorways=1.5)
    with pytest.raises(ValueError, match="seeds"):
        flat.render([-1])
    with pytest.raises(ValueError, match="generator and batch"):
        flat.render()


def test_dataset_maps_indices_to_disjoint_seeds():
    train = SyntheticDataset(length=5, image_size=SIZE)
    test = SyntheticDataset(length=5, split="test", image_size=SIZE)
    item = train[2]
    assert item["rgb"].shape == (3, *SIZE) and item["depth"].shape == (1, *SIZE) and item["intrinsics"].shape == (3, 3)
    assert int(item["seed"]) == train.seed(2) == SPLIT_SEED_BASE["train"] + 2
    assert test.seed(2) == SPLIT_SEED_BASE["test"] + 2 and test.seed(2) != train.seed(2)
    torch.testing.assert_close(SyntheticDataset(length=5, image_size=SIZE)[2]["depth"], item["depth"])
    assert len(train) == 5
    with pytest.raises(IndexError):
        train[5]
    marked = SyntheticDataset(length=1, image_size=SIZE, transform=lambda s: {**s, "tag": 1})
    assert marked[0]["tag"] == 1
    sizes = [(24, 32), (32, 24), (40, 56)]
    mixed = SyntheticDataset(length=12, image_sizes=sizes)
    seen = [tuple(mixed[i]["rgb"].shape[1:]) for i in range(12)]
    assert set(seen) <= set(sizes) and len(set(seen)) > 1
    assert seen == [tuple(mixed[i]["rgb"].shape[1:]) for i in range(12)]  # fixed by the seed


def test_photo_textures_change_only_some_surfaces(tmp_path):
    import numpy as np

    stripes = np.zeros((64, 80, 3), np.uint8)
    stripes[..., 0], stripes[::8] = 255, 0
    plain = SyntheticScenes("indoor", SIZE).render(list(range(6)))
    photo = SyntheticScenes("indoor", SIZE, photo_textures=[stripes]).render(list(range(6)))
    assert torch.equal(plain["depth_exact"], photo["depth_exact"])  # same scenes, geometry untouched
    changed = [(plain["rgb"][i] - photo["rgb"][i]).abs().amax(0) > 0.05 for i in range(6)]
    assert any(c.any() for c in changed) and not all(c.all() for c in changed)
    pil = pytest.importorskip("PIL.Image")
    pil.fromarray(stripes).save(tmp_path / "a.png")
    assert SyntheticScenes("indoor", SIZE, photo_textures=tmp_path).n_photos == 1
    assert SyntheticScenes("indoor", SIZE, photo_textures="auto").render([0])["rgb"].shape == (1, 3, *SIZE)
    with pytest.raises(ValueError, match="photo texture must be"):
        SyntheticScenes("indoor", SIZE, photo_textures=[np.zeros((4, 4, 5))])


def test_same_code_path_with_explicit_cpu_device():
    a = SyntheticScenes("outdoor", SIZE, device=torch.device("cpu")).render([2])
    b = SyntheticScenes("outdoor", SIZE, device="cpu").render([2])
    assert torch.equal(a["rgb"], b["rgb"]) and a["rgb"].device.type == "cpu"


@pytest.mark.cuda
@CUDA_SKIP
def test_cpu_cuda_same_scenes():
    cpu = SyntheticScenes("indoor", SIZE, sensor_noise=False, holes=False).render([0, 1])
    gpu = SyntheticScenes("indoor", SIZE, sensor_noise=False, holes=False, device="cuda").render([0, 1])
    assert gpu["depth"].device.type == "cuda"
    close = (gpu["depth_exact"].cpu() - cpu["depth_exact"]).abs() <= 1e-3 * cpu["depth_exact"]
    assert float(close.float().mean()) > 0.999  # identical scenes; a few silhouette pixels may flip
    torch.testing.assert_close(gpu["intrinsics"].cpu(), cpu["intrinsics"])
