"""The synthetic benchmark's world: object attributes, matching, and the instruction grammar."""

from __future__ import annotations

import random
from dataclasses import dataclass, field, replace
from typing import Final

CATEGORIES: Final[dict[str, tuple[str, ...]]] = {  # category -> words that name it
    "bottle": ("bottle", "bottle", "flask"),
    "can": ("can", "can", "tin"),
    "cup": ("cup", "mug"),
    "ball": ("ball", "ball"),
    "box": ("box", "carton", "package"),
    "sandal": ("sandal", "slipper"),
    "toy": ("toy", "doll", "figure"),
    "book": ("book", "notebook"),
}
COLOURS: Final[dict[str, tuple[int, int, int]]] = {
    "red": (208, 40, 40),
    "green": (40, 160, 60),
    "blue": (40, 80, 200),
    "yellow": (235, 205, 40),
    "white": (245, 245, 240),
    "black": (30, 30, 30),
    "orange": (240, 130, 30),
    "purple": (130, 60, 170),
    "brown": (120, 75, 40),
    "pink": (240, 150, 190),
    "gray": (130, 130, 130),
}
COLOUR_WORDS: Final[dict[str, tuple[str, ...]]] = {c: (c,) for c in COLOURS} | {"gray": ("gray", "grey")}
SIZES: Final[dict[str, tuple[str, ...]]] = {"small": ("small", "little", "tiny"), "large": ("large", "big")}
PATTERNS: Final[dict[str, tuple[str, ...]]] = {"plain": (), "striped": ("striped",), "dotted": ("dotted",)}
MISSPELLINGS: Final[dict[str, str]] = {
    "yellow": "yelow",
    "bottle": "botle",
    "purple": "purpel",
    "orange": "ornage",
    "white": "whte",
    "sandal": "sandle",
    "green": "gren",
    "black": "blak",
    "little": "litle",
    "striped": "stripped",
    "package": "pakage",
    "brown": "brwon",
    "notebook": "notebok",
    "carton": "cartoon",
    "slipper": "sliper",
    "gray": "greyis",
    "large": "lage",
}
VERBS: Final = ("bring me", "take", "grab", "pick up", "fetch", "give me", "get", "hand me")
MOVE_VERBS: Final = ("move", "put", "carry", "transfer")
CONTAINER_WORDS: Final = ("box", "bin", "container", "basket", "box", "box")
BIN_PHRASES: Final[dict[str, tuple[str, ...]]] = {
    "tl": ("upper left", "top left", "top-left", "topleft", "upper-left", "left upper"),
    "tr": ("upper right", "top right", "top-right", "topright", "upper-right", "right upper"),
    "bl": ("lower left", "bottom left", "bottom-left", "bottomleft", "lower-left", "left lower"),
    "br": ("lower right", "bottom right", "bottom-right", "bottomright", "lower-right", "right lower"),
}
FURNITURE: Final[dict[str, tuple[tuple[int, int, int], tuple[str, ...]]]] = {
    "white shelf": ((236, 236, 228), ("white shelf", "small white shelf", "white rack")),
    "wooden table": ((160, 110, 60), ("wooden table", "wood table", "brown table")),
    "gray sofa": ((110, 112, 120), ("gray sofa", "grey couch", "sofa")),
    "orange bed": ((235, 150, 70), ("bed with orange sheets", "orange bed", "bed")),
    "black desk": ((55, 55, 60), ("black desk", "dark desk", "desk")),
}


# Another phrasing of the same meanings (``dataset synth --phrasing other``): source phrases, verbs and
# relation words that the default grammar never writes, to check a model or a triage rule on phrasing it was
# not designed on ("the red can that is in the top-left corner crate", "could you get me ...").
OTHER_BIN_PHRASES: Final[dict[str, tuple[str, ...]]] = {
    "tl": ("top-left corner", "left-hand top", "northwest", "back left", "upper lefthand"),
    "tr": ("top-right corner", "right-hand top", "northeast", "back right", "upper righthand"),
    "bl": ("bottom-left corner", "left-hand bottom", "southwest", "front left", "lower lefthand"),
    "br": ("bottom-right corner", "right-hand bottom", "southeast", "front right", "lower righthand"),
}
OTHER_CONTAINERS: Final = ("crate", "tray", "tub", "bucket", "compartment")
OTHER_SOURCE_FRAMES: Final = (
    "that is in the {}",
    "sitting in the {}",
    "out of the {}",
    "which is in the {}",
    "located in the {}",
)
OTHER_VERBS: Final = ("could you get me", "please pass me", "i need", "go and get", "bring over")
OTHER_NEAR: Final = ("right next to", "close to", "by")
PHRASINGS: Final = ("default", "other")


@dataclass(frozen=True)
class Obj:
    """A rendered object: its attributes, its source index and its box."""

    category: str
    colour: str
    size: str
    pattern: str
    source: int
    box: tuple[float, float, float, float]  # x, y, w, h

    @property
    def center(self) -> tuple[float, float]:
        x, y, w, h = self.box
        return (x + w / 2, y + h / 2)


@dataclass(frozen=True)
class Desc:
    """What an instruction says about its target (None = not said)."""

    category: str | None = None
    colour: str | None = None
    size: str | None = None
    pattern: str | None = None
    source: int | None = None
    near: Desc | None = None  # "next to the red can": the object's nearest neighbour fits this
    ordinal: str | None = None  # "leftmost" / "rightmost" among the objects that fit the rest


@dataclass
class InstructionSpec:
    """One generated instruction with what it means (kept for tests, not written to disk)."""

    text: str
    target: int | None
    desc: Desc
    tags: list[str] = field(default_factory=list)
    destination: str | None = None


PHRASE_TAGS: Final = ("colour", "size", "pattern", "source_phrase", "relation", "ordinal", "destination")


def phrase_tags(desc: Desc, destination: str | None) -> list[str]:
    """What an instruction's words use to pick its target: the phrase types of PHRASE_TAGS."""
    used = {
        "colour": desc.colour is not None,
        "size": desc.size is not None,
        "pattern": desc.pattern not in (None, "plain"),
        "source_phrase": desc.source is not None,
        "relation": desc.near is not None,
        "ordinal": desc.ordinal is not None,
        "destination": destination is not None,
    }
    return [t for t in PHRASE_TAGS if used[t]]


# How a viewer reads ordinals and relations (``matches(..., ties=True)``, what the ``ambiguous`` tag counts): two
# objects whose centres are closer in x than this share of their mean width (their extents overlap by more
# than half) are both "the leftmost"; an object is "next to" a landmark no farther than this many times its
# nearest neighbour. Chosen from the geometry, before any model was measured against the tag.
ORDINAL_TIE: Final = 0.5
NEAR_TIE: Final = 1.25


def _squared_distance(a: Obj, b: Obj) -> float:
    return (a.center[0] - b.center[0]) ** 2 + (a.center[1] - b.center[1]) ** 2


def _distance(a: Obj, b: Obj) -> float:
    return _squared_distance(a, b) ** 0.5


def nearest_neighbour(objs: list[Obj], i: int) -> int:
    """Index of the object whose centre is closest to object ``i``'s."""
    return min((_squared_distance(o, objs[i]), j) for j, o in enumerate(objs) if j != i)[1]


def _next_to(objs: list[Obj], i: int, landmarks: list[int], near_tie: float | None) -> bool:
    """Whether object ``i`` is next to one of ``landmarks``: its nearest neighbour is one (with ``near_tie``:
    one is no farther than that many times its nearest neighbour)."""
    nb = nearest_neighbour(objs, i)
    if near_tie is None:
        return nb in landmarks
    near = [_distance(objs[i], objs[j]) for j in landmarks if j != i]
    return bool(near) and min(near) <= near_tie * _distance(objs[i], objs[nb])


def matches(
    desc: Desc, objs: list[Obj], *, ties: bool = False, ordinal_tie: float = ORDINAL_TIE, near_tie: float = NEAR_TIE
) -> list[int]:
    """Indices of the objects that fit a description, by its words: exactly (the instruction generator writes an
    ordinal or a relation when that picks its target alone), or with ``ties`` as a viewer reads them, where
    near-equal positions fit too (``ordinal_tie``, ``near_tie``: ORDINAL_TIE, NEAR_TIE; always a superset)."""
    out = []
    for i, o in enumerate(objs):
        if desc.category is not None and o.category != desc.category:
            continue
        if desc.colour is not None and o.colour != desc.colour:
            continue
        if desc.size is not None and o.size != desc.size:
            continue
        if desc.pattern is not None and o.pattern != desc.pattern:
            continue
        if desc.source is not None and o.source != desc.source:
            continue
        if desc.near is not None and len(objs) > 1:
            landmarks = matches(desc.near, objs, ties=ties, ordinal_tie=ordinal_tie, near_tie=near_tie)
            if not _next_to(objs, i, landmarks, near_tie if ties else None):
                continue
        out.append(i)
    if desc.ordinal and out:
        x = lambda i: objs[i].center[0]
        end = min(out, key=x) if desc.ordinal == "leftmost" else max(out, key=x)
        tie = lambda i: ties and abs(x(i) - x(end)) < ordinal_tie * (objs[i].box[2] + objs[end].box[2]) / 2
        out = [i for i in out if i == end or tie(i)]
    return out


def describe(rng: random.Random, objs: list[Obj], t: int, *, with_source: bool | None = None) -> Desc:
    """A description of object t that fits it alone when the scene allows (else several)."""
    o = objs[t]
    desc = Desc(category=o.category)
    order = ["colour", "size", "pattern", "source"]
    rng.shuffle(order)
    if with_source is False:
        order.remove("source")
    for attr in order:
        if matches(desc, objs) == [t]:
            break
        if attr == "pattern" and o.pattern == "plain":
            continue
        desc = replace(desc, **{attr: getattr(o, attr)})
    if with_source and desc.source is None:
        desc = replace(desc, source=o.source)
    if matches(desc, objs) != [t] and len(objs) > 1:
        nb = nearest_neighbour(objs, t)
        near = Desc(category=objs[nb].category, colour=objs[nb].colour)
        if matches(replace(desc, near=near), objs) == [t]:
            desc = replace(desc, near=near)
        else:
            for ordinal in ("leftmost", "rightmost"):
                if matches(replace(desc, ordinal=ordinal), objs) == [t]:
                    desc = replace(desc, ordinal=ordinal)
                    break
    if desc.colour is None and rng.random() < 0.5:  # people usually say the colour
        desc = replace(desc, colour=o.colour)
    return desc


class Realiser:
    """Turns descriptions into sentences; source phrases depend on the layout."""

    def __init__(self, rng: random.Random, source_names: list[str], layout: str, phrasing: str = "default") -> None:
        self.rng = rng
        self.source_names = source_names
        self.layout = layout
        self.other = phrasing == "other"

    def source_phrase(self, k: int) -> str:
        r = self.rng
        name = self.source_names[k]
        if self.layout == "bins" and self.other:
            return f"{r.choice(OTHER_BIN_PHRASES[name])} {r.choice(OTHER_CONTAINERS)}"
        if self.layout == "bins":
            return f"{r.choice(BIN_PHRASES[name])} {r.choice(CONTAINER_WORDS)}"
        return r.choice(FURNITURE[name][1])

    def noun_phrase(self, d: Desc) -> str:
        r = self.rng
        words = []
        if d.size:
            words.append(r.choice(SIZES[d.size]))
        if d.colour:
            words.append(r.choice(COLOUR_WORDS[d.colour]))
        if d.pattern and d.pattern != "plain" and r.random() < 0.6:
            words.append(PATTERNS[d.pattern][0])
            suffix = ""
        elif d.pattern and d.pattern != "plain":
            suffix = " with stripes" if d.pattern == "striped" else " with dots"
        else:
            suffix = ""
        if d.category:
            words.append(r.choice(CATEGORIES[d.category]))
        else:
            words.append(r.choice(("object", "thing", "item")))
        if d.ordinal:
            words.insert(0, d.ordinal)
        return " ".join(words) + suffix

    def sentence(self, d: Desc, destination: str | None) -> str:
        r = self.rng
        np_ = self.noun_phrase(d)
        if d.near is not None:
            near = OTHER_NEAR if self.other else ("next to", "beside", "near")
            np_ += f" {r.choice(near)} the {self.noun_phrase(d.near)}"
        src = ""
        if d.source is not None and self.other:
            src = " " + r.choice(OTHER_SOURCE_FRAMES).format(self.source_phrase(d.source))
        elif d.source is not None:
            prep = r.choice(("from", "in", "on") if self.layout == "bins" else ("from", "on"))
            src = f" {prep} the {self.source_phrase(d.source)}"
        dest = ""
        if destination is not None:
            dest_phrase = f"{r.choice(BIN_PHRASES[destination])} {r.choice(CONTAINER_WORDS)}"
            if r.random() < 0.5:
                verb = r.choice(MOVE_VERBS)
                text = f"{verb} the {np_}{src} to the {dest_phrase}"
                return _finish(r, text)
            dest = f" and put it in the {dest_phrase}"
        verb = r.choice(OTHER_VERBS if self.other else VERBS)
        if src and r.random() < 0.25 and not self.other:  # "From the upper left box, take the red can"
            text = f"{src.strip()}, {verb} the {np_}{dest}"
        else:
            text = f"{verb} the {np_}{src}{dest}"
        return _finish(r, text)


def _finish(r: random.Random, text: str) -> str:
    text = text[0].upper() + text[1:] if r.random() < 0.8 else text
    return text + ("." if r.random() < 0.7 else "")


def misspell(rng: random.Random, text: str) -> str | None:
    """Misspell one or two known words ("yelow botle"); None when no word can be."""
    words = text.split(" ")
    spots = [i for i, w in enumerate(words) if w.lower().strip(".,") in MISSPELLINGS]
    if not spots:
        return None
    for i in rng.sample(spots, k=min(len(spots), rng.choice((1, 1, 2)))):
        w = words[i]
        core = w.lower().strip(".,")
        bad = MISSPELLINGS[core]
        if w[:1].isupper():
            bad = bad[0].upper() + bad[1:]
        words[i] = w.replace(w.strip(".,"), bad)
    return " ".join(words)
