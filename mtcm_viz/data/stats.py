"""Per-split statistics of a data set."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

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
        "truncated_instructions": ds.truncated,  # longer than MAX_INSTRUCTION_CHARS, cut at load time
    }


def dataset_stats(
    data: Path, *, splits: list[str] | None = None, lang: str = "en", skip_invalid: bool = False
) -> tuple[list[dict], list[Dataset]]:
    """``split_stats`` of each split (all present by default), with the loaded splits (for their skipped lines)."""
    from mtcm_viz.data.pfnpic import available_splits, load_split
    from mtcm_viz.errors import UserError

    chosen = splits or available_splits(data, lang)
    if not chosen:
        raise UserError(f"{data}: no {lang}.*.jsonl files")
    loaded = [load_split(data, s, lang=lang, skip_invalid=skip_invalid) for s in chosen]
    return [split_stats(ds) for ds in loaded], loaded
