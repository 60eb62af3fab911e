"""Package a trained checkpoint as a bundled one: fp16 storage, plus the SW parameters tuned on validation data.

    python scripts/package_checkpoint.py TRAINED.safetensors VAL_SWEEP.json NAME
VAL_SWEEP.json is `ascsw-eval --sweep --format json` on validation sequences (not the test sequences): the
setting whose gain in 2-class mIoU there is surest across sequences (`evaluation.most_consistent`) becomes the
checkpoint's recommended SW setting.
"""
import json
import sys

from ascsw import checkpoint
from ascsw.evaluation import most_consistent, sw_effect


def main(trained: str, sweep_json: str, name: str) -> None:
    model = checkpoint.load(trained)
    report = json.loads(open(sweep_json).read())
    rows = report["sweep"][model.config.architecture]
    raw = next(r for r in report["rows"] if r["model"] == model.config.architecture and not r["sw"])
    best = most_consistent(rows, raw)
    effect = sw_effect(raw, best)
    sw = {"kernel": best["kernel"], "window": best["window"], "tolerance": best["tolerance"]}
    if best.get("match_distance") is not None:
        sw["match_distance"] = best["match_distance"]
    distances = sorted({r.get("match_distance") or 0.0 for r in rows})
    distances = ["default" if d == 0.0 else d for d in distances]
    tuning = {"data": report["data"], "sequences": report["sequences"], "frames": report["frames"], "chosen": sw,
              "chosen_miou": best["miou"], "no_sw_miou": raw["miou"],
              "rule": "highest lower end of the 95% interval of the mean per-sequence mIoU change",
              "sequences_improved": effect["sequences_improved"], "interval_95": effect["interval_95"],
              "grid": "kernels (1,1) (1,2) (2,1) (2,2) x windows x tolerances x match distances "
                      f"{distances} px"}
    out = checkpoint.BUNDLED_DIR / f"{name}.safetensors"
    # re-packaging a bundled checkpoint replaces its earlier tuning record
    kept = {k: v for k, v in model.metadata.items() if k not in ("format", "format_version", "sw_tuning")}
    checkpoint.save(model, out, half=True, sw=sw, sw_tuning=tuning, **kept)
    lo, hi = effect["interval_95"]
    print(f"wrote {out}: recommended SW {sw} (validation mIoU {best['miou']:.4f} vs {raw['miou']:.4f} without SW, "
          f"better on {effect['sequences_improved']} of {effect['sequences']} sequences, [{lo:+.4f}, {hi:+.4f}])")


if __name__ == "__main__":
    main(*sys.argv[1:4])
