"""ascsw-info: parameters (used, and as the paper counts them), MACs and FLOPs, per-module breakdown."""
from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import List, Optional

from ascsw.cli import _options as opt
from ascsw.cli._common import run_cli
from ascsw.runtime.sizes import parse_network_size


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ascsw-info", description=__doc__)
    p.add_argument("model", nargs="?", help="registered model name, bundled checkpoint name, or checkpoint file")
    opt.add_input_size(p, "the model's, 224x224")
    opt.deprecated(p, "--resolution", "input_size", "--input-size HxW")
    p.add_argument("--arch", help="architecture of a bare state_dict file")
    opt.add_format(p)
    opt.deprecated(p, "--json", "format", "--format json", const="json")
    p.add_argument("--list", action="store_true", help="list the registered models and bundled checkpoints")
    return p


def load_any(spec: str, arch: Optional[str] = None):
    """A checkpoint file, else a registered architecture (random weights)."""
    from ascsw import checkpoint
    from ascsw.errors import AscswError
    from ascsw.models import create_model, list_models

    if spec in list_models() and not Path(spec).exists():
        return create_model(spec), "architecture (random weights)"
    if not Path(spec).exists() and "/" not in spec and "." not in spec and spec not in checkpoint.list_bundled():
        raise AscswError(f"{spec!r} is neither a file nor a registered model; models: {', '.join(list_models())}")
    return checkpoint.load(spec, architecture=arch), "checkpoint"


def describe_command(argv: Optional[List[str]]) -> int:
    from ascsw.cli._common import require_export_extra

    args = build_parser().parse_args(argv)
    require_export_extra("ascsw-info (it builds the networks)")
    from ascsw import checkpoint
    from ascsw.models import describe, list_models
    from ascsw.models.complexity import summarize

    if args.list or not args.model:
        for name in list_models():
            print(f"{name:28s} {describe(name)}")
        for name in checkpoint.list_bundled():
            print(f"{name:28s} bundled checkpoint: {checkpoint.bundled(name)}")
        return 0
    model, kind = load_any(args.model, args.arch)
    # multiples of 16, the larger output stride: never smaller than the model's stride
    size = parse_network_size(args.input_size) if args.input_size else tuple(model.config.input_size)
    s = summarize(model, size)
    if args.format == "json":
        print(json.dumps({"model": model.config.architecture, "source": kind, **s}, indent=2))
        return 0
    print(f"{model.config.architecture} ({kind}) at {size[0]}x{size[1]}")
    print(f"  parameters: {s['params_used'] / 1e6:.2f}M used, {s['params_paper'] / 1e6:.2f}M as the paper counts "
          "(with torchvision's unused features.18 and classifier)")
    print(f"  MACs: {s['macs'] / 1e9:.4f} G   FLOPs (2 x MACs): {s['flops'] / 1e9:.2f} G")
    print(f"  {'module':32s} {'params':>10s} {'GMACs':>9s} {'share':>6s}")
    for name, g in s["breakdown"].items():
        print(f"  {name:32s} {g['params']:>10,d} {g['macs'] / 1e9:>9.4f} {100 * g['macs'] / s['macs']:>5.1f}%")
    report = getattr(model, "load_report", None)
    if report is not None:
        print(f"  weights: {report.summary()}")
    return 0


def main(argv: Optional[List[str]] = None) -> int:
    return run_cli("ascsw-info", describe_command, argv)


if __name__ == "__main__":
    raise SystemExit(main())
