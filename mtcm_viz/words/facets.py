"""Facets of an instruction from its words alone (English; a few Japanese cues), for any data set.

What an instruction uses, in the spirit of MTCM-AB's hand-made error taxonomy of PFN-PIC (relation
to a landmark, relation to the source, negation, source error): whether it names a source (and
which: a corner or side of the scene, or a named place), a destination, a relation to a landmark,
an ordinal or comparative, a negation, colour and size words. Nothing here knows how a data set
was made: plain word lists and patterns, measured against the synthetic benchmark's tags in
the README.
"""

from __future__ import annotations

import math
import re
from typing import Final

FACETS: Final = ("source", "destination", "relation", "ordinal", "negation", "colour", "size")

COLOUR_WORDS: Final = frozenset(
    "red green blue yellow orange purple violet pink brown black white gray grey beige cyan magenta "
    "gold golden silver navy teal turquoise maroon khaki olive lime".split()
)
SIZE_WORDS: Final = frozenset("big small large little tiny huge giant mini short long tall".split())
_VERT = r"(?:upper|top|lower|bottom)"
_HORZ = r"(?:left|right)"
_POSITION = rf"(?:{_VERT}[\s-]?{_HORZ}|{_HORZ}[\s-]?{_VERT}|{_VERT}|{_HORZ})"
_PLACE = (
    r"(?:box|bin|basket|container|tray|shelf|table|desk|counter|cabinet|drawer|crate|area|corner|side|sofa|couch|"
    r"bed|chair|floor|stool|bench|rack|cupboard|sink|stand|nightstand|dresser|windowsill|"
    r"section|compartment)"
)
# a place after a preposition: "from the upper left box", "on the dark desk", "into the top-right bin"
MENTION: Final = re.compile(
    rf"(?:(?<=\s)|^)(?P<prep>from|out of|off|in|on|inside|at|to|into|onto|towards?)\s+(?:the\s+)?"
    rf"(?P<what>{_POSITION}(?:\s+(?:one|{_PLACE}))?\b|(?:[a-z]+\s+){{0,2}}?{_PLACE}\b)"
)
_TO_WORDS: Final = ("to", "into", "onto", "toward", "towards")
_PUT_VERB: Final = re.compile(r"\b(?:put|place|drop|move|throw|leave|set|store|carry)\b[^,.;]*$")
_LANDMARK: Final = re.compile(r"\b(?:next|close|near|adjacent)\s+$")
RELATION: Final = re.compile(
    r"\b(?:next to|beside|besides|near|nearby|close to|by the|adjacent to|left of|right of|behind|"
    r"in front of|between|under|underneath|below|above|on top of|beneath|alongside)\b"
)
ORDINAL: Final = re.compile(
    r"\b(?:\w+most|furthest|farthest|nearest|closest|first|second|third|last|middle|"
    r"larger|smaller|bigger|biggest|largest|smallest|taller|shorter|longer|tallest|shortest|longest)\b"
)
NEGATION: Final = re.compile(r"\b(?:not|no|never|except|other than|without|instead of|but not|isn't|don't)\b|n't\b")
JA_SOURCE: Final = re.compile(r"(?:左上|右上|左下|右下|上|下|左|右)の(?:箱|ボックス|棚|かご)(?:から|の|にある)")
JA_DESTINATION: Final = re.compile(r"(?:箱|ボックス|棚|かご)(?:に|へ)")
JA_RELATION: Final = re.compile(r"(?:隣|横|近く|そば)")
JA_NEGATION: Final = re.compile(r"(?:ではない|じゃない|以外)")


def facets(text: str) -> dict[str, str | bool]:
    """The instruction's facets: ``source`` / ``destination`` (the words naming the place, or "" when
    none), and True / False for relation, ordinal, negation, colour, size."""
    t = " ".join(text.lower().split())
    source = destination = ""
    found = [m for m in MENTION.finditer(t) if not _LANDMARK.search(t[: m.start()])]
    for k, m in enumerate(found):
        prep, what = m.group("prep"), m.group("what")
        later_to = any(x.group("prep") in _TO_WORDS for x in found[k + 1 :])
        goes = prep in _TO_WORDS or (
            prep in ("in", "on", "inside") and _PUT_VERB.search(t[: m.start()]) is not None and not later_to
        )
        if goes:
            destination = destination or what
        else:
            source = source or what
    source = source or (m.group(0) if (m := JA_SOURCE.search(text)) else "")
    destination = destination or (m.group(0) if (m := JA_DESTINATION.search(text)) else "")
    tokens = set(re.findall(r"[a-z]+", t))
    ordinal = bool(ORDINAL.search(re.sub(r"\b(?:upper|lower|top|bottom)most\b", "", t)))
    return {
        "source": source,
        "destination": destination,
        "relation": bool(RELATION.search(t) or JA_RELATION.search(text)),
        "ordinal": ordinal,
        "negation": bool(NEGATION.search(t) or JA_NEGATION.search(text)),
        "colour": bool(tokens & COLOUR_WORDS),
        "size": bool(tokens & SIZE_WORDS),
    }


def facet_names(f: dict[str, str | bool]) -> tuple[str, ...]:
    """The facets that hold, in FACETS order (``source`` / ``destination`` when a position is named)."""
    return tuple(k for k in FACETS if f[k])


TELLING: Final = ("size", "ordinal", "relation", "negation")  # facets written to single out one of look-alikes


SIZE_RATIO: Final = 1.3  # a size word tells two boxes apart when one's area is at least this many times the other's
SIDE_BY_SIDE: Final = 0.5  # an ordinal tells two boxes apart when their centres lie at least this share of their mean
# extent apart on its axis (nearer: side by side, neither is "the leftmost")
_LEFT_RIGHT: Final = re.compile(r"\b(?:left|right)[\s-]?most\b")
_SIZE_ORDINAL: Final = re.compile(
    r"\b(?:larger|smaller|bigger|biggest|largest|smallest|taller|shorter|longer|tallest|shortest|longest)\b"
)
Box = tuple[float, float, float, float] | list[float]  # x, y, width, height


def telling_facet(
    text: str,
    source_a: int,
    source_b: int,
    box_a: Box | None = None,
    box_b: Box | None = None,
    *,
    relation_tells: bool = True,
) -> str | None:
    """What in the words can tell two candidates apart, in sources ``source_a`` and ``source_b``: a size word, an
    ordinal or comparative, a relation to a landmark (unless ``relation_tells`` is False: both are next to what
    the landmark phrase names, ``both_next_to``), a negation, or a named source where the two lie in different
    sources; None when the words use none of these (then what they say, a kind and a colour, can fit both
    alike: the words fit several). With the candidates' boxes, a size word counts only where their sizes differ
    and an ordinal only where they lie apart on its axis (``geometry_tells``)."""
    f = facets(text)
    t = " ".join(text.lower().split())
    has_boxes = box_a is not None and box_b is not None
    tells = lambda k: (not has_boxes or geometry_tells(k, t, box_a, box_b)) and (k != "relation" or relation_tells)
    told = next((k for k in TELLING if f[k] and tells(k)), None)
    if told is None and f["source"] and source_a != source_b:
        told = "source"
    return told


# the words after a relation that end its landmark phrase: a clause, a place, a destination, a conjunction
_LANDMARK_END: Final = (
    r"(?:that|which|who|where|located|sitting|lying|placed|standing|kept|in|on|from|out|at|inside|off|to|into|"
    r"onto|and|then|so|please)"
)
_LANDMARK_PHRASE: Final = re.compile(rf"\s+((?:[a-z'-]+\s+){{0,5}}?[a-z'-]+?)(?=\s+{_LANDMARK_END}\b|\s*[,.;!?]|\s*$)")


def landmark_phrase(text: str) -> str | None:
    """The words that name a relation's landmark ("the blue box" in "the red cup next to the blue box in the
    left bin"), for the model to find it as it finds a target; None without a relation (or in Japanese)."""
    t = " ".join(text.lower().split())
    m = RELATION.search(t)
    phrase = _LANDMARK_PHRASE.match(t, m.end()) if m else None
    if phrase is None:
        return None
    words = phrase.group(1).removeprefix("the ")
    return f"the {words}" if words != "the" else None  # the group holds a word at least


NEXT_TO_REACH: Final = 1.5  # a candidate is next to a landmark no farther than this many times its nearest neighbour


def _centre(b: Box) -> tuple[float, float]:
    return b[0] + b[2] / 2, b[1] + b[3] / 2


def landmark_ratio(k: int, landmarks: list[int], boxes: list[Box]) -> float:
    """How far the nearest of ``landmarks`` lies from candidate ``k``, in units of its nearest neighbour among all
    the candidates ``boxes`` (centre to centre): 1 where a landmark is that neighbour; inf without one."""
    ratios = neighbour_ratios(k, boxes)
    near = [ratios[j] for j in landmarks if j != k]
    return min(near) if near else math.inf


def neighbour_ratios(k: int, boxes: list[Box]) -> dict[int, float]:
    """Every other candidate of ``boxes`` -> how far it lies from candidate ``k``, in units of ``k``'s nearest
    neighbour (centre to centre): 1 for that neighbour; {} for a scene of one candidate."""
    c = _centre(boxes[k])
    dist = {j: math.dist(c, _centre(b)) for j, b in enumerate(boxes) if j != k}
    nearest = max(min(dist.values()), 1e-9) if dist else 1.0
    return {j: d / nearest for j, d in dist.items()}


def next_to(k: int, landmarks: list[int], boxes: list[Box], reach: float = NEXT_TO_REACH) -> bool:
    """Whether candidate ``k`` is next to one of ``landmarks``: the nearest is no farther from it than ``reach``
    times its nearest neighbour among all the candidates ``boxes`` (``landmark_ratio``)."""
    return _within(landmark_ratio(k, landmarks, boxes), reach)


def _within(ratio: float, reach: float) -> bool:
    return ratio <= reach * (1 + 1e-9)


def _graded(ratio: float, reach: float) -> float:
    """How near at ``ratio`` times the nearest neighbour: 1 at (or within) it, falling linearly to 0 at ``reach``."""
    return min(1.0, max(0.0, (reach - ratio) / (reach - 1)))


def landmark_nearness(landmarks: list[int], boxes: list[Box], reach: float = NEXT_TO_REACH) -> list[tuple[bool, float]]:
    """Per candidate of a scene (``boxes``) that is not one of a relation's ``landmarks``: (whether it is next to
    one, ``next_to``: where the words "the cup next to the box" point; how near, graded: 1 where one is its
    nearest neighbour, falling linearly to 0 at ``reach`` times that neighbour, so two candidates about equally
    near keep about equal nearness); (False, 0) for the landmarks themselves."""
    out = []
    for k in range(len(boxes)):
        r = math.inf if k in landmarks else landmark_ratio(k, landmarks, boxes)
        out.append((_within(r, reach), _graded(r, reach)))
    return out


def share_nearness(shares: list[float], boxes: list[Box], reach: float = NEXT_TO_REACH) -> list[tuple[float, float]]:
    """Per candidate of a scene (``boxes``), ``landmark_nearness``'s two readings with every other candidate as the
    landmark, each weighed by its share of the landmark phrase's likelihood among those others (``shares``, one per
    candidate): (the share that lies next to it, the shares times how near each is). A candidate the phrase also
    fits stays a candidate ("the white flask" read alone finds the pink flask the instruction asks for, too), and
    a landmark the model barely finds counts little; (0, 0) where the others hold no likelihood."""
    out = []
    for k in range(len(boxes)):
        others = [j for j in range(len(boxes)) if j != k and shares[j] > 0]
        total = sum(shares[j] for j in others)
        if total <= 0:
            out.append((0.0, 0.0))
            continue
        ratio = neighbour_ratios(k, boxes)  # the distances from k once, not once per landmark
        near = sum(shares[j] for j in others if _within(ratio[j], reach)) / total
        graded = sum(shares[j] * _graded(ratio[j], reach) for j in others) / total
        out.append((near, graded))
    return out


def both_next_to(a: int, b: int, landmarks: list[int] | None, boxes: list[Box] | None) -> bool:
    """Whether candidates ``a`` and ``b`` are both next to what a relation's landmark phrase names (``landmarks``:
    the candidates the model finds for it; each of the two may be the other's, as in "the box next to the box"):
    then "the cup next to the box" fits both, and the relation does not tell them apart. False without landmarks
    or boxes (the words alone: it tells)."""
    marks = landmarks or []
    return bool(marks) and boxes is not None and next_to(a, marks, boxes) and next_to(b, marks, boxes)


def pair_told_by(
    text: str, sources: list[int], boxes: list[Box] | None, a: int, b: int, landmarks: list[int] | None = None
) -> str | None:
    """``telling_facet`` for candidates ``a`` and ``b`` of a scene (``sources`` and ``boxes`` per candidate; boxes
    None: the words alone): a relation tells unless both are next to its ``landmarks`` (``both_next_to``)."""
    box_a, box_b = (boxes[a], boxes[b]) if boxes is not None else (None, None)
    ties = both_next_to(a, b, landmarks, boxes)  # "next to the box" fits both
    return telling_facet(text, int(sources[a]), int(sources[b]), box_a, box_b, relation_tells=not ties)


def untold_lookalike(
    text: str,
    sources: list[int],
    boxes: list[Box] | None,
    top: int,
    lookalikes: list[int],
    landmarks: list[int] | None = None,
) -> bool:
    """Whether the words leave candidate ``top`` and one of its ``lookalikes`` untold apart (``pair_told_by`` finds
    nothing): the group of instructions whose candidate sets are calibrated apart (``conformal.GROUPS``)."""
    return any(pair_told_by(text, sources, boxes, top, j, landmarks) is None for j in lookalikes)


def geometry_tells(facet: str, text: str, a: Box, b: Box) -> bool:
    """Whether ``facet`` of the (lower-case) words can tell boxes ``a`` and ``b`` apart: "the big cup" cannot when
    both cups have one size, "the leftmost cup" cannot when the two stand one above the other. Relations and
    negations always can (where the landmark is, the words alone do not say)."""
    if facet == "size" or (facet == "ordinal" and _SIZE_ORDINAL.search(text) and not _LEFT_RIGHT.search(text)):
        small, big = sorted((max(a[2] * a[3], 1e-6), max(b[2] * b[3], 1e-6)))
        return big / small >= SIZE_RATIO
    if facet == "ordinal":
        apart = [abs(a[i] + a[i + 2] / 2 - b[i] - b[i + 2] / 2) / max((a[i + 2] + b[i + 2]) / 2, 1e-6) for i in (0, 1)]
        return (apart[0] if _LEFT_RIGHT.search(text) else max(apart)) >= SIDE_BY_SIDE
    return True
