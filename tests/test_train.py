"""Trainer mechanics: LR schedule, config files + overrides, checkpoints (atomic, weights_only, sharded, SHA-256),
exact resume, stopping on a signal. Uses the test stand-ins (tests/train_standins.py) for speed; the real model
and synthetic data run in test_train_real.py."""
from __future__ import annotations

import csv
import json
import os
import signal
import sys
import warnings
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
from train_standins import StandInDepthModel, StandInStream  # noqa: E402

from pointfusion import checkpoint as ckpt  # noqa: E402
from pointfusion.training import (ModelConfig, PaperLRDecay, TrainConfig, Trainer, apply_overrides,  # noqa: E402
                                  config_from_dict, config_to_dict, load_config, paper_lr)


def make_cfg(out, *extra):
    base = [f"output_dir={out}", "batch_size=3", "epoch_samples=10", "epochs=2", "validate=false",
            "data.num_workers=0", "progress=false", "log_every=1", "tensorboard=false", "checkpoint.keep_last=0"]
    return apply_overrides(TrainConfig(), base + list(extra))


def run(cfg, resume=None, data=None):
    torch.manual_seed(0)  # the same initial weights in every run (DataLoader workers consume the global RNG)
    with Trainer(cfg, model=StandInDepthModel(), train_data=data or StandInStream(), val_data=[],
                 resume=resume) as tr:
        summary = tr.fit()
        return tr, summary


def assert_same_state(a: dict, b: dict):
    assert list(a) == list(b)
    for k in a:
        assert a[k].dtype == b[k].dtype and torch.equal(a[k], b[k]), k


# ---- LR schedule -------------------------------------------------------------------------------------------------
def test_paper_lr_values():
    base = 1.2e-4
    for e in range(10):
        assert paper_lr(e) == base
    for e in range(10, 15):
        assert paper_lr(e) == pytest.approx(base * 0.94)
    assert paper_lr(15) == pytest.approx(base * 0.94 ** 2)
    assert paper_lr(149) == pytest.approx(base * 0.94 ** 28)
    assert PaperLRDecay(0.5, 2, 1)(0) == 1 and PaperLRDecay(0.5, 2, 1)(1) == 0.5 and PaperLRDecay(0.5, 2, 1)(3) == 0.25


def test_trainer_applies_lr_per_epoch(tmp_path):
    # epochs of 6 samples = 2 steps; decay from epoch 1, every epoch, by 0.5
    cfg = make_cfg(tmp_path, "epoch_samples=6", "epochs=3", "optim.lr=0.1", "optim.lr_decay=0.5",
                   "optim.lr_decay_start=1", "optim.lr_decay_every=1")
    run(cfg)
    with open(tmp_path / "train_log.csv") as f:
        rows = list(csv.DictReader(f))
    assert [(int(r["epoch"]), float(r["lr"])) for r in rows] == [(0, 0.1), (0, 0.1), (1, 0.05), (1, 0.05),
                                                                 (2, 0.025), (2, 0.025)]


def test_cosine_schedule_follows_the_samples_seen(tmp_path):
    from pointfusion.training import CosineLR

    f = CosineLR(warmup=6, horizon=18, min_ratio=0.1)
    assert f(0) == pytest.approx(1 / 6) and f(5) == pytest.approx(1.0) and f(6) == pytest.approx(1.0)
    assert f(12) == pytest.approx(0.55) and f(18) == pytest.approx(0.1) and f(100) == pytest.approx(0.1)
    assert CosineLR(6, 18, 0.1, start=30)(20) == 1.0 and CosineLR(6, 18, 0.1, start=30)(30) == pytest.approx(1 / 6)
    # the trainer sets lr from the samples seen before each step (3 per step): 0, 3, 6, ... -> factors above
    cfg = make_cfg(tmp_path, "epochs=2", "optim.lr=0.1", "optim.schedule=cosine", "optim.warmup_samples=6",
                   "optim.horizon_samples=18", "optim.min_lr_ratio=0.1")
    run(cfg)
    with open(tmp_path / "train_log.csv") as fh:
        lrs = [float(r["lr"]) for r in csv.DictReader(fh)]
    assert lrs == pytest.approx([0.1 * f(3 * k) for k in range(len(lrs))], rel=1e-5)


def test_cosine_schedule_on_the_clock(tmp_path):
    from pointfusion.training import CosineLR

    f = CosineLR(warmup=6, horizon=10 ** 6, min_ratio=0.1, horizon_minutes=2.0)
    assert f(0, minutes=5.0) == pytest.approx(1 / 6)  # the warm-up stays in samples
    assert f(12, minutes=1.0) == pytest.approx(0.55) and f(12, minutes=2.0) == pytest.approx(0.1)
    assert f(12, minutes=9.0) == pytest.approx(0.1) and f(12) == pytest.approx(1.0, abs=1e-9)
    assert CosineLR(6, 18, 0.1, horizon_minutes=100.0)(18, minutes=1.0) == pytest.approx(0.1)  # samples first
    with pytest.raises(ValueError, match=r"optim.horizon_minutes must be 0 when optim.schedule_start is set"):
        apply_overrides(TrainConfig(), ["optim.horizon_minutes=5", "optim.schedule_start=100"])
    # in the trainer: a horizon far below one step's time puts every step after the warm-up at the floor
    cfg = make_cfg(tmp_path, "epochs=2", "optim.lr=0.1", "optim.schedule=cosine", "optim.warmup_samples=6",
                   "optim.horizon_samples=1000000", "optim.min_lr_ratio=0.1", "optim.horizon_minutes=1e-9")
    run(cfg)
    with open(tmp_path / "train_log.csv") as fh:
        lrs = [float(r["lr"]) for r in csv.DictReader(fh)]
    assert lrs[2:] == pytest.approx([0.01] * (len(lrs) - 2), rel=1e-5) and lrs[0] == pytest.approx(0.1 / 6, rel=1e-5)


def test_progress_lines_without_tqdm(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "tqdm", None)  # `from tqdm import tqdm` raises ImportError
    run(make_cfg(tmp_path, "progress=true", "log_every=2"))
    err = capsys.readouterr().err
    assert err.count("pointfusion train: step ") == 4 and "step 7/7" in err and "loss" in err and "samples/s" in err


# ---- config ------------------------------------------------------------------------------------------------------
def test_config_files_and_overrides(tmp_path):
    (tmp_path / "c.json").write_text(json.dumps({"batch_size": 4, "optim": {"lr": 3e-4},
                                                 "data": {"image_size": [64, 80]}, "model": {"width": 0.25}}))
    (tmp_path / "c.toml").write_text('batch_size = 4\nmodel = { width = 0.25 }\n[optim]\nlr = 3e-4\n'
                                     '[data]\nimage_size = [64, 80]\n')
    a, b = load_config(tmp_path / "c.json"), load_config(tmp_path / "c.toml")
    assert a == b
    assert a.batch_size == 4 and a.optim.lr == 3e-4 and a.data.image_size == (64, 80)
    assert a.model == ModelConfig(width=0.25)
    assert a.optim.betas == (0.9, 0.999) and a.epoch_samples == 60000  # defaults kept
    c = apply_overrides(a, ["optim.lr=1e-3", "data.image_size=32,48", "data.patterns.sfm=0", "amp=off",
                            "checkpoint.shard_mib=14", "validate=false"])
    assert c.optim.lr == 1e-3 and c.data.image_size == (32, 48) and c.data.patterns["sfm"] == 0
    assert c.amp == "off" and c.checkpoint.shard_mib == 14.0 and c.validate is False
    assert config_from_dict(config_to_dict(c)) == c  # the JSON round trip saved beside checkpoints


def test_model_section_is_typed_and_keeps_every_key():
    import dataclasses

    from pointfusion.models import PointFusionConfig

    # one ModelConfig field per architecture field (extra is unused), plus the preset
    names = {f.name for f in dataclasses.fields(PointFusionConfig)} - {"extra"}
    assert {f.name for f in dataclasses.fields(ModelConfig)} == names | {"preset"}
    # the keys configs/*.toml and scripts/gpu_*.sh set
    c = apply_overrides(TrainConfig(), ["model.preset=paper", "model.guidance=false", "model.point_depth_feature=false",
                                        "model.fill_sectors=8", "model.width=0.25", "model.channels=8,8,8,8,8"])
    assert c.model == ModelConfig(preset="paper", guidance=False, point_depth_feature=False, fill_sectors=8,
                                  width=0.25, channels=(8,) * 5)
    assert config_to_dict(c)["model"] == {"preset": "paper", "channels": [8] * 5, "width": 0.25, "guidance": False,
                                          "point_depth_feature": False, "fill_sectors": 8}  # only the given keys
    assert config_from_dict(config_to_dict(c)) == c
    arch = c.model.architecture()
    assert (arch.prior, arch.max_points_3d, arch.fill_sectors, arch.width) == ("none", 0, 8, 0.25)
    assert ModelConfig().architecture() == PointFusionConfig() == ModelConfig(preset="default").architecture()
    assert ModelConfig(width=0.5).architecture() == PointFusionConfig(width=0.5)  # no prior given: the fill model
    with pytest.raises(ValueError, match="unknown key 'model.widht'"):
        apply_overrides(TrainConfig(), ["model.widht=1"])
    with pytest.raises(ValueError, match="model.preset must be 'paper' or 'default'"):
        ModelConfig(preset="big").architecture()
    # the config.json of the shipped weights
    for d in sorted((Path(__file__).parents[1] / "pointfusion" / "weights").glob("*/config.json")):
        saved = json.loads(d.read_text())
        assert config_to_dict(config_from_dict(saved))["model"] == saved["model"]


def test_optimizer_and_rng_state_round_trip():
    import random

    import numpy as np

    p = torch.nn.Parameter(torch.randn(3))
    opt = torch.optim.Adam([p], lr=0.1)
    p.grad = torch.ones(3)
    opt.step()
    flat, rest = ckpt.flatten_optimizer_state(opt.state_dict())
    assert all(isinstance(v, torch.Tensor) for v in flat.values()) and "0.exp_avg" in flat
    back = ckpt.unflatten_optimizer_state(flat, rest)
    assert back["param_groups"] == opt.state_dict()["param_groups"]
    assert all(torch.equal(v, opt.state_dict()["state"][0][k]) for k, v in back["state"][0].items())
    state = ckpt.rng_state()
    draws = (torch.rand(2), np.random.rand(2), random.random())
    ckpt.set_rng_state(state)
    again = (torch.rand(2), np.random.rand(2), random.random())
    assert torch.equal(draws[0], again[0]) and (draws[1] == again[1]).all() and draws[2] == again[2]


@pytest.mark.parametrize("override, match", [
    ("optim.lrr=1", "unknown key 'optim.lrr'"),
    ("nope=1", "unknown key 'nope'"),
    ("batch_size=two", "batch_size must be an integer"),
    ("batch_size=0", "batch_size must be >= 1"),
    ("data.image_size=1,2,3", "data.image_size must be a list of 2 values"),
    ("amp=fp8", "amp must be 'auto', 'bf16' or 'off'"),
    ("data.doorways=2", r"data.doorways must be in \[0, 1\], got 2.0"),
    ("optim.horizon_minutes=-1", r"optim.horizon_minutes must be >= 0, got -1.0"),
    ("lr", "expected key=value"),
])
def test_config_override_errors(override, match):
    with pytest.raises(ValueError, match=match):
        apply_overrides(TrainConfig(), [override])


def test_config_file_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such file"):
        load_config(tmp_path / "missing.toml")
    (tmp_path / "bad.json").write_text('{"optim": {"betas": 3}}')
    with pytest.raises(ValueError, match=r"bad.json: optim.betas must be a list"):
        load_config(tmp_path / "bad.json")
    (tmp_path / "c.ini").write_text("")
    with pytest.raises(ValueError, match="unknown config format '.ini'"):
        load_config(tmp_path / "c.ini")


def test_yaml_config_when_available(tmp_path):
    yaml = pytest.importorskip("yaml")
    (tmp_path / "c.yaml").write_text(yaml.safe_dump({"optim": {"lr": 2e-4}, "data": {"val_points": [0, 5]}}))
    c = load_config(tmp_path / "c.yaml")
    assert c.optim.lr == 2e-4 and c.data.val_points == (0, 5)


# ---- checkpoints ---------------------------------------------------------------------------------------------------
def test_checkpoint_layout_weights_only_and_config(tmp_path):
    cfg = make_cfg(tmp_path, "max_steps=2")
    tr, summary = run(cfg)
    d = Path(summary["checkpoint"])
    assert d == ckpt.read_latest(tmp_path / "checkpoints") == ckpt.resolve_checkpoint(tmp_path)
    for f in d.glob("*.pt"):
        obj = torch.load(f, weights_only=True)  # only tensors / numbers / strings / lists / dicts inside
        assert isinstance(obj, dict)
    weights = torch.load(d / "model.pt", weights_only=True)
    assert not any(k.startswith("module.") for k in weights)
    assert_same_state(weights, tr.model.state_dict())
    assert config_from_dict(json.loads((d / "config.json").read_text())) == cfg
    index = json.loads((d / "model.index.json").read_text())
    assert index["metadata"]["progress"]["step"] == 2 and index["metadata"]["model_config"] == {"channels": 4}
    assert not list((tmp_path / "checkpoints").glob(".*"))  # no temporary leftovers


def test_checkpoint_write_is_atomic(tmp_path, monkeypatch):
    cfg = make_cfg(tmp_path, "max_steps=1")
    tr, summary = run(cfg)
    first = Path(summary["checkpoint"])
    real_save = torch.save
    calls = []

    def dying_save(obj, f, *a, **k):
        calls.append(1)
        if len(calls) == 2:  # die in the middle of writing the second file of the next checkpoint
            raise KeyboardInterrupt("killed")
        return real_save(obj, f, *a, **k)

    monkeypatch.setattr(torch, "save", dying_save)
    tr.step = 5
    with pytest.raises(KeyboardInterrupt):
        tr.save_checkpoint()
    monkeypatch.setattr(torch, "save", real_save)
    assert ckpt.read_latest(tmp_path / "checkpoints") == first  # still the complete previous checkpoint
    assert not (tmp_path / "checkpoints" / "step_00000005").exists()
    ckpt.load_tensors(first, "model")
    tr.save_checkpoint()  # the next save cleans up the leftovers of the killed one
    assert not list((tmp_path / "checkpoints").glob(".*tmp*"))
    assert ckpt.read_latest(tmp_path / "checkpoints").name == "step_00000005"


def test_sharding_and_sha256(tmp_path):
    g = torch.Generator().manual_seed(0)
    tensors = {f"layer{i}.weight": torch.randn(64, 64, generator=g) for i in range(10)}  # 16 KiB each
    tensors["count"] = torch.tensor(3)
    limit = 40_000
    index = ckpt.save_tensors(tmp_path, "model", tensors, max_shard_bytes=limit, dtype=torch.bfloat16,
                              metadata={"note": "x"})
    files = sorted(tmp_path.glob("model-*.pt"))
    assert len(files) == len(index["shards"]) > 1
    assert all(f.stat().st_size < limit for f in files)
    assert all(ckpt.sha256_file(tmp_path / s["file"]) == s["sha256"] for s in index["shards"])
    back, idx = ckpt.load_tensors(tmp_path, "model")
    assert list(back) == list(tensors) and idx["metadata"] == {"note": "x"} and idx["dtype"] == "bfloat16"
    assert back["layer3.weight"].dtype == torch.bfloat16 and back["count"].dtype == torch.int64
    assert torch.equal(back["layer3.weight"], tensors["layer3.weight"].bfloat16())
    # a damaged shard is reported by name
    victim = tmp_path / index["shards"][1]["file"]
    data = bytearray(victim.read_bytes())
    data[-100] ^= 0xFF
    victim.write_bytes(bytes(data))
    with pytest.raises(ckpt.CheckpointError, match=f"{victim.name}: SHA-256 .* does not match"):
        ckpt.load_tensors(tmp_path, "model")
    victim.unlink()
    with pytest.raises(ckpt.CheckpointError, match=f"shard {victim.name} listed in model.index.json is missing"):
        ckpt.load_tensors(tmp_path, "model")
    with pytest.raises(ckpt.CheckpointError, match="does not fit in a shard"):
        ckpt.save_tensors(tmp_path, "big", {"w": torch.zeros(20_000)}, max_shard_bytes=limit)


def test_trainer_writes_sharded_bf16_checkpoints(tmp_path):
    cfg = make_cfg(tmp_path, "max_steps=1", "checkpoint.shard_mib=0.02", "checkpoint.weights_dtype=bfloat16")
    with Trainer(cfg, model=StandInDepthModel(StandInDepthModel().config.__class__(channels=96)),
                 train_data=StandInStream(), val_data=[]) as tr:
        d = Path(tr.fit()["checkpoint"])
    shards = sorted(d.glob("model-*.pt"))
    assert len(shards) > 1 and all(f.stat().st_size < 0.02 * 2 ** 20 for f in shards)
    weights, index = ckpt.load_tensors(d, "model")
    assert index["dtype"] == "bfloat16" and weights["conv1.weight"].dtype == torch.bfloat16
    master, _ = ckpt.load_tensors(d, "master")  # float32 weights for an exact resume
    assert master["conv1.weight"].dtype == torch.float32
    assert torch.equal(master["conv1.weight"].bfloat16(), weights["conv1.weight"])


def test_strip_prefixes():
    sd = {"module.a.weight": torch.zeros(1), "_orig_mod.module.b": torch.ones(1), "c": torch.ones(2)}
    assert list(ckpt.strip_prefixes(sd)) == ["a.weight", "b", "c"]


# ---- exact resume --------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("extra", [[], ["checkpoint.weights_dtype=bfloat16", "checkpoint.shard_mib=0.01"],
                                   ["data.num_workers=1"]], ids=["fp32", "bf16-sharded", "workers"])
def test_resume_is_exact(tmp_path, extra):
    steps = 4  # crosses an epoch boundary (6 samples / epoch, 3 per step) with a decaying LR
    lr = ["optim.lr_decay_start=1", "optim.lr_decay_every=1", "optim.lr_decay=0.5", "optim.lr=0.01", "epoch_samples=6"]
    full, _ = run(make_cfg(tmp_path / "full", f"max_steps={steps}", *lr, *extra))
    half, s = run(make_cfg(tmp_path / "part", f"max_steps={steps // 2}", *lr, *extra))
    assert s["stopped"] == "max_steps" and s["step"] == steps // 2
    del half  # the "killed" process: only its checkpoint survives
    resumed, s2 = run(make_cfg(tmp_path / "part", f"max_steps={steps}", *lr, *extra), resume=tmp_path / "part")
    assert s2["step"] == steps and resumed.samples_seen == full.samples_seen == steps * 3
    assert_same_state(full.model.state_dict(), resumed.model.state_dict())
    fo, ro = full.optimizer.state_dict(), resumed.optimizer.state_dict()
    for pid in fo["state"]:
        for k, v in fo["state"][pid].items():
            assert torch.equal(v, ro["state"][pid][k])
    assert resumed.lr() == full.lr() == 0.01 * 0.5
    with open(tmp_path / "part" / "train_log.csv") as f:
        assert [int(r["step"]) for r in csv.DictReader(f)] == list(range(1, steps + 1))


def test_init_weights_starts_a_new_run_from_a_checkpoints_weights(tmp_path):
    trained, _ = run(make_cfg(tmp_path / "a", "max_steps=2", "optim.lr=0.01"))
    cfg = make_cfg(tmp_path / "b", "max_steps=0", "batch_size=2", "optim.lr=1e-3")  # another recipe and batch
    torch.manual_seed(1)  # other initial weights: only the loaded ones may make them equal
    with Trainer(cfg, model=StandInDepthModel(), train_data=StandInStream(), val_data=[],
                 init_weights=tmp_path / "a") as tr:
        assert tr.step == 0 and tr.samples_seen == 0 and not tr.optimizer.state  # a new run, a fresh Adam
        assert_same_state(trained.model.state_dict(), tr.model.state_dict())
    with pytest.raises(ValueError, match=r"--init-weights .*its model config \{\} differs from this run's "
                                         r"\{'width': 0.5\}"):
        Trainer(make_cfg(tmp_path / "c", "model.width=0.5"), model=StandInDepthModel(),
                train_data=StandInStream(), val_data=[], init_weights=tmp_path / "a")
    with pytest.raises(ValueError, match="--resume and --init-weights exclude each other"):
        Trainer(cfg, model=StandInDepthModel(), train_data=StandInStream(), val_data=[], resume=tmp_path / "a",
                init_weights=tmp_path / "a")


def test_resume_refuses_a_different_recipe(tmp_path):
    run(make_cfg(tmp_path, "max_steps=1"))
    with pytest.raises(ValueError, match=r"optim.lr: checkpoint 0.00012, now 0.001"):
        run(make_cfg(tmp_path, "max_steps=2", "optim.lr=1e-3"), resume=tmp_path)
    run(make_cfg(tmp_path, "max_steps=2", "epochs=5"), resume=tmp_path)  # run-length keys may change


def test_resume_without_training_state_warns(tmp_path):
    run(make_cfg(tmp_path, "max_steps=1", "checkpoint.training_state=false"))
    with pytest.warns(RuntimeWarning, match="no training state"):
        tr, s = run(make_cfg(tmp_path, "max_steps=2", "checkpoint.training_state=false"), resume=tmp_path)
    assert s["step"] == 2


def test_resume_in_a_later_epoch_does_not_warn_about_the_scheduler(tmp_path):
    # catching the per-epoch scheduler up before the run's first optimizer step is meant: no torch warning
    run(make_cfg(tmp_path, "max_steps=5", "checkpoint.training_state=false"))  # step 5 is in epoch 1
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        tr, s = run(make_cfg(tmp_path, "max_steps=6", "checkpoint.training_state=false"), resume=tmp_path)
    assert s["step"] == 6 and tr.epoch == 1
    assert not [w for w in seen if "lr_scheduler.step()" in str(w.message)], [str(w.message) for w in seen]


class _SignalAt(StandInStream):
    def __getitem__(self, g):
        if g == 4:  # SIGTERM arrives while the second batch is being prepared
            os.kill(os.getpid(), signal.SIGTERM)
        return super().__getitem__(g)


def test_sigterm_stops_with_a_checkpoint(tmp_path):
    tr, s = run(make_cfg(tmp_path), data=_SignalAt())
    assert s["stopped"] == "signal" and s["step"] == 2
    assert ckpt.read_latest(tmp_path / "checkpoints").name == "step_00000002"
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # handler restored


# ---- the real model on synthetic scenes ----------------------------------------------------------------------------
from tiny_model import REAL, TINY, tiny_checkpoint  # noqa: E402,F401


@REAL
def test_real_run_validates_and_checkpoints(tiny_checkpoint):
    run_dir = tiny_checkpoint.parent.parent
    with open(run_dir / "val_log.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["points"]) for r in rows] == [0, 16]  # one epoch, validated at both counts
    assert all(float(r["rmse"]) > 0 and int(r["n_images"]) == 2 for r in rows)
    cfg = config_from_dict(json.loads((tiny_checkpoint / "config.json").read_text()))
    assert cfg.model.to_dict() == {"width": 0.125} and cfg.data.image_size == (32, 40)
    index = json.loads((tiny_checkpoint / "model.index.json").read_text())
    assert index["metadata"]["model_config"]["width"] == 0.125


@REAL
def test_real_training_runs_on_the_reference_ops(tmp_path):
    import pointfusion

    pointfusion.set_use_reference(True)
    try:
        cfg = apply_overrides(TrainConfig(), [f"output_dir={tmp_path}", "max_steps=1", "validate=false"] + TINY)
        with Trainer(cfg) as tr:
            assert tr.fit()["step"] == 1
    finally:
        pointfusion.set_use_reference(False)


@REAL
@pytest.mark.cuda
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_real_training_on_cuda_learns_and_resumes_on_cpu(tmp_path):
    """The real model and data on the GPU (scenes rendered there, bf16 autocast): the loss falls over a fixed batch
    stream, and the checkpoint it writes resumes on the CPU."""
    over = [o for o in TINY if not o.startswith(("device=", "epoch_samples="))]
    cfg = apply_overrides(TrainConfig(), [f"output_dir={tmp_path}", "device=cuda", "data.render_device=train",
                                          "data.train_scenes=4", "epoch_samples=8", "epochs=30", "validate=false",
                                          "optim.lr=1e-3", "data.augment=false"] + over)
    with Trainer(cfg) as tr:
        summary = tr.fit()
        assert tr.amp and tr.device.type == "cuda"
    with open(tmp_path / "train_log.csv") as f:
        losses = [float(r["loss"]) for r in csv.DictReader(f)]
    assert len(losses) == 120
    first, last = sum(losses[:12]) / 12, sum(losses[-12:]) / 12
    assert last < 0.8 * first, (first, last)
    cpu = apply_overrides(config_from_dict(json.loads((Path(summary["checkpoint"]) / "config.json").read_text())),
                          ["device=cpu", "epochs=31"])
    with Trainer(cpu, resume=summary["checkpoint"]) as tr:
        assert tr.step == 120
        assert tr.fit()["step"] == 124


def test_init_weights_may_add_the_image_guidance(tmp_path):
    """--init-weights from a checkpoint without ``model.image_guidance`` into a run with it: the same network plus
    zero-weighted image inputs (the only model key allowed to differ)."""
    from pointfusion.models import build_model

    a = make_cfg(tmp_path / "a", "max_steps=0", "model.width=0.25")
    torch.manual_seed(0)
    with Trainer(a, model=build_model(a.model), train_data=StandInStream(), val_data=[]) as tr:
        tr.fit()
        saved = {k: v.clone() for k, v in tr.model.state_dict().items()}
    b = make_cfg(tmp_path / "b", "max_steps=0", "model.width=0.25", "model.image_guidance=true")
    torch.manual_seed(1)
    with Trainer(b, model=build_model(b.model), train_data=StandInStream(), val_data=[],
                 init_weights=tmp_path / "a") as tr:
        state = tr.model.state_dict()
    for k, v in saved.items():
        if k.endswith("inp.0.weight") and k.startswith("nets."):
            assert torch.equal(state[k][:, :-3], v) and not state[k][:, -3:].any(), k
        else:
            assert torch.equal(state[k], v), k
    with pytest.raises(ValueError, match="differs from this run's"):  # anything else still has to match
        Trainer(make_cfg(tmp_path / "c", "model.width=0.5", "model.image_guidance=true"),
                model=build_model(make_cfg(tmp_path / "c", "model.width=0.5").model),
                train_data=StandInStream(), val_data=[], init_weights=tmp_path / "a")
