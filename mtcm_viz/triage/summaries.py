"""What a report sums up from a recording's samples: the candidate sets, the asking rates, the data checks, the
unseen words, the suspect labels, and the categories' agreement with the data's tags."""

from __future__ import annotations

from typing import Any, Final

import numpy as np

from mtcm_viz.defaults import DEFAULT_COVERAGE
from mtcm_viz.errors import UserError
from mtcm_viz.reliability.shift import data_checks
from mtcm_viz.triage.retriage import (
    is_top_only,
    recorded_absent_error,
    recorded_conformal,
    recorded_float,
    recorded_floats,
)
from mtcm_viz.triage.samples import SUSPECT_MARGIN, agreement, suspect_margin
from mtcm_viz.viz.readback import RunRecord
from mtcm_viz.words.wording import unseen_summary

AGREEMENT: Final = (
    ("ambiguous", "ambiguous"),
    ("wrong_source", "wrong_source"),
    (("none_likely", "correct_reject"), "absent"),
)
NO_TAG: Final = "(no tag)"


def set_summary(rec: RunRecord) -> dict[str, Any] | None:
    """What the candidate sets did over the recording: the coverage asked for and the one measured (share of
    samples with a target whose set holds it), mean set size (all, and on samples not tagged ambiguous when
    the data has tags), N_acc / T_acc (GREC: absent targets with an empty set, targets with a non-empty one).
    None for a recording written before sets."""
    samples = [s for s in rec.samples if s["set_size"] >= 0]
    if not samples:
        return None
    with_t = [s for s in samples if s["target"] >= 0]
    absent = [s for s in samples if s["target"] < 0]
    mean = lambda xs: float(np.mean(xs)) if len(xs) else None
    tagged = any(s["tags"] for s in samples)
    single = [s["set_size"] for s in with_t if "ambiguous" not in s["tags"]] if tagged else []
    conformal = recorded_conformal(rec)
    return {
        "rule": rec.run.get("set_rule", "conformal" if conformal else "threshold"),
        "score": conformal.score if conformal is not None else None,  # a candidate's score: ratio | likelihood
        "nominal": float(rec.run["coverage"]) if rec.run.get("coverage") else None,
        "absent_error": recorded_absent_error(rec),
        "empirical": mean([s["target_in_set"] for s in with_t]),
        "mean_set_size": mean([s["set_size"] for s in with_t]),
        "mean_set_size_untagged_ambiguous": mean(single) if tagged else None,
        "empty_sets": mean([s["set_size"] == 0 for s in samples]),
        "n_acc": mean([s["set_size"] == 0 for s in absent]),
        "t_acc": mean([s["set_size"] > 0 for s in with_t]),
        "top_only": is_top_only(rec),
    }


ASKS: Final = ("ambiguous", "unsure")  # the categories at which a robot asks which object is meant


def ask_metrics(rec: RunRecord, tag: str = "ambiguous") -> dict[str, Any] | None:
    """When the robot would ask, scored as the ambiguity literature scores it (KnowNo, Ren et al. 2023; IntroPlan,
    Liang et al. 2024; AmbiK 2025) against the data's ``tag`` (the words fit several). ``help_rate``: the share of
    instructions with a target it asks about (category in ``ASKS``); ``over_ask``: of those the words fit one, the
    share it asks about; ``over_step``: of those tagged, the share it does not ask about; ``set_size_correct``: the
    share whose set is what the words fit, the target alone (one fits), the target and at least one other
    (tagged: the tag does not say which others). None without tags or a sample with a target."""
    with_t = [s for s in rec.samples if s["target"] >= 0]
    if not with_t or not any(s["tags"] for s in rec.samples):
        return None
    asks = [s["category"] in ASKS for s in with_t]
    fits_several = [tag in s["tags"] for s in with_t]
    one = [a for a, f in zip(asks, fits_several) if not f]
    several = [a for a, f in zip(asks, fits_several) if f]
    right = [
        s["target_in_set"] and (s["set_size"] > 1 if f else s["set_size"] == 1) for s, f in zip(with_t, fits_several)
    ]
    mean = lambda xs: float(np.mean(xs)) if xs else None
    return {
        "tag": tag,
        "asks_at": list(ASKS),
        "n": len(with_t),
        "n_tagged": len(several),
        "help_rate": mean(asks),
        "over_ask": mean(one),
        "over_step": mean([not a for a in several]),
        "set_size_correct": mean(right),
    }


def shift_checks(rec: RunRecord) -> dict[str, Any]:
    """Whether the recording's data behave like the calibration split (``mtcm_viz.reliability.shift.data_checks``):
    ``coverage``, the targets in their sets against the coverage asked for; ``source_reader``, the share of sure
    source readings against the calibration split's. Each None where the recording cannot tell (no sets, no
    annotated targets, no calibrated reader, or only the errors recorded: ``predict`` checked all samples then,
    and its warnings are the run property ``warnings``)."""
    if rec.run.get("only_errors") == "True":
        return {"coverage": None, "source_reader": None}
    with_t = [s for s in rec.samples if s["target"] >= 0]
    conformal, cal = recorded_conformal(rec), rec.calibration
    covered = [bool(s["target_in_set"]) for s in with_t if s["set_size"] >= 0]
    nominal = recorded_float(rec, "coverage", DEFAULT_COVERAGE) if rec.run.get("coverage") else None
    readers = [r for r in (recorded_floats(s["source_reader"]) for s in with_t) if len(r)]
    return data_checks(
        covered if conformal is not None else None,
        nominal,
        [float(r.max()) for r in readers],
        cal.named_source_confidence if cal else None,
        cal.named_source_share if cal else None,
        len(conformal.scores) if conformal else None,
    )


def unseen_word_summary(rec: RunRecord) -> dict[str, Any] | None:
    """How many samples use a word that no training instruction uses, per category, the words seen most often,
    and that share on the calibration split (``mtcm_viz.words.wording``). None when the recording's checkpoint
    stores no training words."""
    if "training_words" not in rec.run:
        return None
    share = rec.run.get("calibration_unseen_share", "none")
    try:
        calibration_share = None if share == "none" else float(share)
    except ValueError:
        raise UserError(f"{rec.path}: run property calibration_unseen_share is {share!r}, not a number") from None
    return unseen_summary([(s["category"], s["unseen_words"]) for s in rec.samples], calibration_share)


def suspects(samples: list[dict[str, Any]], n: int | None = None) -> list[dict[str, Any]]:
    """Samples whose label the model most confidently disputes: it prefers another candidate over the
    annotated one, ranked by the margin (preferred − annotated likelihood, calibrated), as cleanlab
    ranks label issues by self-confidence. The first ``n`` (all when None)."""
    rows = []
    for s in samples:
        margin = suspect_margin(s["target"], s["target_likelihood"], s["top_candidate"], s["top_likelihood"])
        if margin is None:
            continue
        rows.append(
            {
                "step": s["step"],
                "index": s["index"],
                "scene": s["scene"],
                "instruction": s["instruction"],
                "annotated": s["target"],
                "preferred": s["top_candidate"],
                "annotated_likelihood": s["target_likelihood"],
                "preferred_likelihood": s["top_likelihood"],
                "margin": margin,
                "in_viewer_tab": margin >= SUSPECT_MARGIN,  # the recording's suspects tab holds these
                "tags": s["tags"],
            }
        )
    rows.sort(key=lambda r: (-r["margin"], r["index"]))
    return rows if n is None else rows[:n]


def suspects_precision(samples: list[dict[str, Any]], tag: str = "label_noise") -> dict[str, Any] | None:
    """Precision@K of the suspects against a tag, K = the number of samples tagged (None if none is)."""
    k = sum(tag in s["tags"] for s in samples)
    if not k:
        return None
    top = suspects(samples, k)
    hits = sum(tag in r["tags"] for r in top)
    return {"tag": tag, "k": k, "hits": hits, "precision_at_k": hits / k}


def agreement_table(categories: list[str], tags: list[tuple[str, ...]]) -> dict[str, dict]:
    """Precision and recall of each triage category against the data set tag it should find (AGREEMENT)."""
    return {
        f"{'+'.join(c) if isinstance(c, tuple) else c} vs tag {t}": agreement(categories, tags, c, t)
        for c, t in AGREEMENT
    }
