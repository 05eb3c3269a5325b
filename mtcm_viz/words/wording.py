"""Words an instruction uses that no training instruction does: where a model reads words it never learnt from.

A checkpoint stores the words of the instructions it trained on (``info.training_words``: lower-case words of
the training samples, the calibration split's left out) and the share of calibration instructions that use
a word outside them (``info.calibration_unseen_share``: what held-out data in the training phrasing looks
like). ``predict`` marks every instruction's unseen words in the instruction panel and the samples table, and
``triage`` counts them per category. A reviewer sees which calls rest on words the model never read: a source
named as "the northwest crate" by a model trained on "upper left box", a typo, a word of another domain.

Words are compared in the form an uncased sub-word encoder reads them (BERT's and MiniLM's basic tokenizer):
Unicode-normalised (NFKC), lower case, accents stripped, then ``word_tokens`` (letter and digit runs, so
punctuation goes and "top-left" is "top" and "left"). "Café", "CAFE" and "cafe," are one word. English only:
other languages' words are not split by spaces, and nothing is stored for them.
"""

from __future__ import annotations

import unicodedata
from collections import Counter
from typing import Iterable, Sequence

from mtcm_viz.features.encoders import word_tokens

LANGS = ("en",)  # where a word is what ``word_tokens`` splits out
MOST_COMMON = 10  # how many unseen words triage lists


def words(text: str) -> list[str]:
    """``text``'s words as an uncased encoder reads them: NFKC, lower case, accents stripped, letter runs."""
    decomposed = unicodedata.normalize("NFD", unicodedata.normalize("NFKC", text).lower())
    return word_tokens("".join(c for c in decomposed if unicodedata.category(c) != "Mn"))


def known_words(texts: Iterable[str]) -> list[str]:
    """The words of ``texts``, sorted, once each (what a checkpoint stores)."""
    return sorted({w for t in texts for w in words(t)})


def unseen_words(text: str, known: frozenset[str]) -> tuple[str, ...]:
    """The words of ``text`` outside ``known`` (both in ``words``' form), in the order they first appear, once
    each."""
    return tuple(dict.fromkeys(w for w in words(text) if w not in known))


def unseen_share(texts: Sequence[str], known: frozenset[str]) -> float | None:
    """The share of ``texts`` with at least one word outside ``known`` (None for no texts)."""
    if not texts:
        return None
    return sum(bool(unseen_words(t, known)) for t in texts) / len(texts)


def training_vocabulary(train_texts: Iterable[str], calibration_texts: Sequence[str]) -> dict[str, object]:
    """What a checkpoint stores in ``info``: the training instructions' words, and the share of calibration
    instructions that use another word (None without a calibration split)."""
    words = known_words(train_texts)
    return {
        "training_words": words,
        "calibration_unseen_share": unseen_share(calibration_texts, frozenset(words)),
    }


def unseen_summary(rows: Sequence[tuple[str, Sequence[str]]], calibration_share: float | None) -> dict[str, object]:
    """Over ``(category, unseen words)`` rows: how many samples use an unseen word, per category, and the words
    seen most often (each counted once per sample)."""
    with_unseen = [(c, ws) for c, ws in rows if ws]
    counts = Counter(w for _, ws in with_unseen for w in ws)
    return {
        "samples": len(with_unseen),
        "share": len(with_unseen) / len(rows) if rows else None,
        "calibration_share": calibration_share,
        "by_category": dict(Counter(c for c, _ in with_unseen)),
        "most_common": [[w, n] for w, n in counts.most_common(MOST_COMMON)],
    }
