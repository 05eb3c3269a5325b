"""Which source phrases a model reads: per way the generator wrote the source ("upper left", "northwest", ...),
how often the source the words name is read right, how often the reader is sure (at the calibrated cut) and how
often those sure readings are right, top-1, and the `wrong_source` (coverage 0.9) and `ambiguous` (0.98) calls
against the tags, as `bench/sets.py` counts them; one more row for instructions that name no source.

The variant of an instruction is the generator's source phrase found first in its text (``BIN_PHRASES``, or
``OTHER_BIN_PHRASES`` for ``--phrasing other``), so this needs a bins data set written by `mtcm-viz dataset
synth`: measurement only, nothing here is used to train, calibrate or triage. ``--nearest`` also asks the text
encoder (MiniLM, mean-pooled over the phrase's tokens) which default phrase each ``--phrasing other`` source phrase
is closest to: whether the words alone could tell a model trained on the default phrasing which box is meant.

Usage: python -m bench source_frames RUN [RUN ...] --data DATA [DATA ...] [--cache-dir CACHE] [--nearest]
"""

from __future__ import annotations

import collections
from pathlib import Path

import numpy as np

from bench.harness import parser, printed

CATEGORIES = {"wrong_source": 0.9, "ambiguous": 0.98}  # the coverage each is measured at (bench/sets.py)


def variants(phrasing: str) -> dict[str, str]:
    """Each source phrase the generator writes for ``phrasing``, to the label of its variant (the top-left one)."""
    from mtcm_viz.data.grammar import BIN_PHRASES, OTHER_BIN_PHRASES

    table = OTHER_BIN_PHRASES if phrasing == "other" else BIN_PHRASES
    return {v: table["tl"][i] for vs in table.values() for i, v in enumerate(vs)}


def variant_of(text: str, label: dict[str, str]) -> str | None:
    """The variant of the source phrase written first in ``text`` (longest match at a position)."""
    text = text.lower()
    found = [(text.find(v), -len(v), v) for v in label if v in text]
    return label[min(found)[2]] if found else None


def source_frames(run: Path, data: Path, cache: Path | None) -> dict[str, collections.Counter]:
    from mtcm_viz.data.synth import read_manifest, regenerated
    from mtcm_viz.inference import prepare_inference
    from mtcm_viz.triage.samples import triage_samples

    params = read_manifest(data)
    if params is None or params["layout"] != "bins":
        raise SystemExit(f"{data}: this needs a bins data set written by `mtcm-viz dataset synth`")
    label = variants(params.get("phrasing", "default"))
    objects = {sc.image_file: sc.objects for sc in regenerated(data, "validation")}
    inf = prepare_inference(run, data, split="validation", cache_dir=cache)
    cal, sc, samples = inf.calibration, inf.score(), inf.ds.samples
    sure = cal.named_source_confidence if cal.named_source_confidence is not None else np.inf
    rows: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    keys = [
        (variant_of(s.instruction, label) or "?") if "source_phrase" in s.tags else "(no source named)" for s in samples
    ]
    for key, s, p, named in zip(keys, samples, sc.likelihood, sc.named_source or [None] * len(samples)):
        r = rows[key]
        r["n"] += 1
        if s.target is not None and "ambiguous" not in s.tags:
            r["one_fits"] += 1
            r["top1"] += int(np.argmax(p)) == s.target
            if named is not None and "source_phrase" in s.tags:
                right = int(np.argmax(named)) == objects[s.scene.scene_id][s.target].source
                r["read"] += 1
                r["read_right"] += right
                r["sure"] += float(np.max(named)) >= sure
                r["sure_right"] += float(np.max(named)) >= sure and right
    opts = inf.triage_options()  # look-alikes and landmarks: one reading, whatever the coverage
    for cat, cov in CATEGORIES.items():
        sets = inf.candidate_sets(sc, cov)
        tri = triage_samples(samples, sc, cal.threshold, sets=sets, **opts)
        for key, s, t in zip(keys, samples, tri):
            tagged, called = cat in s.tags, t.category == cat
            rows[key][f"{cat}_tag"] += tagged
            rows[key][f"{cat}_called"] += called
            rows[key][f"{cat}_right"] += tagged and called
    return rows


def nearest_phrases(encoder: str = "minilm") -> list[tuple[str, str, str, float, float]]:
    """Per ``--phrasing other`` source phrase ("the northwest box"): its box, the default phrase whose mean-pooled
    embedding is closest ("the upper left box" ...), that cosine, and the cosine to its own box's phrase."""
    import torch

    from mtcm_viz.data.grammar import BIN_PHRASES, OTHER_BIN_PHRASES
    from mtcm_viz.features.encoders import load_text_encoder

    tok, model = load_text_encoder(encoder)

    def embed(texts: list[str]) -> torch.Tensor:
        enc = tok(texts, padding=True, return_tensors="pt")
        with torch.no_grad():
            h = model(**enc).last_hidden_state
        m = enc["attention_mask"][..., None].float()
        return torch.nn.functional.normalize((h * m).sum(1) / m.sum(1), dim=-1)

    boxes = list(BIN_PHRASES)
    ref = embed([f"the {BIN_PHRASES[b][0]} box" for b in boxes])
    rows = []
    for b, phrases in OTHER_BIN_PHRASES.items():
        sims = embed([f"the {v} box" for v in phrases]) @ ref.T
        for v, row in zip(phrases, sims):
            k = int(row.argmax())
            rows.append((v, b, boxes[k], float(row[k]), float(row[boxes.index(b)])))
    return rows


@printed
def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("runs", type=Path, nargs="+")
    ap.add_argument("--data", type=Path, nargs="+", required=True)
    ap.add_argument("--nearest", action="store_true", help="which default phrase the encoder puts each other one near")
    args = ap.parse_args()
    pct = lambda a, b: f"{100 * a / b:.1f}" if b else "–"
    print(
        "| run | data | source phrase (its top-left form) | n | one fits: source read right % | read sure % (right %) "
        "| top-1 % | `wrong_source` tagged / called / P / R | `ambiguous` at 0.98 tagged / called / P / R |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for run in args.runs:
        for data in args.data:
            rows = source_frames(run, data, args.cache_dir)
            for key in sorted(rows, key=lambda k: (k.startswith("("), k)):
                r = rows[key]
                cells = [
                    f"{r[c + '_tag']} / {r[c + '_called']} / {pct(r[c + '_right'], r[c + '_called'])} / "
                    f"{pct(r[c + '_right'], r[c + '_tag'])}"
                    for c in CATEGORIES
                ]
                print(
                    f"| {run.name} | {data.name} | {key} | {r['n']} | {pct(r['read_right'], r['read'])} "
                    f"| {pct(r['sure'], r['read'])} ({pct(r['sure_right'], r['sure'])}) "
                    f"| {pct(r['top1'], r['one_fits'])} | {cells[0]} | {cells[1]} |"
                )
    if args.nearest:
        rows = nearest_phrases()
        right = sum(b == k for _, b, k, _, _ in rows)
        print(f"\nThe encoder's nearest default phrase: its own box for {right} of {len(rows)} other phrases")
        print("| other phrase | its box | nearest default phrase's box | cosine | cosine to its own box |")
        print("|---|---|---|---|---|")
        for v, b, k, c, own in rows:
            print(f"| the {v} box | {b} | {k} | {c:.2f} | {own:.2f} |")


if __name__ == "__main__":
    main()
