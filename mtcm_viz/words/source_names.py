"""The source an instruction names, read from the words and the scene's own source names (WRS-VS style).

Where the scenes declare their sources by name ("white shelf", "wooden table"), which index a name has
changes from scene to scene, so a head that maps words to a source index cannot learn it. This reader
matches the words against the names of *this* scene's sources instead: a name word counts when the
instruction has it, spelled alike (one edit apart, "grey" / "gray", "brwon" / "brown") or as a prefix of
at least four letters ("wood" / "wooden"); the name's last word (its noun: "table") counts three times as much as another ("wooden"), so that
the object's own colour ("the white cup on the bed", beside a white shelf) does not outweigh it. The
scores become a distribution (softmax with ``SHARPNESS``); an instruction that matches no name reads
uniform. How far to trust it is calibrated like the head's readings (``named_source_reliability``).
"""

from __future__ import annotations

import re
from functools import cache
from typing import Final

import numpy as np

WORD: Final = re.compile(r"[a-z]+")
NOUN_WEIGHT: Final = 3.0  # the name's last word (its noun) counts this much, the others 1
SHARPNESS: Final = 2.0  # softmax temperature of the name scores
MIN_FUZZY: Final = 4  # words shorter than this must match exactly


def _one_edit(a: str, b: str) -> bool:
    """Whether ``a`` and ``b`` are at most one substitution, insertion, deletion or swap apart."""
    if abs(len(a) - len(b)) > 1:
        return False
    if len(a) == len(b):
        diff = [i for i in range(len(a)) if a[i] != b[i]]
        return len(diff) <= 1 or (
            len(diff) == 2 and diff[1] == diff[0] + 1 and a[diff[0]] == b[diff[1]] and a[diff[1]] == b[diff[0]]
        )
    short, long_ = (a, b) if len(a) < len(b) else (b, a)
    i = next((k for k in range(len(short)) if short[k] != long_[k]), len(short))
    return short[i:] == long_[i + 1 :]


@cache  # a data set's vocabulary is small: each (word, name word) pair is decided once
def alike(word: str, name_word: str) -> bool:
    """A word of the instruction that says a word of a source's name."""
    if word == name_word:
        return True
    if min(len(word), len(name_word)) < MIN_FUZZY:
        return False
    return word.startswith(name_word) or name_word.startswith(word) or _one_edit(word, name_word)


def name_scores(text: str, names: list[str]) -> np.ndarray:
    """How much of each source name the instruction says (see the module docstring), (S,)."""
    words = set(WORD.findall(text.lower()))
    out = np.zeros(len(names))
    for k, name in enumerate(names):
        parts = WORD.findall(name.lower())
        for j, part in enumerate(parts):
            if any(alike(w, part) for w in words):
                out[k] += NOUN_WEIGHT if j == len(parts) - 1 else 1.0
    return out


def read_source_names(text: str, names: list[str], n_sources: int | None = None) -> np.ndarray:
    """The source the words name, as probabilities over ``names`` (zero-padded to ``n_sources``)."""
    z = SHARPNESS * name_scores(text, names)
    p = np.exp(z - z.max()) if len(z) else z
    p = p / p.sum() if len(p) else p
    if n_sources is not None and n_sources > len(p):
        p = np.concatenate([p, np.zeros(n_sources - len(p))])
    return p.astype(np.float32)
