"""``kite-train``: train the grounding network or a skill's waypoint policy on a KITE dataset.

Examples::

    kite-train grounding --data datasets/tabletop --out runs/grounding
    kite-train grounding --data datasets/kite_import --out runs/g_rgb --depth off --resolution 128x128
    kite-train grounding --data ds --out runs/g_clip --image-encoder clip --text-encoder clip \\
        --clip-dir ~/models/clip-vit-base-patch32
    kite-train skill --skill pick --data datasets/tabletop --out runs/pick --points 4096
    kite-train skill --skill open --data ds --out runs/open --resume
    torchrun --nproc-per-node 2 -m training.cli skill --skill pick --data ds --out runs/pick_ddp

Defaults suit a 2-core CPU and ~50 demos per skill: grounding at 160x120 for 20 epochs,
skills on 4096-point subsets for 60 epochs. Outputs (``--out``): config.json, model.pt (best
on val), checkpoint.pt (for --resume), metrics.jsonl, curves.png, final_metrics.json and, for
grounding, val_grid.png. Prints the final val metrics as JSON.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys


def _size(text: str) -> tuple[int, int]:
    """'160x120' (width x height) -> (height, width)."""
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"--resolution must be WIDTHxHEIGHT, got {text!r}") from e
    return h, w


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="kite-train", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)

    def common(sp, epochs: int, batch: int, lr: float):
        sp.add_argument("--data", required=True, help="dataset directory (kite-build-dataset output)")
        sp.add_argument("--out", required=True, help="run directory to write")
        sp.add_argument("--epochs", type=int, default=epochs)
        sp.add_argument("--batch-size", type=int, default=batch)
        sp.add_argument("--lr", type=float, default=lr)
        sp.add_argument("--seed", type=int, default=0)
        sp.add_argument("--device", default="auto", help="auto | cpu | cuda | cuda:N")
        sp.add_argument("--workers", type=int, default=0, help="DataLoader worker processes")
        sp.add_argument("--threads", type=int, default=0, help="torch CPU threads (0 = torch default)")
        sp.add_argument("--eval-split", default="val", choices=("val", "test"))
        sp.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
        sp.add_argument("--no-progress", action="store_true", help="hide the tqdm progress bars")
        sp.add_argument("-v", "--verbose", action="store_true")

    g = sub.add_parser("grounding", help="train the (image, instruction) -> keypoint heatmap network")
    common(g, epochs=20, batch=8, lr=5e-4)
    g.add_argument("--resolution", type=_size, default=(120, 160), help="training WIDTHxHEIGHT (default 160x120)")
    g.add_argument("--width", type=int, default=32, help="network width (channels of the first stage)")
    g.add_argument("--sigma", type=float, default=4.0, help="Gaussian target sigma in pixels (training resolution)")
    g.add_argument("--depth", default="auto", choices=("auto", "rgbd", "off"),
                   help="auto: RGB-D spatial stream when the dataset has depth, else RGB only")
    g.add_argument("--image-encoder", default="resnet", choices=("resnet", "clip"))
    g.add_argument("--text-encoder", default="minilm", choices=("minilm", "clip"))
    g.add_argument("--clip-dir", default=None, help="local transformers CLIPModel directory (save_pretrained)")
    g.add_argument("--no-augment", action="store_true")

    s = sub.add_parser("skill", help="train one skill's PointNet++ waypoint policy")
    common(s, epochs=60, batch=8, lr=1e-3)
    s.add_argument("--skill", required=True, help="skill label, e.g. pick | place | open | close")
    s.add_argument("--points", type=int, default=4096, help="training subset size per cloud (0 = full cloud)")
    s.add_argument("--width", type=float, default=0.5, help="MLP width multiplier (1.0 = the paper-size net)")
    s.add_argument("--npoints", default="512,128,32,8", help="centroids per set-abstraction level")
    s.add_argument("--radii", default="0.05,0.1,0.2,0.4", help="ball radii per level (metres)")
    s.add_argument("--rotation", default="quat", choices=("quat", "6d"))
    s.add_argument("--mask-radius", type=float, default=10.0, help="keypoint region radius in pixels")
    s.add_argument("--keypoint-noise", type=float, default=3.0, help="keypoint jitter (px std) when training")
    s.add_argument("--label-radius", type=float, default=0.05, help="points within this of a waypoint are its class (m)")
    s.add_argument("--backend", default="auto", choices=("auto", "fast", "torch"), help="FPS/ball-query back-end")
    s.add_argument("--include-failed", action="store_true", help="also train on failed demos")
    s.add_argument("--symmetric-grasp", action="store_true",
                   help="rotation loss modulo a 180° turn about the gripper axis (parallel-jaw symmetry)")
    return p


def _floats(text: str, name: str, cast=float) -> tuple:
    try:
        return tuple(cast(x) for x in text.split(",") if x.strip())
    except ValueError as e:
        raise SystemExit(f"kite-train: {name} must be comma-separated numbers, got {text!r}") from e


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    import torch  # after parsing: --help stays fast

    torch.set_flush_denormal(True)
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    try:
        if args.command == "grounding":
            from training.grounding_model import GroundingModelConfig
            from training.grounding_train import GroundingTrainConfig, train_grounding

            mcfg = GroundingModelConfig(image_encoder=args.image_encoder, text_encoder=args.text_encoder,
                                        clip_dir=args.clip_dir, width=args.width, image_height=args.resolution[0],
                                        image_width=args.resolution[1], sigma_px=args.sigma,
                                        depth_mode="off" if args.depth == "off" else "rgbd")
            tcfg = GroundingTrainConfig(epochs=args.epochs, batch_size=args.batch_size, lr=args.lr, seed=args.seed,
                                        device=args.device, num_workers=args.workers, eval_split=args.eval_split,
                                        augment=not args.no_augment, progress=not args.no_progress)
            res = train_grounding(args.data, args.out, mcfg, tcfg, resume=args.resume, depth_mode=args.depth)
        else:
            from training.pointnet2_model import PointNet2Config
            from training.skill_data import SkillDataConfig
            from training.skill_train import SkillTrainConfig, train_skill

            mcfg = PointNet2Config(npoints=_floats(args.npoints, "--npoints", int), radii=_floats(args.radii, "--radii"),
                                   width=args.width, rotation=args.rotation)
            dcfg = SkillDataConfig(num_points=args.points, mask_radius_px=args.mask_radius,
                                   keypoint_noise_px=args.keypoint_noise, label_radius_m=args.label_radius)
            tcfg = SkillTrainConfig(epochs=args.epochs, batch_size=args.batch_size, lr=args.lr, seed=args.seed,
                                    device=args.device, num_workers=args.workers, eval_split=args.eval_split,
                                    backend=args.backend, include_failed=args.include_failed,
                                    symmetric_grasp=args.symmetric_grasp,
                                    progress=not args.no_progress)
            res = train_skill(args.data, args.skill, args.out, mcfg, dcfg, tcfg, resume=args.resume)
    except (ValueError, FileNotFoundError, RuntimeError) as e:
        print(f"kite-train: error: {e}", file=sys.stderr)
        return 2
    if res.metrics:
        print(json.dumps({"run_dir": str(res.run_dir), "eval_split": res.eval_split, **res.metrics}, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
