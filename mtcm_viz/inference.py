"""Load a checkpoint and a split, check that they fit, and build the model for scoring."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mtcm_model import TrainConfig
from mtcm_model.modeling_common import Output
from mtcm_viz.checkpoint import Checkpoint, load_checkpoint
from mtcm_viz.data import load_split
from mtcm_viz.data.schema import IMAGE_KEY, Dataset
from mtcm_viz.errors import UserError
from mtcm_viz.inputs import FeatureSet, Scores, build_inputs, phrase_inputs, score_all
from mtcm_viz.metrics import source_accuracy
from mtcm_viz.reliability.calibration import (
    IDENTITY,
    Calibration,
    calibration_scenes,
    fit_calibration,
    named_source_reliability,
    split_rule,
    stopping_scenes,
    threshold_option,
)
from mtcm_viz.reliability.conformal import MIN_NONE, candidates_of, default_coverage, set_members
from mtcm_viz.reliability.lookalikes import LOOKALIKE_MEASURE, lookalike_cut, lookalike_pairs
from mtcm_viz.reliability.relations import (
    MIN_RELATIONS,
    UNREAD,
    fit_relation_weights,
    raise_of,
    read_all,
    relation_mask,
)
from mtcm_viz.reliability.shift import data_checks
from mtcm_viz.words.facets import landmark_phrase, untold_lookalike
from mtcm_viz.words.wording import words


@dataclass
class Inference:
    """A trained model (or a deep ensemble of several) and the split it scores."""

    ck: Checkpoint  # the model's checkpoint; an ensemble's first member
    ds: Dataset
    fs: FeatureSet
    model: torch.nn.Module
    device: str
    members: tuple[Checkpoint, ...] = ()  # an ensemble's checkpoints (empty for one model)
    fitted: Calibration | None = None  # an ensemble's calibration, fitted on its members' calibration split
    _options: dict[str, Any] | None = field(default=None, init=False, repr=False, compare=False)
    _found: tuple[list, list] | None = field(default=None, init=False, repr=False, compare=False)

    @property
    def calibration(self) -> Calibration:
        """The checkpoint's calibration (an ensemble's own; the identity, threshold 0.5, without one)."""
        return self.fitted or self.ck.calibration or IDENTITY

    @property
    def checkpoint_label(self) -> str:
        """The checkpoint folder, or an ensemble's folders joined by " + "."""
        return " + ".join(str(c.path) for c in self.members) if self.members else str(self.ck.path)

    @property
    def model_label(self) -> str:
        """The model type, or "ensemble of N mtcm-ctx" (types in order, once each)."""
        if not self.members:
            return self.ck.model_type
        types = list(dict.fromkeys(c.model_type for c in self.members))
        return f"ensemble of {len(self.members)} {' / '.join(types)}"

    @property
    def training_words(self) -> frozenset[str] | None:
        """The words of the instructions the model trained on (an ensemble's: every member's), None when the
        checkpoint does not store them (trained before they were stored, or not in English)."""
        stored = [c.info.get("training_words") for c in (self.members or (self.ck,))]
        if any(w is None for w in stored):
            return None
        return frozenset(x for ws in stored for w in ws for x in words(w))  # stored before words(): normalised

    def overlap_warning(self) -> str | None:
        """One line when images of this split are, by content, images the checkpoint(s) trained on (None: none,
        or a checkpoint that did not store its training images)."""
        stored = [c.info.get("training_images") for c in (self.members or (self.ck,))]
        if any(not isinstance(w, list) for w in stored):
            return None
        seen = {h for ws in stored for h in ws}
        mine = {sc.image_hash[:IMAGE_KEY] for sc in self.ds.scenes if sc.image_hash}
        shared = len(mine & seen)
        if not shared:
            return None
        return (
            f"{shared} of the {len(mine)} images of this {self.ds.split} split are images the checkpoint trained on "
            "(by content): its numbers on them are not held out"
        )

    def lookalikes(self) -> list[list[list[int]]] | None:
        """Per sample, each candidate's look-alikes (``reliability.lookalikes``) at the calibration's cut; None for
        a checkpoint calibrated before the cut."""
        cal = self.calibration
        if cal.lookalike_similarity is None:
            return None
        colours = self.fs.scene_colours if cal.lookalike_measure == "appearance+colour" else None
        pairs = lookalike_pairs(self.fs.appearance, self.fs.cand_offset, cal.lookalike_similarity, colours)
        return [pairs[k] for k in self.fs.sample_scene]

    def landmarks(self, rows: list[int] | None = None) -> list[list[int] | None]:
        """Per sample, the candidates its relation's landmark phrase names (``facets.landmark_phrase``: "the blue
        box" of "the cup next to the blue box"), found by the model as it finds a target: the most likely, every
        likely one (calibrated likelihood at least the threshold) and every one its candidate set at the
        checkpoint's coverage holds, unless that set holds them all; None where the words have no such phrase (and
        for samples not among ``rows``, when given)."""
        return self.found_landmarks(rows)[0]

    def found_landmarks(self, rows: list[int] | None = None) -> tuple[list[list[int] | None], list[np.ndarray | None]]:
        """(``landmarks``; per sample, the calibrated likelihood of each candidate as what the landmark phrase
        names, whose shares the relation reading weighs: ``relations.relation_mask``), from one pass of the model
        over the phrases (kept when every sample is asked for)."""
        if rows is None and self._found is not None:
            return self._found
        asked = range(len(self.ds.samples)) if rows is None else rows
        todo = [(i, p) for i in asked if (p := landmark_phrase(self.ds.samples[i].instruction)) is not None]
        out: list[list[int] | None] = [None] * len(self.ds.samples)
        liks: list[np.ndarray | None] = [None] * len(self.ds.samples)
        if todo:
            found_rows = [i for i, _ in todo]
            fs = phrase_inputs(
                self.fs, found_rows, [p for _, p in todo], self.ck.encoders, vocab=self.ck.vocab, device=self.device
            )
            reader = self.calibration.landmark_reading()  # the set at the coverage, without the absent test
            platt = Calibration(a=reader["a"], b=reader["b"])
            cut, relative = reader["cut"], reader["relative"]
            for i, raw in zip(found_rows, score_all(self.model, fs, device=self.device).likelihood):
                lik = platt.apply(raw)
                in_set = set(candidates_of(set_members(lik, cut, relative=relative))) if cut is not None else set()
                in_set = in_set if len(in_set) < len(lik) else set()  # a set of every candidate says not where it is
                likely = {int(k) for k in np.flatnonzero(lik >= reader["threshold"])}
                out[i], liks[i] = sorted({int(np.argmax(lik))} | likely | in_set), lik
        if rows is None:
            self._found = (out, liks)
        return out, liks

    def relation_raises(self) -> list[np.ndarray | None]:
        """Per sample, the logit the calibration's relation reading adds to each candidate (``relations``); None
        where it reads nothing (no landmark phrase, or weights of 0)."""
        cal = self.calibration
        if not any(cal.relation_weights):
            return [None] * len(self.ds.samples)
        marks, shares = self.found_landmarks()
        near = relation_masks(self.ds.samples, marks, shares if cal.landmark_weighing == "shares" else None)
        return [None if m is None else raise_of(m, cal.relation_weights) for m in near]

    def triage_options(self) -> dict[str, Any]:
        """``triage_samples``' keyword arguments: the calibration's source reader, the look-alikes and the
        landmarks (computed once: the landmarks cost a pass of the model)."""
        if self._options is None:
            lookalikes, landmarks = self.lookalikes(), self.landmarks()
            self._options = {**self.calibration.triage_options(), "lookalikes": lookalikes, "landmarks": landmarks}
        return dict(self._options)

    def candidate_sets(
        self, scores: Scores, coverage: float, threshold: float | None = None, absent_error: float | None = None
    ) -> list[list[int]]:
        """Every sample's candidate set (``triage.samples.candidate_sets``' rule): conformal at ``coverage``, each
        instruction at its group's quantile (``untold_groups``), or without a conformal calibration the candidates
        at least ``threshold`` (default: the calibrated one) likely."""
        cal = self.calibration
        if cal.sets is None:
            return [set_members(lik, resolve_threshold(threshold, cal)) for lik in scores.likelihood]
        opts = self.triage_options()
        groups = untold_groups(self.ds.samples, scores.likelihood, opts["lookalikes"], opts["landmarks"])
        return cal.sets.sets(scores.likelihood, coverage, absent_error, groups)

    def score(self, *, calibrated: bool = True) -> Scores:
        """Likelihoods (calibrated by default: ``calibrated``) and source probabilities of every (instruction,
        candidate) pair; ``calibrated=False``: the model's own."""
        raw = score_all(self.model, self.fs, device=self.device)
        bad = next((i for i, lik in enumerate(raw.likelihood) if not np.isfinite(lik).all()), None)
        if bad is not None:
            raise UserError(
                f"{self.ck.path}: the model gives non-finite likelihoods (sample {bad} of {self.ds.split}); refused"
            )
        return self.calibrated(raw) if calibrated else raw

    def calibrated(self, raw: Scores, rows: np.ndarray | None = None) -> Scores:
        """The model's scores read as the checkpoint reads them: the relation reading at its fitted weight
        (``reliability.relations``; the landmarks found as ``landmarks`` finds them), then Platt; ``rows``: the
        samples ``raw`` scores, in its order (default: every sample)."""
        cal = self.calibration
        if not any(cal.relation_weights):
            return calibrate_scores(raw, cal)
        if rows is None:
            samples, (marks, shares) = self.ds.samples, self.found_landmarks()
        else:
            found, liks = self.found_landmarks([int(i) for i in rows])
            samples, marks, shares = (
                [self.ds.samples[i] for i in rows],
                [found[i] for i in rows],
                [liks[i] for i in rows],
            )
        return dataclasses.replace(raw, likelihood=read_scores(raw.likelihood, samples, marks, cal, shares))


def scored_split_checks(
    sc: Scores, targets: list[int | None], in_set: list[bool] | None, coverage: float | None, cal: Calibration
) -> dict:
    """Whether a scored split behaves like the calibration split (``mtcm_viz.reliability.shift.data_checks``), over its
    samples with a target: ``in_set`` (one per sample: whether its set holds the target; None: no sets) at
    ``coverage``, and the share of sure readings of the named-source head against the calibration split's."""
    with_t = [i for i, t in enumerate(targets) if t is not None]
    readers = None if sc.named_source is None else [float(np.max(sc.named_source[i])) for i in with_t]
    return data_checks(
        None if in_set is None else [in_set[i] for i in with_t],
        coverage,
        readers,
        cal.named_source_confidence,
        cal.named_source_share,
        len(cal.sets.scores) if cal.sets is not None else None,
    )


def untold_groups(
    samples: list, likelihoods: list[np.ndarray], lookalikes: list | None, landmarks: list | None
) -> list[int] | None:
    """Per sample, its group for the candidate sets (``conformal.GROUPS``): 1 where the words leave the most likely
    candidate and a look-alike of it untold apart (``facets.untold_lookalike``), else 0; None without
    look-alikes (a checkpoint calibrated before their cut)."""
    if lookalikes is None:
        return None
    marks = landmarks if landmarks is not None else [None] * len(samples)
    out = []
    for s, lik, las, lm in zip(samples, likelihoods, lookalikes, marks):
        top = int(np.argmax(lik)) if len(lik) else -1
        boxes = [b.as_xywh() for b in s.scene.candidates]
        out.append(
            int(top >= 0 and untold_lookalike(s.instruction, s.scene.candidate_sources, boxes, top, las[top], lm))
        )
    return out


def relation_masks(
    samples: list, landmarks: list[list[int] | None], shares: list[np.ndarray | None] | None = None
) -> list[np.ndarray | None]:
    """Per sample, the relation mask of its landmarks (``relations.relation_mask``), weighed by ``shares`` (per
    sample, the landmark phrase's likelihoods: ``Inference.found_landmarks``) where given; None where it has none."""
    shares = shares if shares is not None else [None] * len(samples)
    return [
        None if lm is None else relation_mask(lm, [b.as_xywh() for b in s.scene.candidates], q)
        for s, lm, q in zip(samples, landmarks, shares)
    ]


def read_scores(
    likelihoods: list[np.ndarray],
    samples: list,
    landmarks: list[list[int] | None],
    cal: Calibration,
    shares: list[np.ndarray | None] | None = None,
) -> list[np.ndarray]:
    """Raw likelihoods of ``samples`` read as ``cal`` reads them: the relation reading at its weight, on the
    candidates next to each sample's ``landmarks`` (``relation_masks``; weighed by their ``shares`` where ``cal``
    was fitted so), then Platt."""
    if not any(cal.relation_weights):
        return [cal.apply(p) for p in likelihoods]
    weighed = cal.landmark_weighing == "shares"
    if weighed and shares is None:
        raise ValueError("this calibration's relation reading weighs the landmarks' shares: pass them")
    near = relation_masks(samples, landmarks, shares if weighed else None)
    return [cal.apply(p) for p in read_all(likelihoods, near, cal.relation_weights)]


def calibrate_scores(sc: Scores, cal: Calibration) -> Scores:
    """The same scores with calibrated target likelihoods."""
    return dataclasses.replace(sc, likelihood=[cal.apply(lik) for lik in sc.likelihood])


def resolve_threshold(threshold: float | None, cal: Calibration) -> float:
    """``--threshold`` when given (checked), else the calibrated one."""
    return cal.threshold if threshold is None else threshold_option(threshold)


def check_device(device: str) -> str:
    """The device, or a one-line error when it is not there."""
    if device not in ("cpu", "cuda") and not device.startswith("cuda:"):
        raise UserError(f"--device must be cpu or cuda, got {device!r}")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise UserError("--device cuda: no CUDA device is available on this machine")
    return device


class Ensemble(torch.nn.Module):
    """A deep ensemble (Lakshminarayanan et al., NeurIPS 2017): each pair's target likelihood, source and
    named-source probabilities averaged over the members. For scoring only; its calibration is fitted anew."""

    def __init__(self, members: list[torch.nn.Module]) -> None:
        super().__init__()
        self.members = torch.nn.ModuleList(members)

    def forward(self, batch) -> Output:
        outs = [m(batch) for m in self.members]

        def mean(name: str) -> torch.Tensor | None:
            parts = [getattr(o, name) for o in outs]
            return None if any(p is None for p in parts) else torch.stack(parts).mean(0)

        return Output(y_targ=mean("y_targ"), y_src=mean("y_src"), y_named_src=mean("y_named_src"))


def check_members(cks: list[Checkpoint]) -> None:
    """Members of an ensemble read the same inputs and hold out the same calibration split, so that the
    ensemble is calibrated on instructions none of them trained on."""
    first = cks[0]
    reads = lambda c: (c.encoders, c.vocab, c.source_context, c.model_config.backbone_config.colour_bins)
    for ck in cks[1:]:
        pair = f"checkpoints {first.path} and {ck.path}"
        if reads(ck) != reads(first):
            raise UserError(f"{pair} read different inputs (encoders, vocabulary, sources or colour): not one ensemble")
        if ck.info.get("train_hash") != first.info.get("train_hash"):
            raise UserError(f"{pair} were trained on different data: an ensemble's members share their training set")
        a, b = first.train_config, ck.train_config
        if (a.calibration_fraction, a.data_seed) != (b.calibration_fraction, b.data_seed) or not a.calibration_fraction:
            raise UserError(
                f"{pair} hold out different calibration splits (split seeds {a.data_seed} and {b.data_seed}, shares "
                f"{a.calibration_fraction} and {b.calibration_fraction}): train the members with one --split-seed, "
                "so that none has trained on the instructions the ensemble is calibrated on"
            )


def prepare_inference(
    checkpoint: Path | Checkpoint | list[Path | Checkpoint],
    data: Path,
    *,
    split: str = "validation",
    lang: str = "en",
    device: str = "cpu",
    cache_dir: Path | None = None,
    progress=None,
    skip_invalid: bool = False,
    limit: int | None = None,
) -> Inference:
    """The checkpoint's model and the split's inputs, checked to fit each other. Several checkpoints make a
    deep ensemble, calibrated on their shared calibration split of ``data``'s train split."""
    device = check_device(device)
    given = checkpoint if isinstance(checkpoint, list) else [checkpoint]
    cks = [c if isinstance(c, Checkpoint) else load_checkpoint(c) for c in given]
    if len(cks) > 1:
        check_members(cks)
    ck = cks[0]
    ds = load_split(data, split, lang=lang, skip_invalid=skip_invalid)
    if limit is not None:
        ds = _limit(ds, limit)
    fs = _inputs(cks, ds, data, cache_dir=cache_dir, device=device, progress=progress)
    if len(cks) == 1:
        return Inference(ck, ds, fs, ck.build(device), device)
    model = Ensemble([c.build(device) for c in cks]).eval()
    loaded = (ds, fs) if split == "train" and limit is None else None
    fitted = refit_calibration(cks, model, data, lang=lang, cache_dir=cache_dir, device=device, loaded=loaded)
    return Inference(ck, ds, fs, model, device, members=tuple(cks), fitted=fitted)


def refit_calibration(
    cks: list[Checkpoint],
    model: torch.nn.Module,
    data: Path,
    *,
    lang: str = "en",
    cache_dir: Path | None = None,
    device: str = "cpu",
    loaded: tuple[Dataset, FeatureSet] | None = None,
):
    """``model``'s calibration (one checkpoint's model, or an ensemble of ``cks``), fitted anew with this
    version's rules on the checkpoints' calibration split of the train split they trained on (``data``'s, or
    the folder they recorded); ``loaded``: that train split and its inputs, when the caller has them."""
    ck = cks[0]
    train_root, train_ds = _members_training_data(ck, data, lang, loaded[0] if loaded else None)
    if loaded is not None and train_ds is loaded[0]:
        train_fs = loaded[1]
    else:
        train_fs = _inputs(cks, train_ds, train_root, cache_dir=cache_dir, device=device)
    split = held_out(train_fs, len(train_ds.scenes), ck.train_config)
    calib, rule = split.calib, split.rule
    for other in cks[1:]:  # no member's early-stopping scenes calibrate the ensemble
        theirs = held_out(train_fs, len(train_ds.scenes), other.train_config)
        if theirs.stops_apart:
            calib = np.setdiff1d(calib, theirs.stop)
    if len(cks) > 1:
        rule = f"{rule}, shared by {len(cks)} ensemble members"
    cal = held_out_calibrations(model, train_fs, split, device, calib=calib, rule=rule)[1]
    return final_calibration(cal, ck, model, train_ds, train_fs, split, device, calib=calib)


def final_calibration(
    cal: Calibration | None,
    ck: Checkpoint,
    model: torch.nn.Module,
    ds: Dataset,
    fs: FeatureSet,
    split: HeldOut,
    device: str,
    *,
    calib: np.ndarray | None = None,
) -> Calibration | None:
    """``cal`` (fitted on ``calib``, default ``split.calib``, of ``ds``, the train split ``fs`` encodes; ``ck``: the
    checkpoint being calibrated, for its encoders) with what needs the model to read landmark phrases, once for
    the weights a checkpoint keeps: the relation reading's weight, fitted on the early-stopping split (on every
    held-out scene where that holds too few relation instructions; ``reliability.relations``; where it is not 0,
    everything of ``cal`` is fitted again on the read likelihoods), then the candidate sets' groups
    (``grouped_sets``)."""
    if cal is None:
        return cal
    calib = split.calib if calib is None else calib
    held = np.union1d(split.stop, calib)
    marks, shares = Inference(ck, ds, fs, model, device, fitted=cal).found_landmarks([int(i) for i in held])
    near = relation_masks(ds.samples, marks, shares)
    raw = dict(zip(held.tolist(), score_all(model, fs, device=device, samples=held).likelihood))  # scored once
    fit = lambda rows: fit_relation_weights(
        [raw[i] for i in rows], [ds.samples[i].target for i in rows], [near[i] for i in rows]
    )
    weights, info = fit(split.stop)
    if info["relations"] < MIN_RELATIONS and split.stops_apart:  # too few there: every held-out scene
        weights, info = fit(held)
        info["split"] = "early-stopping and calibration"
    else:
        info["split"] = "early-stopping" if split.stops_apart else "calibration"
    reads = any(weights)
    reader = cal.landmark_reading() if reads else {}  # predict finds the landmarks this fit saw
    if reads:
        cal = held_out_calibrations(model, fs, split, device, calib=calib, rule=cal.rule, reading=(near, weights))[1]
    info = {"relation_reading": info}
    cal = dataclasses.replace(
        cal,
        relation_weight=weights[0],
        nearness_weight=weights[1],
        landmark_weighing="shares",
        landmark_reader=reader,
        fit={**cal.fit, **info},
    )
    rows = [int(i) for i in calib]
    read = Inference(ck, ds, fs, model, device, fitted=cal)
    return grouped_sets(cal, read, rows, [raw[i] for i in rows], marks, shares)


def grouped_sets(
    cal: Calibration,
    inf: Inference,
    rows: list[int],
    raw: list[np.ndarray],
    marks: list[list[int] | None],
    shares: list[np.ndarray | None],
) -> Calibration:
    """``cal`` with its candidate sets' calibration instructions (``rows`` of ``inf``'s split, whose raw likelihoods
    are ``raw``; ``marks`` and ``shares``: the landmarks ``cal`` finds and their likelihoods, per sample of the
    split: ``Inference.found_landmarks``) grouped as predict groups
    instructions (``untold_groups``), so that each group's sets take its own quantile; ``cal`` unchanged without
    sets or a look-alike cut."""
    if cal.sets is None or cal.lookalike_similarity is None:
        return cal
    ds, las = inf.ds, inf.lookalikes()
    lik = read_scores(raw, [ds.samples[i] for i in rows], [marks[i] for i in rows], cal, [shares[i] for i in rows])
    groups = untold_groups([ds.samples[i] for i in rows], lik, [las[i] for i in rows], [marks[i] for i in rows])
    targets = [ds.samples[i].target for i in rows]
    return dataclasses.replace(cal, conformal=cal.sets.grouped(lik, targets, groups).to_dict())


def held_out_calibrations(
    model: torch.nn.Module,
    fs: FeatureSet,
    split: HeldOut,
    device: str,
    *,
    calib: np.ndarray | None = None,
    rule: str = "",
    reading: tuple[list[np.ndarray | None], tuple[float, float]] | None = None,
):
    """(the early-stopping split's NLL, the checkpoint's calibration): Platt and the sets fitted on the
    calibration split (``calib``: these samples of it), their default coverage chosen on the early-stopping split
    (``default_coverage``); one split does both when ``split`` has no early-stopping scenes of its own.
    ``reading``: (per sample of ``fs``, the relation masks; the weights) to fit them on read likelihoods."""
    rule = rule or split.rule
    cal = calibrate(model, fs, split.calib if calib is None else calib, device, rule=rule, reading=reading)
    stop = calibrate(model, fs, split.stop, device, rule=rule, reading=reading) if split.stops_apart else cal
    if cal is not None:
        cal = cal.with_coverage(default_coverage(stop.sets if stop is not None else None))
        scenes = np.unique(fs.sample_scene[split.calib if calib is None else calib])
        cut = lookalike_cut(fs.appearance, fs.cand_offset, scenes, fs.scene_colours)
        cal = dataclasses.replace(cal, lookalike_similarity=cut, lookalike_measure=LOOKALIKE_MEASURE)
    return calibration_nll(stop), cal


def calibration_nll(calibration) -> float | None:
    """A split's NLL after Platt (``calibration.fit["nll_after"]``): what early stopping reads (on its own
    split) and every history row records; None without a calibration."""
    return calibration.fit.get("nll_after") if calibration is not None else None


def _members_training_data(
    ck: Checkpoint, data: Path, lang: str, loaded: Dataset | None = None
) -> tuple[Path, Dataset]:
    """The data set whose train split the ensemble's members trained on (the ensemble is calibrated on their
    calibration split of it): ``data`` itself when its train split is that one (``loaded``, when the caller has
    read it already), else the folder the members recorded, when it is still there and unchanged."""
    want = ck.info.get("train_hash")
    saved = ck.info.get("data")
    for root in dict.fromkeys([Path(data), *([Path(saved)] if saved else [])]):
        if loaded is not None and root == Path(data):
            train = loaded
        elif (root / f"{lang}.train.jsonl").is_file():
            train = load_split(root, "train", lang=lang)
        else:
            continue
        if train.content_hash == want:
            return root, train
    raise UserError(
        f"{data}: neither its train split nor the members' training data ({saved or 'not recorded'}) is the train "
        "split the ensemble's members were trained on, and the ensemble is calibrated on their calibration split of it"
    )


def _inputs(cks: list[Checkpoint], ds: Dataset, data: Path, *, cache_dir, device: str, progress=None) -> FeatureSet:
    """The split's inputs as the checkpoints read them (members of an ensemble read the same), checked to fit."""
    ck = cks[0]
    for c in cks:
        check_scene_sizes(ds, c.model_config)  # before any feature is extracted
    fs, dims = build_inputs(
        ds,
        ck.encoders,
        vocab=ck.vocab,
        source_context=ck.source_context,
        finetune=any(c.model_config.backbone_config.text_finetune for c in cks),
        colour_bins=ck.model_config.backbone_config.colour_bins,
        cache_dir=cache_dir,
        device=device,
        progress=progress,
    )
    for c in cks:
        dims.check_fits(c.model_config, f"checkpoint {c.path} does not fit {data} ({ds.split})")
    return fs


def check_scene_sizes(ds: Dataset, cfg) -> None:
    """A model that attends over every candidate of a scene (mtcm-ctx) refuses scenes with more candidates
    than it can afford (``max_scene_candidates``), naming the scene, before anything is scored."""
    most = getattr(cfg.backbone_config, "max_scene_candidates", None)
    big = next((sc for sc in ds.scenes if most is not None and len(sc.candidates) > most), None)
    if big is not None:
        raise UserError(
            f"{ds.root} ({ds.split}): scene {big.scene_id} has {len(big.candidates):,} candidates; "
            f"{cfg.model_type} attends over every candidate of a scene and takes at most {most:,} "
            "(MTCM scores each pair on its own and has no such limit)"
        )


def _limit(ds: Dataset, limit: int) -> Dataset:
    """The first ``limit`` samples (and the scenes they use)."""
    if limit < 1:
        raise UserError(f"--limit must be >= 1, got {limit}")
    return ds.subset(ds.samples[:limit], f"{ds.content_hash}-first{limit}")


# --- the calibration split ------------------------------------------------------------------


@dataclass(frozen=True)
class HeldOut:
    """A training split's samples by use: trained on, read by early stopping, calibrated on (``stop`` is
    ``calib`` when one split does both: no patience, or fewer than two held-out scenes), and the rule in words."""

    train: np.ndarray
    stop: np.ndarray
    calib: np.ndarray
    rule: str

    @property
    def stops_apart(self) -> bool:
        """Whether early stopping read scenes of its own (then none of them calibrates)."""
        return self.stop is not self.calib

    def without(self, scenes: np.ndarray, sample_scene: np.ndarray) -> HeldOut:
        """The same split with the samples of these scenes in no part (an audit's held-out fold)."""
        if not len(scenes):
            return self
        gone = np.isin(sample_scene, scenes)
        keep = lambda idx: idx[~gone[idx]]
        calib = keep(self.calib)
        rule = f"{self.rule}; {len(scenes)} scenes left out of all of it (an audit's held-out fold)"
        return HeldOut(keep(self.train), keep(self.stop) if self.stops_apart else calib, calib, rule)


def held_out(fs: FeatureSet, n_scenes: int, cfg: TrainConfig) -> HeldOut:
    """The calibration scenes' samples are held out (with patience, a share ``stop_share`` of those scenes
    early-stops training and the others calibrate), then the ``train_fraction`` subset of the rest is drawn
    (all seeded)."""
    scenes = calibration_scenes(n_scenes, cfg.calibration_fraction, cfg.data_seed)
    stop_scenes = stopping_scenes(scenes, cfg.stop_share if cfg.stops_on_own_split else 0.0, cfg.data_seed)
    held = np.isin(fs.sample_scene, scenes)
    pool = np.flatnonzero(~held)
    calib = np.flatnonzero(held & ~np.isin(fs.sample_scene, stop_scenes))
    stop = np.flatnonzero(np.isin(fs.sample_scene, stop_scenes)) if len(stop_scenes) else calib
    if cfg.train_fraction < 1:
        n = max(1, int(round(cfg.train_fraction * len(pool))))
        pool = np.sort(np.random.default_rng(cfg.data_seed).choice(pool, size=n, replace=False))
    rule = split_rule(cfg.calibration_fraction, cfg.data_seed, cfg.stop_share if len(stop_scenes) else 0.0)
    return HeldOut(pool, stop, calib, rule)


def split_training_samples(fs: FeatureSet, n_scenes: int, cfg: TrainConfig) -> tuple[np.ndarray, np.ndarray]:
    """(samples trained on, calibration samples) of ``held_out``."""
    h = held_out(fs, n_scenes, cfg)
    return h.train, h.calib


def calibrate(model: torch.nn.Module, fs: FeatureSet, samples: np.ndarray, device: str, *, rule: str, reading=None):
    """The calibration fitted on the held-out training samples (None when there are none); ``reading``: as
    ``held_out_calibrations``'."""
    if len(samples) == 0:
        return None
    sc = score_all(model, fs, device=device, samples=samples)
    near, weights = reading if reading is not None else ([None] * fs.n_samples, UNREAD)
    sc = dataclasses.replace(sc, likelihood=read_all(sc.likelihood, [near[s] for s in samples], weights))
    targets = [
        int(fs.sample_target[s] - fs.cand_offset[fs.sample_scene[s]]) if fs.sample_target[s] >= 0 else None
        for s in samples
    ]
    sources = [int(fs.sample_source[s]) if fs.sample_source[s] >= 0 else None for s in samples]
    src_acc = source_accuracy(sc.source, targets, sources) if sc.source[0] is not None else None
    named = named_source_reliability(sc.named_source, sources)
    removed = None  # "none" is calibrated on copies with the target removed when the data has few absent targets
    if sum(t is None for t in targets) < MIN_NONE:
        removed = score_all(model, fs, device=device, samples=samples, drop_target=True).likelihood
        if any(weights):  # score_all's copies: the samples with a target and another candidate, without the target
            kept = [(s, t) for s, t in zip(samples, targets) if t is not None and len(fs.scene_candidates(s)) > 1]
            cut = [None if near[s] is None else np.delete(near[s], t, axis=0) for s, t in kept]
            removed = read_all(removed, cut, weights)
    return fit_calibration(
        sc.likelihood, targets, rule=rule, source_accuracy=src_acc, named_source=named, removed=removed
    )
