"""Reliability diagram of a checkpoint on a split, before and after its calibration (a PNG, no plotting library).

Every (instruction, candidate) pair is a point; 15 equal-width bins of the likelihood; each bin's
share of targets against its mean likelihood. A calibrated model lies on the diagonal.

Usage: python -m bench reliability RUN DATA --out docs/reliability.png [--split validation]
"""

from __future__ import annotations

from pathlib import Path

from PIL import Image, ImageDraw

from bench.harness import parser, write_json

W, H, PAD = 560, 600, 60


def draw(before: list[dict], after: list[dict], title: str, ece_before: float, ece_after: float) -> Image.Image:
    """Both curves on one square plot, bins' counts as dot sizes."""
    img = Image.new("RGB", (W, H), "white")
    d = ImageDraw.Draw(img)
    side = W - 2 * PAD
    x0, y0 = PAD, PAD + 20
    px = lambda v: x0 + v * side
    py = lambda v: y0 + (1 - v) * side
    d.rectangle([x0, y0, x0 + side, y0 + side], outline="black")
    for k in range(0, 11, 2):
        v = k / 10
        d.line([px(v), y0 + side, px(v), y0 + side + 5], fill="black")
        d.text((px(v) - 8, y0 + side + 8), f"{v:.1f}", fill="black")
        d.line([x0 - 5, py(v), x0, py(v)], fill="black")
        d.text((x0 - 32, py(v) - 6), f"{v:.1f}", fill="black")
    d.line([px(0), py(0), px(1), py(1)], fill=(170, 170, 170), width=1)
    total = max(sum(b["count"] for b in before), 1)
    for bins, colour in ((before, (220, 60, 40)), (after, (30, 90, 220))):
        pts = [(px(b["confidence"]), py(b["accuracy"])) for b in bins]
        if len(pts) > 1:
            d.line(pts, fill=colour, width=2)
        for b, (x, y) in zip(bins, pts):
            r = 2 + 10 * (b["count"] / total) ** 0.5
            d.ellipse([x - r, y - r, x + r, y + r], outline=colour, width=2)
    d.text((x0, 12), title, fill="black")
    d.text((x0, 30), f"red: raw likelihood (ECE {ece_before:.3f})", fill=(220, 60, 40))
    d.text((x0 + 250, 30), f"blue: calibrated (ECE {ece_after:.3f})", fill=(30, 90, 220))
    d.text((x0 + side / 2 - 60, y0 + side + 26), "mean likelihood in the bin", fill="black")
    d.text((6, y0 - 16), "share of targets", fill="black")
    return img


def report(entry: dict) -> list[str]:
    """RESULTS.md's table of one stored result."""
    from bench.report import table

    row = [entry["split"], entry["pairs"], entry["ece_uncalibrated"], entry["ece"]]
    return table(["split", "pairs", "ECE, raw likelihood", "ECE, calibrated"], [row])


def main() -> None:
    from mtcm_viz.inference import prepare_inference
    from mtcm_viz.metrics import ece, reliability
    from mtcm_viz.reliability.calibration import pairs_of

    ap = parser(__doc__)
    ap.add_argument("run", type=Path)
    ap.add_argument("data", type=Path)
    ap.add_argument("--split", default="validation")
    ap.add_argument("--out", type=Path, default=Path("bench/out/reliability.png"))
    args = ap.parse_args()
    inf = prepare_inference(args.run, args.data, split=args.split, cache_dir=args.cache_dir)
    raw = inf.score(calibrated=False)
    targets = [s.target for s in inf.ds.samples]
    p, y = pairs_of(raw.likelihood, targets)
    q, _ = pairs_of(inf.calibrated(raw).likelihood, targets)
    title = f"{inf.ck.model_type} on {args.data.name} [{args.split}]: {len(p)} pairs, 15 bins"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    draw(reliability(p, y), reliability(q, y), title, ece(p, y), ece(q, y)).save(args.out)
    print(f"ECE {ece(p, y):.4f} -> {ece(q, y):.4f}; wrote {args.out}")
    if args.json:
        res = {"run": str(args.run), "data": str(args.data), "split": args.split, "pairs": len(p)}
        res |= {"ece_uncalibrated": ece(p, y), "ece": ece(q, y), "png": str(args.out)}
        write_json(args.json, args.label, res)


if __name__ == "__main__":
    main()
