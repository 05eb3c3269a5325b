"""Unseen words are compared in the form an uncased encoder reads them."""

from __future__ import annotations


def test_case_punctuation_and_accents_do_not_make_a_word_unseen():
    from mtcm_viz.words.wording import known_words, unseen_words, words

    known = frozenset(known_words(["Bring the red cafe cup from the top-left box"]))
    assert unseen_words("BRING the Red Café cup, from the TOP-LEFT box!", known) == ()
    assert unseen_words("bring the naïve ﬁsh", known) == ("naive", "fish")  # the encoder's form: accents, ligatures
    assert words("Crème brûlée.") == ["creme", "brulee"]
    assert unseen_words("fetch the northwest crate", known) == ("fetch", "northwest", "crate")
