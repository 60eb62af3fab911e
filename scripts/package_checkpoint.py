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
    if best.get("match_distance") is not None:
        sw["match_distance"] = best["match_distance"]
    distances = sorted({r.get("match_distance") or 0.0 for r in rows})
    distances = ["default" if d == 0.0 else d for d in distances]
    tuning = {"data": report["data"], "sequences": report["sequences"], "frames": report["frames"], "chosen": sw,
              "chosen_miou": best["miou"], "no_sw_miou": raw["miou"],
              "grid": "kernels (1,1) (1,2) (2,1) (2,2) x windows x tolerances x match distances "
                      f"{distances} px"}
    out = checkpoint.BUNDLED_DIR / f"{name}.safetensors"
    # re-packaging a bundled checkpoint replaces its earlier tuning record
    kept = {k: v for k, v in model.metadata.items() if k not in ("format", "format_version", "sw_tuning")}
    checkpoint.save(model, out, half=True, sw=sw, sw_tuning=tuning, **kept)
    print(f"wrote {out}: recommended SW {sw} (validation mIoU {best['miou']:.4f} vs {raw['miou']:.4f} without SW)")


if __name__ == "__main__":
    main(*sys.argv[1:4])
