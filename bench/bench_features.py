"""Feature extraction throughput vs the raw encoder forward, and a training step's time split.

- image features/s (decode, crop, resize, normalise, CNN) / raw CNN forward on random tensors
  at the same batch size                                                     target >= 0.70
- text features/s (tokenise, transformer) / raw transformer forward on random token ids of the
  same shape                                                                 target >= 0.70
- training: time building batches / time in forward + backward + step (dominated by the model
  when well below 1)

Usage: python -m bench bench_features [--batch 64]
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import torch

from bench.harness import parser, write_json


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--batch", type=int, default=64)
    args = ap.parse_args()
    from mtcm_viz.data import load_split
    from mtcm_viz.data.synth import generate
    from mtcm_viz.features.cache import extract_images, extract_text
    from mtcm_viz.features.encoders import IMAGE_ENCODERS, EncoderSpec, load_text_encoder
    from mtcm_viz.training.trainer import TrainOptions, train

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        generate(tmp / "d", scenes=12, val_scenes=8, seed=0)
        ds = load_split(tmp / "d", "validation")
        n_crops = sum(sc.n_candidates + len(sc.sources) for sc in ds.scenes)
        enc = IMAGE_ENCODERS["efficientnet-lite0"]
        net = enc.build().eval()
        x = torch.randn(args.batch, 3, enc.size, enc.size)
        extract_images(ds, "efficientnet-lite0", batch_size=args.batch)  # warm up (build, caches)
        raw_img = ours_img = 0.0
        reps = max(1, n_crops // args.batch)
        for _ in range(3):  # alternate, best of 3 each: both see the same machine state
            with torch.inference_mode():
                t = time.perf_counter()
                for _ in range(reps):
                    net(x)
                raw_img = max(raw_img, reps * args.batch / (time.perf_counter() - t))
            t = time.perf_counter()
            extract_images(ds, "efficientnet-lite0", batch_size=args.batch)
            ours_img = max(ours_img, n_crops / (time.perf_counter() - t))
        texts = [s.instruction for s in ds.samples]
        tok, model = load_text_encoder("minilm")
        enc_t = tok(texts[: args.batch], padding=True, return_tensors="pt")
        ids = torch.randint(1000, 20000, enc_t["input_ids"].shape)
        mask = torch.ones_like(ids)
        with torch.inference_mode():
            model(input_ids=ids, attention_mask=mask)
            t = time.perf_counter()
            reps = max(1, len(texts) // args.batch)
            for _ in range(reps):
                model(input_ids=ids, attention_mask=mask)
            raw_txt = reps * args.batch / (time.perf_counter() - t)
        spec = EncoderSpec()
        extract_text(texts, spec, batch_size=args.batch)
        t = time.perf_counter()
        extract_text(texts, spec, batch_size=args.batch)
        ours_txt = len(texts) / (time.perf_counter() - t)  # sorted by length: shorter padding than raw
        res = train(
            tmp / "d",
            tmp / "run",
            TrainOptions(model="mtcm", preset="demo", train_overrides={"epochs": 3}, cache_dir=tmp / "cache"),
        )
    print(f"image crops: ours {ours_img:.1f}/s vs raw forward {raw_img:.1f}/s (batch {args.batch})")
    print(f"  ratio = {ours_img / raw_img:.2f}   (target >= 0.70)")
    print(f"text: ours {ours_txt:.1f}/s vs raw forward {raw_txt:.1f}/s (batch {args.batch}, same padded length)")
    print(f"  ratio = {ours_txt / raw_txt:.2f}   (target >= 0.70)")
    print(f"training step: batches {res.data_seconds:.2f} s vs model {res.model_seconds:.2f} s over {res.steps} steps")
    print(f"  ratio data / model = {res.data_seconds / res.model_seconds:.3f}   (model dominates when << 1)")
    if args.json:
        _store(args, ours_img / raw_img, ours_txt / raw_txt, res.data_seconds / res.model_seconds)


def _store(args, image: float, text: float, data_model: float) -> None:
    """The three ratios as a stored result (``--json``, ``--label``)."""
    rows = [
        ["image feature extraction / raw CNN forward, batch " + str(args.batch), image, "≥ 0.70"],
        [
            "text feature extraction / raw transformer forward, batch " + str(args.batch),
            text,
            "≥ 0.70",
        ],
        ["training: batch building / model time", data_model, "model-dominated"],
    ]
    write_json(args.json, args.label, {"table": {"columns": ["what", "measured", "target"], "rows": rows}})


if __name__ == "__main__":
    main()
