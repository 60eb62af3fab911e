"""ascsw-train: train a registered model on an image/mask folder (resumable; progress shows loss and val IoU)."""
from __future__ import annotations

import argparse
from typing import List, Optional

from ascsw.cli import _options as opt
from ascsw.cli._common import Bound, check_bounds, run_cli, threads_bound
from ascsw.runtime.sizes import parse_network_size

TRAIN_BOUNDS = {"steps": Bound(1, 10 ** 7), "threads": threads_bound(),
                "batch": Bound(2, 1024, why="samples a step: BatchNorm in training needs two"),
                "val_every": Bound(1, 10 ** 7), "seed": Bound(0, 2 ** 32 - 1),
                "lr": Bound(0.0, 10.0, integer=False, low_open=True),
                "zoom_out": Bound(1.0, 16.0, integer=False, unit="times")}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ascsw-train", description=__doc__)
    p.add_argument("data", help="folder with images/ and masks/ (e.g. from `ascsw-data topdown`)")
    p.add_argument("-m", "--model", default="ascnet", help="registered model name (see `ascsw-info --list`)")
    p.add_argument("-o", "--out", required=True, help="checkpoint to write (.safetensors)")
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--lr", type=float, default=1e-3, help="peak Adam learning rate (one-cycle schedule)")
    p.add_argument("--input-size", default="224x224")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--val-every", type=int, default=200)
    p.add_argument("--backbone-weights", help="torchvision mobilenet_v2 state_dict file to start from")
    p.add_argument("--init", help="start from this checkpoint's weights (fine-tuning); its provenance is kept")
    p.add_argument("--zoom-out", type=float, default=1.0, metavar="F",
                   help="also show half the samples zoomed out up to F times (thinner cables, as a mobile camera "
                        "sees them); 1 = off")
    p.add_argument("--half", action="store_true", help="store the checkpoint's weights in fp16")
    opt.add_force_quiet(p, "an existing checkpoint")
    return p


def train_command(argv: Optional[List[str]]) -> int:
    from ascsw.cli._common import require_export_extra
    from ascsw.fsutil import check_writable

    args = build_parser().parse_args(argv)
    check_bounds(args, TRAIN_BOUNDS)
    size = parse_network_size(args.input_size)  # what the checkpoint it writes must hold
    require_export_extra("training")
    from ascsw.models import default_options
    from ascsw.training.loop import TrainOptions, default_state_path, train

    default_options(args.model)  # unknown names fail here, before any work
    check_writable(args.out, args.force, inputs=[args.data, args.init, args.backbone_weights])
    check_writable(default_state_path(args.out), force=True)  # the resumable state, saved during training
    opts = TrainOptions(model=args.model, data=args.data, out=args.out, steps=args.steps, batch=args.batch,
                        lr=args.lr, size=size, seed=args.seed,
                        threads=args.threads, val_every=args.val_every, backbone_weights=args.backbone_weights,
                        init=args.init, half=args.half, zoom_out=args.zoom_out)
    prov = train(opts, progress=not args.quiet)
    print(f"wrote {args.out} after {prov['steps']} steps in {prov['train_time_s']:.0f} s; "
          f"final validation cable IoU {prov['history'][-1]['val_iou']:.3f}")
    return 0


def main(argv: Optional[List[str]] = None) -> int:
    return run_cli("ascsw-train", train_command, argv)


if __name__ == "__main__":
    raise SystemExit(main())
