"""Issue 14: what a new user hits on real inputs. Every failure is one line naming the argument and the value, with
exit status 2 (usage), 1 (data) or 130 (interrupted), checked before the model loads; empty inputs warn; outputs are
0644 and atomic; large images run at a working resolution with a progress line."""
from __future__ import annotations

import os
import pickle
import re
import shutil
import signal
import stat
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
from tiny_model import REAL, TUM, tiny_checkpoint, tum_frame  # noqa: E402,F401

import pointfusion  # noqa: E402
from pointfusion import cli  # noqa: E402
from pointfusion.cli import main  # noqa: E402

K_TEXT = "525,525,319.5,239.5"
CALIB_NO_TR = ("P2: 7.215377e+02 0 6.095593e+02 4.485728e+01 0 7.215377e+02 1.728540e+02 2.163791e-01 0 0 1 "
               "2.745884e-03\nR0_rect: 1 0 0 0 1 0 0 0 1\n")


def run_cli(argv, capsys):
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def one_error_line(err: str, cmd: str = "predict") -> str:
    lines = [ln for ln in err.splitlines() if ln.startswith(f"pointfusion {cmd}: error:")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.fixture
def no_model(monkeypatch):
    """Fails the test if the model is loaded: the argument checks must come first."""
    import pointfusion.inference as inf

    def boom(*a, **k):
        raise AssertionError("the model was loaded before the arguments were checked")
    monkeypatch.setattr(inf, "_cached_model", boom)


def _points_npy(tmp_path, n=50) -> Path:
    rng = np.random.default_rng(0)
    pts = np.stack([rng.uniform(-1, 1, n), rng.uniform(-0.7, 0.7, n), rng.uniform(1, 3, n)], 1).astype(np.float32)
    np.save(tmp_path / "pts.npy", pts)
    return tmp_path / "pts.npy"


def _predict_argv(tmp_path, **over):
    args = {"image": TUM / "TUM_color.png", "points": _points_npy(tmp_path), "intrinsics": K_TEXT,
            "out": tmp_path / "o", "device": "cpu"}
    args.update(over)
    argv = ["predict"]
    for k, v in args.items():
        if v is not None:
            argv += [f"--{k.replace('_', '-')}", v]
    return argv


# ---- usage errors (exit 2), before any model work ------------------------------------------------------------------
def test_out_is_an_existing_file(tmp_path, capsys, no_model):
    (tmp_path / "taken").write_text("x")
    code, out, err = run_cli(_predict_argv(tmp_path, out=tmp_path / "taken"), capsys)
    assert code == 2 and re.search(r"--out .*taken: exists and is not a folder", one_error_line(err))


def test_out_cannot_be_created_or_written(tmp_path, capsys, no_model):
    (tmp_path / "file").write_text("x")
    code, out, err = run_cli(_predict_argv(tmp_path, out=tmp_path / "file" / "sub"), capsys)
    assert code == 2 and re.search(r"--out .*file/sub: cannot write there", one_error_line(err))
    if os.geteuid() != 0:  # root writes into read-only folders anyway
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        code, out, err = run_cli(_predict_argv(tmp_path, out=ro), capsys)
        assert code == 2 and "--out" in one_error_line(err) and "cannot write there" in err


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without a GPU")
@pytest.mark.parametrize("cmd", ["predict", "eval", "train"])
def test_device_cuda_without_a_gpu(tmp_path, capsys, no_model, cmd):
    if cmd == "predict":
        argv = _predict_argv(tmp_path, device="cuda")
    elif cmd == "eval":
        argv = ["eval", "--data", "synthetic", "--samples", "1", "--device", "cuda", "--out", tmp_path / "e"]
    else:
        argv = ["train", "--device", "cuda", "--output-dir", tmp_path / "t", "--max-steps", "1"]
    code, out, err = run_cli(argv, capsys)
    assert code == 2 and "--device cuda: no CUDA device here" in one_error_line(err, cmd)


def test_device_that_does_not_exist(tmp_path, capsys, no_model):
    code, out, err = run_cli(_predict_argv(tmp_path, device="gpu0"), capsys)
    assert code == 2 and "--device gpu0: not a device" in one_error_line(err)


def test_negative_intrinsics_value_is_taken_as_the_value(tmp_path, capsys, no_model):
    argv = [str(a) for a in _predict_argv(tmp_path, intrinsics=None)] + ["--intrinsics", "-525,525,319.5,239.5"]
    code, out, err = run_cli(argv, capsys)  # argparse alone: "expected one argument"
    assert code == 2 and "--intrinsics '-525,525,319.5,239.5': not a pinhole matrix" in one_error_line(err)


def test_implausible_focal_length(tmp_path, capsys, no_model):
    code, out, err = run_cli(_predict_argv(tmp_path, intrinsics="1e12,1e12,319.5,239.5"), capsys)
    assert code == 2 and re.search(r"--intrinsics: fx = 1e\+12 px .* field of view", one_error_line(err))


def test_version(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"pointfusion {pointfusion.__version__}"


def run_fresh_python(code: str, timeout: float) -> None:
    """Runs code (dedented) in a fresh interpreter, so that what it imports is its own; fails with its stderr."""
    r = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True,
                       timeout=timeout)
    assert r.returncode == 0, r.stderr[-2000:]


def test_cli_help_imports_neither_torch_nor_numpy():
    """`pointfusion --help` must not pay for torch (seconds to import): the package's __init__ is lazy and cli.py
    imports torch only inside the commands."""
    run_fresh_python("""
        import sys
        import pointfusion.cli as c
        for argv in (['--help'], ['predict', '--help'], ['eval', '--help'], ['train', '--help'], ['--version']):
            try:
                c.main(argv)
            except SystemExit:
                pass
        bad = sorted(m for m in ('torch', 'numpy', 'pointfusion._C') if m in sys.modules)
        assert not bad, bad
        """, timeout=60)


def test_package_loads_the_ops_on_first_use():
    run_fresh_python("""
        import sys, pointfusion
        assert 'torch' not in sys.modules
        import torch
        assert not hasattr(torch.ops.pointfusion, 'densify') or 'pointfusion._C' not in sys.modules
        pointfusion.ops.knn
        assert 'pointfusion._C' in sys.modules and pointfusion._C is sys.modules['pointfusion._C']
        assert 'cpu' in pointfusion.info()['backends']
        """, timeout=120)


# ---- data errors (exit 1) ------------------------------------------------------------------------------------------
@REAL
def test_kitti_calib_without_tr_velo_to_cam(tmp_path, capsys, no_model):
    (tmp_path / "calib.txt").write_text(CALIB_NO_TR)
    np.arange(40, dtype=np.float32).tofile(tmp_path / "scan.bin")
    code, out, err = run_cli(_predict_argv(tmp_path, points=tmp_path / "scan.bin", intrinsics=None,
                                           calib=tmp_path / "calib.txt"), capsys)
    assert code == 1
    assert re.search(r"--calib .*calib.txt: .*no Tr_velo_to_cam", one_error_line(err)), err


def test_calib_missing_entry_is_a_data_format_error(tmp_path):
    from pointfusion import data

    (tmp_path / "calib.txt").write_text(CALIB_NO_TR)
    calib = data.read_kitti_calib(tmp_path / "calib.txt")
    with pytest.raises(data.DataFormatError, match="no Tr_velo_to_cam"):
        data.velodyne_to_camera(np.zeros((2, 4), np.float32), calib)
    with pytest.raises(data.DataFormatError, match="no projection of camera 3"):
        data.kitti_camera(calib, 3)


@REAL
def test_pickle_checkpoint_is_refused_in_one_line(tmp_path, capsys, tiny_checkpoint):
    import hashlib
    import json

    bad = tmp_path / "ckpt"
    shutil.copytree(tiny_checkpoint, bad)
    index = json.loads((bad / "model.index.json").read_text())
    shard = bad / index["shards"][0]["file"]
    with open(shard, "wb") as f:  # a pickle of a Python object (harmless here) that weights_only must refuse
        pickle.dump({"x": Path("/tmp")}, f)
    index["shards"][0]["sha256"] = hashlib.sha256(shard.read_bytes()).hexdigest()
    (bad / "model.index.json").write_text(json.dumps(index))
    code, out, err = run_cli(_predict_argv(tmp_path, checkpoint=bad), capsys)
    line = one_error_line(err)
    assert code == 1 and re.search(r"--checkpoint .*ckpt: .*do not load \(UnpicklingError", line), err
    from pointfusion.checkpoint import CheckpointError
    with pytest.raises(CheckpointError, match="plain tensors only"):
        pointfusion.load_model(bad, device="cpu")


@pytest.mark.parametrize("array, match", [
    (np.ones((20, 4), np.float32), r"shape \[20, 4\] is neither \[N, 3\] camera-frame points nor an \[H, W\]"),
    (np.ones((20, 3), np.complex64), "must hold real numbers, got dtype complex64"),
])
def test_npy_points_of_the_wrong_kind(tmp_path, capsys, no_model, array, match):
    np.save(tmp_path / "p.npy", array)
    code, out, err = run_cli(_predict_argv(tmp_path, points=tmp_path / "p.npy"), capsys)
    assert code == 1 and re.search(match, one_error_line(err)), err


def test_corrupt_image_is_a_data_error(tmp_path, capsys, no_model):
    (tmp_path / "broken.png").write_bytes(b"\x89PNG\r\n\x1a\nnot really")
    code, out, err = run_cli(_predict_argv(tmp_path, image=tmp_path / "broken.png"), capsys)
    assert code == 1 and re.search(r"--image .*broken.png: not a readable image", one_error_line(err))


# ---- the API -------------------------------------------------------------------------------------------------------
@REAL
@pytest.mark.parametrize("case, match", [
    ("nan_rgb", r"rgb has 1 NaN/inf values"),
    ("last_row", r"last row must be \[0, 0, 1\]"),
    ("huge_fx", r"fx = 1e\+12 px gives a .* field of view"),
    ("points_none", r"points must be \[N, 3\] \(N may be 0\), got None"),
    ("complex_points", r"points must hold real numbers, got dtype complex128"),
])
def test_predict_api_rejects(tiny_checkpoint, case, match):
    rgb = torch.rand(3, 24, 32)
    pts = np.array([[0.0, 0.0, 2.0]])
    K = np.array([[30.0, 0, 16], [0, 30, 12], [0, 0, 1]])
    if case == "nan_rgb":
        rgb[1, 2, 3] = float("nan")
    elif case == "last_row":
        K[2] = [0.1, 0, 1]
    elif case == "huge_fx":
        K[0, 0] = K[1, 1] = 1e12
    elif case == "points_none":
        pts = None
    elif case == "complex_points":
        pts = pts.astype(np.complex128)
    with pytest.raises(ValueError, match=match):
        pointfusion.predict(rgb, pts, K, checkpoint=tiny_checkpoint, device="cpu")


@REAL
def test_predict_api_warns_on_empty_or_unusable_points(tiny_checkpoint):
    from pointfusion.inference import InputWarning

    rgb, K = torch.rand(3, 24, 32), np.array([[30.0, 0, 16], [0, 30, 12], [0, 0, 1]])
    with pytest.warns(InputWarning, match="0 points"):
        pointfusion.predict(rgb, np.zeros((0, 3)), K, checkpoint=tiny_checkpoint, device="cpu")
    with pytest.warns(InputWarning, match="none of the 2 points is usable"):
        pointfusion.predict(rgb, np.array([[0, 0, -1.0], [np.nan, 0, 1]]), K, checkpoint=tiny_checkpoint,
                            device="cpu")
    with pytest.warns(InputWarning, match="projects into the 32x24 image"):
        pointfusion.predict(rgb, np.array([[50.0, 0, 1.0]]), K, checkpoint=tiny_checkpoint, device="cpu")


# ---- empty inputs, progress, outputs -------------------------------------------------------------------------------
@REAL
@pytest.mark.parametrize("fmt", ["npy", "ply"])
def test_empty_point_file_warns(tmp_path, capsys, tiny_checkpoint, fmt):
    from pointfusion.data import write_ply

    p = tmp_path / f"empty.{fmt}"
    np.save(p, np.zeros((0, 3), np.float32)) if fmt == "npy" else write_ply(p, np.zeros((0, 3), np.float32))
    code, out, err = run_cli(_predict_argv(tmp_path, points=p, checkpoint=tiny_checkpoint), capsys)
    assert code == 0, err
    warn = [ln for ln in err.splitlines() if "warning:" in ln]
    assert len(warn) == 1 and re.search(r"--points .*empty\.\w+ holds no points", warn[0]), err


@REAL
def test_predict_progress_working_resolution_and_file_modes(tmp_path, capsys, tiny_checkpoint):
    old = os.umask(0o022)
    try:
        code, out, err = run_cli(_predict_argv(tmp_path, checkpoint=tiny_checkpoint, max_side=64), capsys)
    finally:
        os.umask(old)
    assert code == 0, err
    assert "model at 64x48 (input 640x480, max side 64)" in err and "upsampling" in err
    files = sorted((tmp_path / "o").iterdir())
    assert len(files) == 5 and not any(f.name.endswith(".tmp") for f in files)
    for f in files:
        assert stat.S_IMODE(f.stat().st_mode) == 0o644, (f.name, oct(f.stat().st_mode))
    assert np.load(tmp_path / "o" / "TUM_color_depth.npy").shape == (480, 640)


def test_keyboard_interrupt_exits_130(tmp_path, capsys, monkeypatch):
    def interrupted(args):
        raise KeyboardInterrupt
    monkeypatch.setattr(cli, "_predict", interrupted)
    parser = cli.build_parser
    monkeypatch.setattr(cli, "build_parser", lambda: _rebind(parser(), "predict", interrupted))
    code, out, err = run_cli(_predict_argv(tmp_path), capsys)
    assert code == 130 and "pointfusion predict: interrupted" in err and "Traceback" not in err


def _rebind(parser, command, func):
    for action in parser._subparsers._group_actions:
        action.choices[command].set_defaults(func=func)
    return parser


def test_train_stopped_by_ctrl_c_exits_130(tmp_path, capsys, monkeypatch):
    """The trainer turns SIGINT into a clean stop with a checkpoint; the exit status must still say so."""
    import pointfusion.training as training

    class Info:
        is_main, world_size = True, 1

    class FakeTrainer:
        def __init__(self, cfg, resume=None, init_weights=None):
            self.info, self.step, self.device, self.global_batch, self.total_steps = Info(), 0, "cpu", 1, 10
            self.model = torch.nn.Linear(1, 1)
            self._stop_signal = None

        def __enter__(self):
            return self

        def __exit__(self, *a):
            return False

        def fit(self):
            self._stop_signal = signal.SIGINT
            return {"stopped": "signal", "step": 3, "samples_seen": 3, "epoch": 0, "last_loss": 1.0, "val": {},
                    "checkpoint": "x"}
    monkeypatch.setattr(training, "Trainer", FakeTrainer)
    code, out, err = run_cli(["train", "--output-dir", tmp_path, "--max-steps", "10"], capsys)
    assert code == 130 and "signal at step 3" in out


# ---- large images ----------------------------------------------------------------------------------------------------
def test_upsample_depth_keeps_edges_where_bilinear_smears_them():
    import torch.nn.functional as F

    from pointfusion.inference import upsample_depth

    H, W, s = 96, 128, 8
    guide = torch.zeros(3, H, W)
    guide[:, :, 61:] = 1.0  # a colour edge that does not fall on a low-resolution pixel boundary
    depth_hi = torch.where(guide[0] > 0.5, 4.0, 1.0)
    guide_lo = F.interpolate(guide[None], size=(H // s, W // s), mode="area")[0]
    depth_lo = F.interpolate(depth_hi[None, None], size=(H // s, W // s), mode="area")[0, 0]
    up, conf = upsample_depth(depth_lo, guide_lo, guide, others=(torch.ones_like(depth_lo),))
    bil = F.interpolate(depth_lo[None, None], size=(H, W), mode="bilinear", align_corners=False)[0, 0]
    assert up.shape == (H, W) and torch.allclose(conf, torch.ones(H, W))
    err_jbu = (up - depth_hi).abs().mean()
    err_bil = (bil - depth_hi).abs().mean()
    assert err_jbu < 0.5 * err_bil, (float(err_jbu), float(err_bil))
    assert (up > 0).all() and torch.isfinite(up).all()


@REAL
def test_predict_max_side_returns_the_input_size(tiny_checkpoint):
    rgb, depth, K = tum_frame()
    pts = np.array([[0.2, 0.1, 2.0], [-0.3, 0.2, 3.0], [0.0, -0.2, 1.5]])
    small = pointfusion.predict(rgb, pts, K, checkpoint=tiny_checkpoint, device="cpu", max_side=80)
    assert small.depth.shape == small.confidence.shape == (480, 640)
    assert np.isfinite(small.depth).all() and (small.depth > 0).all()
    with pytest.raises(ValueError, match="max_side must be .auto., an integer >= 8, None / 0 for full size, or a list"):
        pointfusion.predict(rgb, pts, K, checkpoint=tiny_checkpoint, device="cpu", max_side=3)


def test_cli_default_max_side_matches_the_library():
    import inspect

    from pointfusion.evaluate import evaluate
    from pointfusion.inference import DEFAULT_MAX_SIDE, DEFAULT_SIDES, run_model

    assert cli._DEFAULT_MAX_SIDE == DEFAULT_MAX_SIDE
    # predict, eval and the library run the model at the same sides by default ("auto" and full size)
    want = tuple(0 if side is None else side for side in DEFAULT_SIDES)
    for command in ("predict", "eval"):
        args = cli.build_parser().parse_args([command] + (["--image", "x.png", "--points", "p.npy"]
                                                          if command == "predict" else []))
        assert args.max_side == want, command
    for fn in (pointfusion.predict, run_model, evaluate):
        assert inspect.signature(fn).parameters["max_side"].default == DEFAULT_SIDES
