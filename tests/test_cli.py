"""The ``pointfusion`` command line: predict on the real TUM frame from every point format, eval on a tiny sweep,
train killed mid-run and resumed (bitwise the same weights), error messages for bad inputs, info, bench."""
from __future__ import annotations

import importlib.util
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
from tiny_model import REAL, TINY, TUM, tiny_checkpoint, tum_frame  # noqa: E402,F401

from pointfusion.cli import main  # noqa: E402
from samples import REAL_FRAMES, REAL_FRAMES_MISSING  # noqa: E402

K_TEXT = "525,525,319.5,239.5"


def run_cli(argv, capsys):
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def sparse_inputs(tmp_path):
    """The TUM frame's 200 uniform points as .npy points, a sparse depth PNG (mm) and a PLY."""
    from pointfusion.data import points_to_depth, uniform_points, write_depth_png, write_ply

    rgb, depth, K = tum_frame()
    pts = uniform_points(torch.from_numpy(depth), torch.from_numpy(K), 200,
                         generator=torch.Generator().manual_seed(0))
    np.save(tmp_path / "pts.npy", pts.numpy())
    write_ply(tmp_path / "pts.ply", pts)
    write_depth_png(tmp_path / "sparse.png", points_to_depth(pts, torch.from_numpy(K), depth.shape), 1000.0)
    return pts


@REAL
def test_predict_writes_every_output(tmp_path, capsys, tiny_checkpoint):
    from PIL import Image

    from pointfusion.data import read_ply

    sparse_inputs(tmp_path)
    code, out, err = run_cli(["predict", "--image", TUM / "TUM_color.png", "--points", tmp_path / "pts.npy",
                              "--intrinsics", K_TEXT, "--checkpoint", tiny_checkpoint, "--out", tmp_path / "o",
                              "--device", "cpu"], capsys)
    assert code == 0, err
    o = tmp_path / "o"
    depth = np.load(o / "TUM_color_depth.npy")
    assert depth.shape == (480, 640) and depth.dtype == np.float32 and (depth > 0).all()
    png = np.array(Image.open(o / "TUM_color_depth.png"))
    assert png.dtype == np.uint16 and png.shape == (480, 640)
    mm = np.clip(np.rint(depth.astype(np.float64) * 1000), 0, 65535).astype(np.uint16)  # millimetres
    np.testing.assert_array_equal(png, mm)
    assert np.array(Image.open(o / "TUM_color_depth_color.png")).shape == (480, 640, 3)
    assert np.array(Image.open(o / "TUM_color_confidence.png")).shape == (480, 640, 3)
    cloud = read_ply(o / "TUM_color.ply")
    assert cloud.points.shape == (480 * 640, 3) and cloud.colors.shape == (480 * 640, 3)
    assert "confidence" in cloud.properties
    np.testing.assert_allclose(cloud.points[:, 2], depth.reshape(-1), rtol=1e-6)
    assert "millimetres" in out and "200 points" in out
    # KITTI convention: metres x 256
    code, out, err = run_cli(["predict", "--image", TUM / "TUM_color.png", "--points", tmp_path / "pts.npy",
                              "--intrinsics", K_TEXT, "--checkpoint", tiny_checkpoint, "--out", tmp_path / "k",
                              "--kitti", "--device", "cpu"], capsys)
    assert code == 0, err
    png = np.array(Image.open(tmp_path / "k" / "TUM_color_depth.png"))
    np.testing.assert_array_equal(png, np.clip(np.rint(depth.astype(np.float64) * 256), 0, 65535).astype(np.uint16))


@REAL
def test_predict_point_formats_agree(tmp_path, capsys, tiny_checkpoint):
    sparse_inputs(tmp_path)
    (tmp_path / "K.txt").write_text("525 0 319.5\n0 525 239.5\n0 0 1\n")
    depths = {}
    for name, pts_file, K in (("npy", "pts.npy", K_TEXT), ("ply", "pts.ply", tmp_path / "K.txt"),
                              ("png", "sparse.png", "525 0 319.5 0 525 239.5 0 0 1")):
        code, out, err = run_cli(["predict", "--image", TUM / "TUM_color.png", "--points", tmp_path / pts_file,
                                  "--intrinsics", K, "--checkpoint", tiny_checkpoint, "--out", tmp_path / name,
                                  "--device", "cpu"], capsys)
        assert code == 0, err
        depths[name] = np.load(tmp_path / name / "TUM_color_depth.npy")
    # the same 200 points (the PNG stores them in whole millimetres)
    np.testing.assert_allclose(depths["ply"], depths["npy"], rtol=1e-5)
    # the PNG's points sit on pixel centres (up to half a pixel from the exact ones), which moves the odd point
    # across a pixel of the working resolution: a few pixels next to such points may differ more
    rel = np.abs(depths["png"] - depths["npy"]) / depths["npy"]
    assert np.mean(rel > 2e-3) < 1e-3 and rel.max() < 0.25, (np.mean(rel > 2e-3), rel.max())


@REAL
def test_predict_from_a_colmap_model(tmp_path, capsys, tiny_checkpoint):
    from pointfusion.data import (ColmapCamera, ColmapImage, ColmapModel, ColmapPoints3D, uniform_points,
                                  write_colmap_model)

    rgb, depth, K = tum_frame()
    pts = uniform_points(torch.from_numpy(depth), torch.from_numpy(K), 50,
                         generator=torch.Generator().manual_seed(1)).numpy().astype(np.float64)
    n = len(pts)
    uv = np.stack([K[0, 0] * pts[:, 0] / pts[:, 2] + K[0, 2], K[1, 1] * pts[:, 1] / pts[:, 2] + K[1, 2]], 1)
    model = ColmapModel(
        cameras={1: ColmapCamera(1, "PINHOLE", 640, 480, np.array([525.0, 525.0, 320.0, 240.0]))},
        images={1: ColmapImage(1, np.array([1.0, 0, 0, 0]), np.zeros(3), 1, "TUM_color.png", uv + 0.5,
                               np.arange(1, n + 1))},
        points3D=ColmapPoints3D(ids=np.arange(1, n + 1), xyz=pts, rgb=np.zeros((n, 3), np.uint8),
                                error=np.zeros(n), tracks=[np.array([[1, i]]) for i in range(n)]))
    (tmp_path / "sparse" / "0").mkdir(parents=True)
    write_colmap_model(tmp_path / "sparse" / "0", model)
    code, out, err = run_cli(["predict", "--image", TUM / "TUM_color.png", "--points", tmp_path,
                              "--checkpoint", tiny_checkpoint, "--out", tmp_path / "o", "--device", "cpu"], capsys)
    assert code == 0, err
    assert f"{n} points" in out


@REAL
@pytest.mark.parametrize("case, match", [
    ("missing_image", "no such file"),
    ("missing_points", "--points .*nope.npy: no such file"),
    ("bad_intrinsics", r"--intrinsics '1,2,3': expected 4 numbers \(fx,fy,cx,cy\), 9 .* got 3 numbers"),
    ("no_intrinsics", "pts.npy: give --intrinsics"),
    ("bad_size", "sparse depth is 50x30 but --image is 640x480 .*another aspect ratio"),
    ("bad_format", "unknown format '.xyz'"),
    ("missing_checkpoint", "checkpoint .*nowhere: no such file or directory"),
])
def test_predict_errors(tmp_path, capsys, tiny_checkpoint, case, match):
    sparse_inputs(tmp_path)
    np.save(tmp_path / "small.npy", np.zeros((30, 50), np.float32))  # 30 x 40 would be scaled (same aspect)
    (tmp_path / "p.xyz").write_text("1 2 3\n")
    args = {"image": TUM / "TUM_color.png", "points": tmp_path / "pts.npy", "intrinsics": K_TEXT,
            "checkpoint": tiny_checkpoint}
    if case == "missing_image":
        args["image"] = tmp_path / "nope.png"
    elif case == "missing_points":
        args["points"] = tmp_path / "nope.npy"
    elif case == "bad_intrinsics":
        args["intrinsics"] = "1,2,3"
    elif case == "no_intrinsics":
        del args["intrinsics"]
    elif case == "bad_size":
        args["points"] = tmp_path / "small.npy"
    elif case == "bad_format":
        args["points"] = tmp_path / "p.xyz"
    elif case == "missing_checkpoint":
        args["checkpoint"] = tmp_path / "nowhere"
    argv = ["predict", "--out", tmp_path / "o", "--device", "cpu"]
    for k, v in args.items():
        argv += [f"--{k}", v]
    code, out, err = run_cli(argv, capsys)
    assert code == 2
    assert err.startswith("pointfusion predict: error:")
    assert __import__("re").search(match, err), err


@REAL
def test_eval_sweep_json_and_markdown(tmp_path, capsys, tiny_checkpoint):
    code, out, err = run_cli(["eval", "--data", "synthetic", "--samples", 2, "--image-size", "32,40", "--counts",
                              "0,8", "--patterns", "uniform", "--checkpoint", tiny_checkpoint, "--out", tmp_path,
                              "--device", "cpu"], capsys)
    assert code == 0, err
    r = json.loads((tmp_path / "results.json").read_text())
    assert r["methods"] == ["pointfusion", "nearest", "linear", "ipbasic", "fill"] and r["counts"] == [0, 8]
    assert r["frames"] == 2 and r["units"] == "m" and r["data"] == "synthetic"
    m = r["metrics"]["uniform"]
    assert m["pointfusion"]["0"]["rmse"] > 0 and m["pointfusion"]["0"]["n_images"] == 2
    assert m["linear"]["0"] == {"rmse": None, "mae": None, "rel": None, "delta1": None, "n_images": 0, "n_na": 2}
    assert m["nearest"]["8"]["rmse"] > 0
    md = (tmp_path / "results.md").read_text()
    assert "| method | 0 | 8 |" in md and "| linear | n/a |" in md and "RMSE (m" in md
    # the model against each baseline on the same draws: 2 frames at 8 points, none at 0 (no baseline answer)
    pair = r["paired"]["uniform"]["linear"]
    assert pair["0"] == {"n": 0, "wins": 0, "mean_rel_diff": None, "se": None}
    assert pair["8"]["n"] == 2 and 0 <= pair["8"]["wins"] <= 2 and pair["8"]["se"] is not None
    assert "pointfusion against each baseline, uniform points" in md and "| linear | n/a | " in md
    if importlib.util.find_spec("matplotlib") is not None:  # the plot is optional (the [train] extra)
        assert (tmp_path / "rmse_vs_points.png").stat().st_size > 1000
    else:
        assert not (tmp_path / "rmse_vs_points.png").exists() and "matplotlib" in out + err
    # the real frame through the RGB-D folder loader, baselines only
    code, out, err = run_cli(["eval", "--data", f"rgbd:{TUM}", "--no-model", "--counts", "32", "--patterns",
                              "uniform", "--out", tmp_path / "tum"], capsys)
    assert code == 0, err
    r = json.loads((tmp_path / "tum" / "results.json").read_text())
    assert r["methods"] == ["nearest", "linear", "ipbasic", "fill"]
    assert 0 < r["metrics"]["uniform"]["linear"]["32"]["rmse"]


def test_eval_errors(capsys, tmp_path):
    code, out, err = run_cli(["eval", "--data", "webcam:0", "--no-model", "--out", tmp_path], capsys)
    assert code == 2 and "unknown source 'webcam'" in err
    code, out, err = run_cli(["eval", "--counts", "1,x", "--no-model", "--samples", "1", "--out", tmp_path], capsys)
    assert code == 2 and "--counts must be comma-separated integers" in err


def test_info_and_bench_errors(capsys):
    code, out, err = run_cli(["info"], capsys)
    assert code == 0 and "backends" in json.loads(out)
    code, out, err = run_cli(["bench", "nope"], capsys)
    assert code == 2 and "unknown benchmark(s) ['nope']" in err


def test_train_config_errors(capsys, tmp_path):
    code, out, err = run_cli(["train", "--set", "optim.lrr=1", "--output-dir", tmp_path], capsys)
    assert code == 2 and "unknown key 'optim.lrr'" in err
    code, out, err = run_cli(["train", "--config", tmp_path / "missing.toml"], capsys)
    assert code == 2 and "--config" in err and "no such file" in err
    code, out, err = run_cli(["train", "--resume", "--output-dir", tmp_path / "empty"], capsys)
    assert code == 2 and "no checkpoint in" in err and "--resume auto" in err
    code, out, err = run_cli(["train", "--init-weights", tmp_path / "none", "--output-dir", tmp_path], capsys)
    assert code == 2 and "--init-weights" in err and "no such file" in err


def _train_cmd(out, steps):
    sets = [f"--set={s}" for s in TINY + ["checkpoint.every_steps=1", "checkpoint.keep_last=0", "epoch_samples=6"]]
    return [sys.executable, "-m", "pointfusion", "train", "--output-dir", str(out), "--max-steps", str(steps)] + sets


@REAL
def test_train_killed_and_resumed_matches_an_uninterrupted_run(tmp_path):
    """Run 4 steps; separately start 4 steps, SIGKILL it once a checkpoint exists, resume: same final weights."""
    from pointfusion import checkpoint as ckpt

    env = dict(os.environ, OMP_NUM_THREADS="1")
    full = subprocess.run(_train_cmd(tmp_path / "full", 4), env=env, capture_output=True, text=True, timeout=300)
    assert full.returncode == 0, full.stderr[-2000:]
    proc = subprocess.Popen(_train_cmd(tmp_path / "cut", 4), env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    t0 = time.time()
    while ckpt.read_latest(tmp_path / "cut" / "checkpoints") is None and proc.poll() is None:
        assert time.time() - t0 < 240
        time.sleep(0.05)
    exited_early = proc.poll()
    proc.send_signal(signal.SIGKILL)
    _, err = proc.communicate()
    latest = ckpt.read_latest(tmp_path / "cut" / "checkpoints")
    assert latest is not None, f"the run ended (status {exited_early}) without a checkpoint: {err[-2000:]!r}"
    killed_at = latest.name
    assert killed_at != "step_00000004", "the run finished before it could be killed"
    resumed = subprocess.run(_train_cmd(tmp_path / "cut", 4) + ["--resume"], env=env, capture_output=True,
                             text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert "resuming" in resumed.stdout
    a, _ = ckpt.load_tensors(ckpt.read_latest(tmp_path / "full" / "checkpoints"), "model")
    b, idx = ckpt.load_tensors(ckpt.read_latest(tmp_path / "cut" / "checkpoints"), "model")
    assert idx["metadata"]["progress"]["step"] == 4
    assert list(a) == list(b) and all(torch.equal(a[k], b[k]) for k in a)


@REAL
def test_eval_reads_nyu_h5_and_kitti(tmp_path, capsys):
    """Baselines-only sweeps through the NYU h5 and KITTI depth-completion loaders (tiny fixtures made here from the
    TUM frame): NYU in metres on the 228 x 304 crop, KITTI in mm with points from the frame's own scan."""
    from pointfusion.data import uniform_points, points_to_depth, write_kitti_depth, write_nyu_h5, write_rgb

    rgb, depth, K = tum_frame()
    (tmp_path / "nyu" / "val" / "official").mkdir(parents=True)
    write_nyu_h5(tmp_path / "nyu" / "val" / "official" / "00001.h5", rgb, depth)
    code, out, err = run_cli(["eval", "--data", f"nyu:{tmp_path / 'nyu'}", "--no-model", "--counts", "32",
                              "--patterns", "uniform", "--out", tmp_path / "o_nyu"], capsys)
    assert code == 0, err
    r = json.loads((tmp_path / "o_nyu" / "results.json").read_text())
    assert r["units"] == "m" and r["frames"] == 1 and r["metrics"]["uniform"]["linear"]["32"]["rmse"] > 0

    root = tmp_path / "kitti"
    for d in ("image", "velodyne_raw", "groundtruth_depth", "intrinsics"):
        (root / d).mkdir(parents=True)
    stem = "2011_09_26_drive_0002_sync_{}_0000000005_image_02"
    crop_rgb, crop_depth = rgb[:120, :160], depth[:120, :160]
    scan = uniform_points(torch.from_numpy(crop_depth), torch.from_numpy(K), 300,
                          generator=torch.Generator().manual_seed(2))
    write_rgb(root / "image" / (stem.format("image") + ".png"), crop_rgb)
    write_kitti_depth(root / "velodyne_raw" / (stem.format("velodyne_raw") + ".png"),
                      points_to_depth(scan, torch.from_numpy(K), crop_depth.shape))
    write_kitti_depth(root / "groundtruth_depth" / (stem.format("groundtruth_depth") + ".png"), crop_depth)
    (root / "intrinsics" / (stem.format("image") + ".txt")).write_text(" ".join(f"{v:g}" for v in K.reshape(-1)))
    code, out, err = run_cli(["eval", "--data", f"kitti:{root}", "--no-model", "--counts", "0,100", "--out",
                              tmp_path / "o_kitti"], capsys)
    assert code == 0, err
    r = json.loads((tmp_path / "o_kitti" / "results.json").read_text())
    assert r["protocol"] == "kitti" and r["units"] == "mm" and r["patterns"] == ["scan"]
    assert r["metrics"]["scan"]["nearest"]["100"]["rmse"] > 10  # millimetres


@REAL
def test_predict_from_a_kitti_scan(tmp_path, capsys, tiny_checkpoint):
    """The bundled KITTI frame's LiDAR scan + calibration (tests/data/kitti_object); its RGB image is not bundled, so a
    grey image of the frame's size stands in (this checks the scan -> camera -> model path, not the quality)."""
    from pointfusion.data import write_rgb

    kitti = Path(__file__).parent / "data" / "kitti_object"
    write_rgb(tmp_path / "grey.png", np.full((370, 400, 3), 128, np.uint8))  # the left of the frame: K holds
    code, out, err = run_cli(["predict", "--image", tmp_path / "grey.png", "--points", kitti / "000134.bin",
                              "--calib", kitti / "000134.txt", "--kitti", "--checkpoint", tiny_checkpoint, "--out",
                              tmp_path / "o", "--device", "cpu"], capsys)
    assert code == 0, err
    assert "metres x 256" in out
    depth = np.load(tmp_path / "o" / "grey_depth.npy")
    assert depth.shape == (370, 400) and 1 < np.median(depth) < 80  # metres, street scale


@REAL
def test_eval_kitti_lidar_holdout(tmp_path, capsys):
    """A scan-only KITTI frame (tests/data/kitti_object; a grey image stands in for its RGB): 20% of the projected
    scan is the ground truth, the rest the input pool."""
    import shutil

    from pointfusion.data import write_rgb
    from pointfusion.evaluate import KittiLidarHoldout

    kitti = Path(__file__).parent / "data" / "kitti_object"
    for ext in ("bin", "txt"):
        shutil.copy(kitti / f"000134.{ext}", tmp_path / f"000134.{ext}")
    write_rgb(tmp_path / "000134.png", np.full((370, 1224, 3), 128, np.uint8))
    frame = KittiLidarHoldout(tmp_path)[0]
    n_gt, n_in = int((frame["depth"] > 0).sum()), len(frame["points"])
    assert 0.15 < n_gt / (n_gt + n_in) < 0.25  # about 20% held out (a few pixels take two points)
    code, out, err = run_cli(["eval", "--data", f"kitti-lidar:{tmp_path}", "--no-model", "--counts", "0,500",
                              "--baselines", "nearest", "--out", tmp_path / "o"], capsys)
    assert code == 0, err
    r = json.loads((tmp_path / "o" / "results.json").read_text())
    assert r["units"] == "mm" and r["metrics"]["scan"]["nearest"]["500"]["rmse"] > 100


def test_eval_ipbasic_handles_depths_beyond_100m():
    """IP-Basic's default inversion offset (100 m, KITTI) would refuse deeper samples; the sweep raises it per
    frame (synthetic streets reach ~110 m)."""
    from pointfusion.evaluate import evaluate

    H, W = 24, 32
    K = torch.tensor([[30.0, 0, 15.5], [0, 30.0, 11.5], [0, 0, 1]])
    depth = torch.full((1, H, W), 150.0)
    depth[:, :, W // 2:] = 120.0
    frames = [{"rgb": torch.rand(3, H, W), "depth": depth, "intrinsics": K, "name": "far"}]
    r = evaluate(None, frames, counts=(40,), patterns=("uniform",), baselines=["ipbasic"])
    m = r["metrics"]["uniform"]["ipbasic"]["40"]
    assert m["rmse"] is not None and m["rmse"] < 20


def test_eval_paired_comparison_statistics():
    """wins, mean relative difference and its standard error of the model against a baseline, per cell."""
    from pointfusion.evaluate import _paired

    out = _paired({"uniform": {"linear": {8: [(1.0, 2.0), (3.0, 2.0), (1.0, 1.0)], 32: [(1.0, 2.0)], 64: []}}})
    cell = out["uniform"]["linear"]["8"]
    assert cell["n"] == 3 and cell["wins"] == 1 and cell["mean_rel_diff"] == pytest.approx(0.0)
    assert cell["se"] == pytest.approx((0.5 / 2 / 3) ** 0.5)  # sample variance (0.25 + 0.25 + 0) / 2, over n = 3
    assert out["uniform"]["linear"]["32"] == {"n": 1, "wins": 1, "mean_rel_diff": -0.5, "se": None}
    assert out["uniform"]["linear"]["64"] == {"n": 0, "wins": 0, "mean_rel_diff": None, "se": None}
    assert _paired(None) is None


def test_eval_draws_average_independent_point_draws(capsys, tmp_path):
    """--draws N scores N point draws per frame and cell as images of their own (other points, so another
    RMSE); the argument is checked in the API and the CLI."""
    from pointfusion.evaluate import evaluate

    H, W = 24, 32
    K = torch.tensor([[30.0, 0, 15.5], [0, 30.0, 11.5], [0, 0, 1]])
    yy, xx = torch.meshgrid(torch.arange(H), torch.arange(W), indexing="ij")
    depth = (1.0 + 0.1 * xx + 0.05 * yy + 0.5 * ((xx // 5 + yy // 4) % 2)).float()[None]
    frames = [{"rgb": torch.rand(3, H, W), "depth": depth, "intrinsics": K, "name": "ramp"}]
    kw = dict(counts=(6,), patterns=("uniform",), baselines=["nearest"])
    one = evaluate(None, frames, **kw)["metrics"]["uniform"]["nearest"]["6"]
    assert one["n_images"] == 1
    r = evaluate(None, frames, draws=3, **kw)
    three = r["metrics"]["uniform"]["nearest"]["6"]
    assert r["draws"] == 3 and three["n_images"] == 3 and three["rmse"] != one["rmse"]
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match=f"draws must be an integer >= 1, got {bad!r}"):
            evaluate(None, frames, draws=bad, **kw)
    code, out, err = run_cli(["eval", "--no-model", "--samples", "1", "--draws", "0", "--out", tmp_path], capsys)
    assert code == 2 and "--draws 0: must be >= 1" in err
    code, out, err = run_cli(["eval", "--data", f"rgbd:{TUM}", "--no-model", "--counts", "32", "--patterns",
                              "uniform", "--baselines", "linear", "--draws", "2", "--out", tmp_path / "tum"], capsys)
    assert code == 0, err
    r = json.loads((tmp_path / "tum" / "results.json").read_text())
    assert r["draws"] == 2 and r["metrics"]["uniform"]["linear"]["32"]["n_images"] == 2 * r["frames"]
    assert "x 2 point draws each" in (tmp_path / "tum" / "results.md").read_text()


@REAL
def test_predict_sparse_png_with_kinect_no_measurement_code(tmp_path, capsys, tiny_checkpoint):
    """Issue 14: 20 pixels of 65535 (Kinect's "no measurement") were read as 65.5 m points."""
    from PIL import Image

    raw = np.zeros((480, 640), np.uint16)
    rng = np.random.default_rng(0)
    idx = rng.choice(480 * 640, 220, replace=False)
    raw.flat[idx[:200]] = rng.integers(800, 3000, 200)
    raw.flat[idx[200:]] = 65535
    Image.fromarray(raw).save(tmp_path / "kinect.png")
    base = ["predict", "--image", TUM / "TUM_color.png", "--points", tmp_path / "kinect.png", "--intrinsics",
            K_TEXT, "--checkpoint", tiny_checkpoint, "--device", "cpu", "--max-side", "64"]
    code, out, err = run_cli(base + ["--out", tmp_path / "a"], capsys)
    assert code == 0, err
    assert "640x480, 200 points" in out
    code, out, err = run_cli(base + ["--out", tmp_path / "b", "--max-depth", "2.0"], capsys)
    assert code == 0 and re.search(r"640x480, (\d+) points", out) and \
        int(re.search(r"640x480, (\d+) points", out).group(1)) == int(((raw > 0) & (raw <= 2000)).sum())
    code, out, err = run_cli(base + ["--out", tmp_path / "c", "--depth-invalid", "none"], capsys)
    assert code == 0 and "640x480, 220 points" in out


def test_eval_tum_sequence_from_its_readme(tmp_path, capsys):
    """`pointfusion eval --data rgbd:$RGBD/tum_fr1_rpy` (the README's command; the frames are those of
    docs/data.md: associations.txt, depth/5000, intrinsics.json) reads the TUM layout; two frames, baselines only."""
    root = REAL_FRAMES / "tum_fr1_rpy"
    if not root.is_dir():
        pytest.skip(REAL_FRAMES_MISSING)
    code, out, err = run_cli(["eval", "--data", f"rgbd:{root}", "--no-model", "--samples", 2, "--counts", 32,
                              "--patterns", "uniform", "--baselines", "nearest", "--out", tmp_path], capsys)
    assert code == 0, err
    r = json.loads((tmp_path / "results.json").read_text())
    assert r["frames"] == 2 and 0.05 < r["metrics"]["uniform"]["nearest"]["32"]["rmse"] < 1.0
