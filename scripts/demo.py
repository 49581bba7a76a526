"""`make demo`: the main job end to end on the embedded default data, in a few minutes on a CPU.

1. Model: the shipped small checkpoint (pointfusion/weights/pointfusion-small) when there is one; else a previous
   demo training in runs/demo-small; else trains the small model (configs/small.toml, width 0.25) on synthetic
   scenes for --minutes, with two changes for so short a run: indoor scenes only (the real frame is indoors) and
   lr 1e-3 (the paper's 1.2e-4 is for 150 epochs; in a few hundred steps 1e-3 reaches a far lower loss).
2. A real frame: the bundled TUM RGB-D frame (tests/data/tum_rgbd, see tests/data/NOTICE), 200 points drawn
   uniformly from its depth (the paper's "random points" protocol).
3. `pointfusion predict` on it: depth PNG (mm), .npy, colour-mapped depth, confidence, coloured PLY in demo_out/.
4. The model next to the baselines (nearest, linear, IP-Basic) on that frame at 0-500 points: a table, printed as
   measured whichever wins, plus results.json / results.md / rmse_vs_points.png in demo_out/eval/.

    python scripts/demo.py [--minutes 3] [--out demo_out] [--retrain]
"""
from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
FRAME = ROOT / "tests" / "data" / "tum_rgbd"
RUN = ROOT / "runs" / "demo-small"


def find_or_train(minutes: float, retrain: bool) -> Path:
    from pointfusion import checkpoint as ckpt
    from pointfusion.inference import WEIGHTS_DIR
    from pointfusion.training import Trainer, apply_overrides, load_config

    shipped = WEIGHTS_DIR / "pointfusion-small"
    if (shipped / "model.index.json").is_file():
        print(f"demo: using the shipped small checkpoint {shipped}")
        return shipped
    if retrain and RUN.exists():
        shutil.rmtree(RUN)
    latest = ckpt.read_latest(RUN / "checkpoints")
    if latest is not None:
        print(f"demo: no shipped checkpoint; reusing the demo's earlier training {latest} (--retrain to redo)")
        return latest
    print(f"demo: no shipped small checkpoint, so training the small model (configs/small.toml, indoor scenes, "
          f"lr 1e-3) on synthetic scenes for {minutes:g} minutes")
    cfg = apply_overrides(load_config(ROOT / "configs" / "small.toml"),
                          [f"output_dir={RUN}", f"max_minutes={minutes}", "data.kind=indoor", "optim.lr=1e-3",
                           "tensorboard=false"])
    torch.manual_seed(cfg.seed)
    with Trainer(cfg) as trainer:
        n = sum(p.numel() for p in trainer.model.parameters())
        print(f"demo: {n:,} parameters, batch {cfg.batch_size} at {cfg.data.image_size[0]}x{cfg.data.image_size[1]}, "
              f"{torch.get_num_threads()} threads")
        summary = trainer.fit()
        val = trainer.validate()
    print(f"demo: trained {summary['step']} steps ({summary['samples_seen']} samples) in "
          f"{trainer.train_seconds / 60:.1f} min, last loss {summary['last_loss']:.3f}")
    for count, m in val.items():
        print(f"demo:   synthetic validation @ {count:>3} points: RMSE {m['rmse']:.3f} m, REL {m['rel']:.3f}, "
              f"delta1 {m['delta1']:.3f} ({m['n_images']} scenes never trained on)")
    return Path(summary["checkpoint"])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=3.0, help="training time when no checkpoint exists")
    ap.add_argument("--out", default=str(ROOT / "demo_out"))
    ap.add_argument("--retrain", action="store_true", help="ignore an earlier demo training")
    args = ap.parse_args()
    t0 = time.monotonic()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    import pointfusion
    from pointfusion.cli import main as cli
    from pointfusion.data import RGBDFolder, uniform_points
    from pointfusion.evaluate import evaluate, write_report

    checkpoint = find_or_train(args.minutes, args.retrain)

    frames = RGBDFolder(FRAME)
    frame = frames[0]
    K = frame["intrinsics"]
    pts = uniform_points(frame["depth"][0], K, 200, generator=torch.Generator().manual_seed(0))
    np.save(out / "points_200.npy", pts.numpy())
    print(f"\ndemo: real frame {FRAME / 'TUM_color.png'} (TUM RGB-D, 640x480), 200 points from its depth")
    code = cli(["predict", "--image", str(FRAME / "TUM_color.png"), "--points", str(out / "points_200.npy"),
                "--intrinsics", ",".join(f"{v:g}" for v in (K[0, 0], K[1, 1], K[0, 2], K[1, 2])),
                "--checkpoint", str(checkpoint), "--out", str(out), "--device", "cpu"])
    if code:
        return code

    model = pointfusion.load_model(checkpoint, device="cpu")
    results = evaluate(model, frames, counts=(0, 2, 32, 200, 500), patterns=("uniform",), model_name="pointfusion")
    results.update(data=f"rgbd:{FRAME}", checkpoint=str(checkpoint))
    paths = write_report(results, out / "eval", title="Bundled TUM RGB-D frame, uniform points from its depth")
    m = results["metrics"]["uniform"]
    print("\ndemo: RMSE (m) on the real frame, lower is better (one frame: a smoke test, not a benchmark)")
    print("  points " + "".join(f"{n:>9}" for n in results["counts"]))
    for method in results["methods"]:
        cells = [m[method][str(n)]["rmse"] for n in results["counts"]]
        print(f"  {method:<7}" + "".join(f"{'n/a' if v is None else format(v, '.3f'):>9}" for v in cells))
    at = {k: m[k]["200"]["rmse"] for k in results["methods"]}
    best_base = min((k for k in at if k != "pointfusion"), key=lambda k: at[k])
    diff = (at["pointfusion"] - at[best_base]) / at[best_base]
    verdict = "better" if diff < 0 else "worse"
    print(f"\ndemo: at 200 points the model's RMSE is {at['pointfusion']:.3f} m, {abs(diff):.0%} {verdict} than the "
          f"best baseline ({best_base}, {at[best_base]:.3f} m).")
    from pointfusion.inference import WEIGHTS_DIR

    if diff >= 0 and checkpoint != WEIGHTS_DIR / "pointfusion-small":
        print("demo: the model is far from converged (minutes of training), so interpolation still wins; train "
              "longer, on a GPU for a useful model, or use the shipped checkpoint (docs/model_card.md).")
    elif diff >= 0:
        print("demo: interpolation still wins on this frame. For the shipped small model (width 0.25, "
              "docs/model_card.md) docs/results.md (sessions 10 and 15) shows where: it beats the fill nearer "
              "than 4 m and moves the far background (the top corners, 6-10 m: 1.4% of the pixels, 73% of its "
              "squared error) nearer still; the real validation sets there are the fairer measure. A full-width "
              "model trained on a GPU is the fix still to come.")
    print(f"demo: outputs in {out}: TUM_color_depth.png (uint16 mm), TUM_color_depth.npy, TUM_color_depth_color.png, "
          f"TUM_color_confidence.png, TUM_color.ply, eval/{paths['json'].name}, eval/{paths['markdown'].name}"
          + (f", eval/{paths['plot'].name}" if paths["plot"] else ""))
    print(f"demo: done in {(time.monotonic() - t0) / 60:.1f} min")
    return 0


if __name__ == "__main__":
    sys.exit(main())
