"""Package a trained checkpoint as a bundled one: fp16 storage, plus the SW parameters tuned on validation data.

    python scripts/package_checkpoint.py TRAINED.safetensors VAL_SWEEP.json NAME
VAL_SWEEP.json is `ascsw-eval --sweep --format json` on validation sequences (not the test sequences): the
best 2-class mIoU there becomes the checkpoint's recommended SW setting.
"""
import json
import sys

from ascsw import checkpoint


def main(trained: str, sweep_json: str, name: str) -> None:
    model = checkpoint.load(trained)
    report = json.loads(open(sweep_json).read())
    rows = report["sweep"][model.config.architecture]
    best = max(rows, key=lambda r: (r["miou"], -r["window"]))
    raw = next(r for r in report["rows"] if r["model"] == model.config.architecture and not r["sw"])
    sw = {"kernel": best["kernel"], "window": best["window"], "tolerance": best["tolerance"]}
    tuning = {"data": report["data"], "frames": report["frames"], "chosen": sw, "chosen_miou": best["miou"],
              "no_sw_miou": raw["miou"], "grid": "kernels (1,1) (1,2) (2,1) (2,2) x windows x tolerances"}
    out = checkpoint.BUNDLED_DIR / f"{name}.safetensors"
    checkpoint.save(model, out, half=True, sw=sw, sw_tuning=tuning, **model.metadata)
    print(f"wrote {out}: recommended SW {sw} (validation mIoU {best['miou']:.4f} vs {raw['miou']:.4f} without SW)")


if __name__ == "__main__":
    main(*sys.argv[1:4])
