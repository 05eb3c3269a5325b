"""Facets from the words alone: what an instruction uses, for data without tags."""

from __future__ import annotations

import pytest

from mtcm_viz.words.facets import facet_names, facets


@pytest.mark.parametrize(
    "text, names, source, destination",
    [
        ("Pick up the green ring from the bottom-right box.", ("source", "colour"), "bottom-right box", ""),
        (
            "Put the big brown package to the bottom-right box.",
            ("destination", "colour", "size"),
            "",
            "bottom-right box",
        ),
        ("From the upper left box, take the red can", ("source", "colour"), "upper left box", ""),
        (
            "Move the tiny red cup in the topleft container to the right lower basket.",
            ("source", "destination", "colour", "size"),
            "topleft container",
            "right lower basket",
        ),
        ("Bring me the tin in the upper-left basket.", ("source",), "upper-left basket", ""),
        ("Give me the leftmost white bottle next to the pink box", ("relation", "ordinal", "colour"), "", ""),
        ("not the red one, the blue can in the lower left box", ("source", "negation", "colour"), "lower left box", ""),
        ("Fetch the can on the black desk.", ("source", "colour"), "black desk", ""),
        ("take the larger cup", ("ordinal",), "", ""),
        ("左上の箱から赤い缶を取って", ("source",), "左上の箱から", ""),
    ],
)
def test_facets(text, names, source, destination):
    f = facets(text)
    assert facet_names(f) == names and f["source"] == source and f["destination"] == destination
