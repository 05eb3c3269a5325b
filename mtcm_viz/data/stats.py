"""Per-split statistics of a data set."""

from __future__ import annotations

from collections import Counter

from mtcm_viz.data.schema import Dataset


def split_stats(ds: Dataset) -> dict:
    """Images, candidates, instructions, words per instruction, candidates per image, tags."""
    n_cand = sum(s.n_candidates for s in ds.scenes)
    words = [len(s.instruction.split()) for s in ds.samples]
    tags = Counter(t for s in ds.samples for t in s.tags)
    return {
        "split": ds.split,
        "images": len(ds.scenes),
        "candidates": n_cand,
        "instructions": len(ds.samples),
        "absent_target": sum(1 for s in ds.samples if s.target is None),
        "mean_words_per_instruction": round(sum(words) / max(len(words), 1), 2),
        "candidates_per_image": round(n_cand / max(len(ds.scenes), 1), 2),
        "sources_per_image": round(sum(len(s.sources) for s in ds.scenes) / max(len(ds.scenes), 1), 2),
        "tags": dict(sorted(tags.items())),
        "skipped_lines": len(ds.skipped),
    }
