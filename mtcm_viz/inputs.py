"""Model inputs, below training and inference: a split's features as tensors (``FeatureSet``), the
dimensions they give a model (``InputDims``), batches of pairs (``make_batch``) and scoring every pair."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from typing import Final

import numpy as np
import torch

from mtcm_model import ModelConfig
from mtcm_model.batch import Batch
from mtcm_viz.data.schema import BIN_NAMES, Dataset
from mtcm_viz.errors import UserError
from mtcm_viz.features.cache import Features, ProgressFactory, extract_text, get_features
from mtcm_viz.features.colour import colour_features, scene_histograms
from mtcm_viz.features.encoders import EncoderSpec, load_text_encoder, word_tokens
from mtcm_viz.words.source_names import read_source_names

SRC_REL_DIM: Final = 4  # candidate box relative to its source box, for source_context


@dataclass(frozen=True)
class InputDims:
    """What the features tell a model config (and what a checkpoint must match)."""

    text_dim: int  # sub-word feature size (1 for word-level text)
    img_dim: int  # CNN feature size (twice with source context)
    rel_dim: int  # x_rel (+ SRC_REL_DIM with source context)
    n_sources: int  # most sources in a scene
    text_mode: str  # "subword" | "word"
    vocab_size: int  # word-level vocabulary (0 for sub-word text)

    def configure(self, cfg: ModelConfig) -> ModelConfig:
        """``cfg`` with its input fields set from these dims."""
        return cfg.replace(
            text_dim=self.text_dim,
            img_dim=self.img_dim,
            rel_dim=self.rel_dim,
            n_sources=self.n_sources,
            text_mode=self.text_mode,
            vocab_size=self.vocab_size,
        )

    def check_fits(self, cfg: ModelConfig, where: str) -> None:
        """A one-line UserError when a trained model cannot read these inputs."""
        m = cfg.backbone_config
        if m.text_mode == "subword" and not m.text_finetune and self.text_dim != m.text_dim:
            raise UserError(f"{where}: text features are {self.text_dim}-d, the model expects {m.text_dim}-d")
        if self.img_dim != m.img_dim:
            raise UserError(f"{where}: image features are {self.img_dim}-d, the model expects {m.img_dim}-d")
        if self.rel_dim != m.rel_dim:
            raise UserError(f"{where}: relational features are {self.rel_dim}-d, the model expects {m.rel_dim}-d")
        if self.n_sources > m.n_sources:
            raise UserError(f"{where}: scenes have up to {self.n_sources} sources, the model knows {m.n_sources}")


@dataclass
class FeatureSet:
    """Everything a model needs from a split, as tensors indexed by sample and global candidate."""

    text: list[torch.Tensor]  # per sample: (T, D) features, or (T,) word / sub-word token ids
    text_kind: str  # "features" | "word" (word ids) | "subword" (sub-word ids, fine-tuning)
    sample_scene: np.ndarray  # (n_samples,) scene index
    sample_target: np.ndarray  # (n_samples,) global candidate index, -1 when absent
    sample_source: np.ndarray  # (n_samples,) source index of the target, -1 when absent
    cand_offset: np.ndarray  # (n_scenes + 1,)
    img: torch.Tensor  # (N_cand, D_img): the crop's features (then the source crop's when source_context,
    # then the crop's colour histogram, colour_dim wide, when the model reads colour)
    rel: torch.Tensor  # (N_cand, R)
    n_sources: int
    source_context: bool = False  # candidates carry their source crop and position in it
    named_by_words: list[np.ndarray] | None = None  # per sample (S,): the source its words name, read against
    # the scene's own source names (``mtcm_viz.words.source_names``); None for PFN-PIC's bins (then the model's
    # named-source head, if any, reads them)
    scenes: tuple = ()  # the split's scenes (their images and boxes), for ``scene_colours``
    _colours: dict = field(default_factory=dict, repr=False)  # scene index -> its candidates' colour histograms
    colour_dim: int = 0  # width of the colour histogram at the end of img (0: none)

    @property
    def n_samples(self) -> int:
        return len(self.text)

    @property
    def appearance(self) -> torch.Tensor:
        """The candidates' own crop features (without their source crop's or their colour histogram)."""
        crops = self.img[:, : self.img.shape[1] - self.colour_dim]
        return crops[:, : crops.shape[1] // 2] if self.source_context else crops

    def scene_colours(self, k: int) -> np.ndarray:
        """Scene ``k``'s candidates' colour histograms (``features.colour``), read from its image once."""
        if k not in self._colours:
            sc = self.scenes[k]
            self._colours[k] = scene_histograms(sc.image_path, [b.as_xywh() for b in sc.candidates])
        return self._colours[k]

    def scene_candidates(self, s: int) -> np.ndarray:
        k = self.sample_scene[s]
        return np.arange(self.cand_offset[k], self.cand_offset[k + 1])


def has_explicit_sources(ds: Dataset) -> bool:
    """Whether the scenes name their own sources (WRS style) rather than PFN-PIC's four bins."""
    return any([s.name for s in sc.sources] != list(BIN_NAMES) for sc in ds.scenes)


def build_inputs(
    ds: Dataset,
    spec: EncoderSpec,
    *,
    vocab: dict[str, int] | None = None,
    source_context: bool | None = None,
    finetune: bool = False,
    colour_bins: int = 0,
    cache_dir=None,
    device: str = "cpu",
    progress: ProgressFactory | None = None,
) -> tuple[FeatureSet, InputDims]:
    """A split's model inputs and their dims, for training and inference alike.

    Text: word ids with ``vocab``; sub-word ids with ``finetune``; else cached encoder features.
    Source context (source crop + position in the source) defaults to "the scenes name sources".
    ``colour_bins`` (the model config's): each crop's colour histogram ends its image features.
    """
    tokenizer = bert = None
    if finetune:
        tokenizer, bert = load_text_encoder(spec.text_encoder)
    feats = get_features(ds, spec, cache_dir=cache_dir, device=device, progress=progress, with_text=not finetune)
    sc = has_explicit_sources(ds) if source_context is None else source_context
    fs = _feature_set(ds, feats, source_context=sc, vocab=vocab, tokenizer=tokenizer, max_tokens=spec.max_tokens)
    if colour_bins:
        colour = torch.from_numpy(colour_features(ds.scenes, colour_bins)).to(fs.img.dtype)
        fs = replace(fs, img=torch.cat([fs.img, colour], dim=1), colour_dim=int(colour.shape[1]))
    text_dim = (
        1 if vocab is not None else int(bert.config.hidden_size) if bert is not None else int(fs.text[0].shape[-1])
    )
    dims = InputDims(
        text_dim=text_dim,
        img_dim=int(fs.img.shape[1]),
        rel_dim=int(fs.rel.shape[1]),
        n_sources=fs.n_sources,
        text_mode="word" if vocab is not None else "subword",
        vocab_size=len(vocab) if vocab else 0,
    )
    return fs, dims


def _token_ids(texts: list[str], vocab: dict[str, int] | None, tokenizer, max_tokens: int) -> list[torch.Tensor]:
    """Word ids with ``vocab``, else the ``tokenizer``'s sub-word ids, per text."""
    if vocab is not None:
        unk = vocab["<unk>"]
        return [torch.tensor([vocab.get(w, unk) for w in word_tokens(t)][:max_tokens] or [unk]) for t in texts]
    enc = tokenizer(texts, truncation=True, max_length=max_tokens)
    return [torch.tensor(ids, dtype=torch.long) for ids in enc["input_ids"]]


def phrase_inputs(
    fs: FeatureSet,
    samples: list[int],
    phrases: list[str],
    spec: EncoderSpec,
    *,
    vocab: dict[str, int] | None = None,
    device: str = "cpu",
) -> FeatureSet:
    """``samples``' scenes read with other words, ``phrases`` (one per sample, a landmark phrase for example),
    encoded as ``fs`` encodes its instructions; no targets. Features are rounded to the cache's float16, as an
    instruction's are."""
    idx = np.asarray(samples, dtype=np.int64)
    if fs.text_kind == "features":
        text = [t.half().float() for t in extract_text(phrases, spec, device=device)]
    elif fs.text_kind == "word":
        text = _token_ids(phrases, vocab, None, spec.max_tokens)
    else:  # sub-word ids for a fine-tuned text encoder
        text = _token_ids(phrases, None, load_text_encoder(spec.text_encoder)[0], spec.max_tokens)
    none = np.full(len(idx), -1, dtype=np.int64)
    named = None if fs.named_by_words is None else [fs.named_by_words[i] for i in idx]
    return replace(
        fs, text=text, sample_scene=fs.sample_scene[idx], sample_target=none, sample_source=none, named_by_words=named
    )


def _feature_set(
    ds: Dataset, feats: Features, *, source_context: bool, vocab: dict[str, int] | None, tokenizer, max_tokens: int
) -> FeatureSet:
    scene_index = {id(sc): k for k, sc in enumerate(ds.scenes)}
    rels, src_rows = [], []
    for k, sc in enumerate(ds.scenes):
        rel = sc.x_rel()
        if source_context:
            extra = np.zeros((sc.n_candidates, SRC_REL_DIM), dtype=np.float32)
            for i, (b, si) in enumerate(zip(sc.candidates, sc.candidate_sources)):
                sb = sc.sources[si].box
                extra[i] = ((b.x - sb.x) / sb.w, (b.y - sb.y) / sb.h, b.w / sb.w, b.h / sb.h)
                src_rows.append(int(feats.src_offset[k]) + si)
            rel = np.concatenate([rel, extra], axis=1)
        rels.append(rel)
    img = feats.img
    if source_context:
        img = torch.cat([img, feats.src_img[torch.tensor(src_rows, dtype=torch.long)]], dim=1)
    if vocab is not None or tokenizer is not None:
        text = _token_ids([s.instruction for s in ds.samples], vocab, tokenizer, max_tokens)
        kind = "word" if vocab is not None else "subword"
    else:
        kind = "features"
        assert feats.text is not None
        text = feats.text
    scenes = np.array([scene_index[id(s.scene)] for s in ds.samples], dtype=np.int64)
    targets = np.array(
        [-1 if s.target is None else int(feats.cand_offset[scenes[i]]) + s.target for i, s in enumerate(ds.samples)],
        dtype=np.int64,
    )
    sources = np.array([-1 if s.target_source is None else s.target_source for s in ds.samples], dtype=np.int64)
    return FeatureSet(
        text,
        kind,
        scenes,
        targets,
        sources,
        feats.cand_offset,
        img,
        torch.from_numpy(np.concatenate(rels)),
        max(len(sc.sources) for sc in ds.scenes),
        source_context,
        named_by_words(ds),
        tuple(ds.scenes),
    )


def named_by_words(ds: Dataset) -> list[np.ndarray] | None:
    """Per sample, the source its words name among its scene's source names, where the scenes name their own
    sources (WRS style; a named-source head maps words to a source *index*, which means a different piece of
    furniture in each scene); None for PFN-PIC's bins (the named-source head reads those). Decided by the
    data's layout alone, so that a calibration and the predictions it is applied to read alike."""
    if not has_explicit_sources(ds):
        return None
    n = max(len(sc.sources) for sc in ds.scenes)
    names = {id(sc): [src.name for src in sc.sources] for sc in ds.scenes}
    return [read_source_names(s.instruction, names[id(s.scene)], n) for s in ds.samples]


def make_batch(
    fs: FeatureSet,
    pair_sample: np.ndarray,
    pair_cand: np.ndarray,
    *,
    y_targ: np.ndarray | None = None,
    y_src: np.ndarray | None = None,
    triplets: np.ndarray | None = None,
    pair_copy: np.ndarray | None = None,
    device: str | torch.device = "cpu",
) -> Batch:
    """A batch of pairs (sample, candidate); each distinct instruction is encoded once. ``pair_copy``: 1 for
    the pairs of a second instruction with the same words (a copy whose target was removed)."""
    key = np.asarray(pair_sample, dtype=np.int64) * 2 + (0 if pair_copy is None else np.asarray(pair_copy))
    uniq, pair_text = np.unique(key, return_inverse=True)
    seqs = [fs.text[s] for s in uniq // 2]
    lens = torch.tensor([len(t) for t in seqs])
    padded = torch.nn.utils.rnn.pad_sequence(seqs, batch_first=True)  # (U, T[, D])
    cand = torch.from_numpy(np.asarray(pair_cand, dtype=np.int64))
    as_long = lambda a: None if a is None else torch.from_numpy(np.asarray(a, dtype=np.int64))
    batch = Batch(
        text_len=lens,
        pair_text=as_long(pair_text),
        img=fs.img[cand],
        rel=fs.rel[cand],
        y_targ=as_long(y_targ),
        y_src=as_long(y_src),
        triplets=as_long(triplets),
    )
    if fs.text_kind == "features":
        batch.text = padded
    elif fs.text_kind == "word":
        batch.tokens = padded
    else:  # sub-word ids; padding is masked out
        batch.input_ids = padded
        batch.attention_mask = (torch.arange(padded.shape[1])[None] < lens[:, None]).long()
    return batch.to(device)


@dataclass
class Scores:
    """Per sample: likelihood of each candidate, and source probabilities at each candidate."""

    likelihood: list[np.ndarray]  # (N_c,) per sample
    source: list[np.ndarray | None]  # (N_c, S) per sample, None without a source head
    similarity: list[np.ndarray] | None = None  # (N_c,) per sample: cos(o_I, o_V), when the model gives it
    named_source: list[np.ndarray] | None = None  # (S,) per sample: the source its words name (the scenes'
    # source names where they have them, else the named-source head)
    attended: list[np.ndarray] | None = None  # (N_c,) per sample (mtcm-ctx): the other candidate each attended to
    # most in the last layer, -1 when alone
    attention: list[np.ndarray] | None = None  # (N_c,) per sample: that attention weight
    landmark: list[np.ndarray] | None = None  # (N_c,) per sample (mtcm-ctx): the neighbour that matched the
    # words about a landmark best (relationship module), -1 when alone
    landmark_vote: list[np.ndarray] | None = None  # (N_c,) per sample: what that match added to the target logit


PER_PAIR: Final = {  # Scores field -> the model Output's optional per-pair tensor behind it
    "similarity": "y_sim",
    "attended": "attended",
    "attention": "attention",
    "landmark": "landmark",
    "landmark_vote": "landmark_vote",
}


def _numpy(t: torch.Tensor | None) -> np.ndarray | None:
    return None if t is None else (t.float() if t.is_floating_point() else t).cpu().numpy()


def pair_batches(
    samples: list[int], cands: Callable[[int], np.ndarray], max_pairs: int
) -> Iterator[tuple[np.ndarray, np.ndarray, list[int]]]:
    """The (sample, candidate) pairs of ``samples`` in order, in batches of at most ``max_pairs`` pairs (a
    sample's pairs stay together; one with more is a batch of its own): (pair samples, pair candidates, pairs
    per sample)."""
    k = 0
    while k < len(samples):
        ps, pc, bounds = [], [], []
        while k < len(samples) and (not ps or sum(bounds) + len(cands(samples[k])) <= max_pairs):
            c = cands(samples[k])
            ps.append(np.full(len(c), samples[k]))
            pc.append(c)
            bounds.append(len(c))
            k += 1
        yield np.concatenate(ps), np.concatenate(pc), bounds


def score_all(
    model: torch.nn.Module,
    fs: FeatureSet,
    *,
    device: str = "cpu",
    max_pairs: int = 4096,
    samples=None,
    drop_target: bool = False,
) -> Scores:
    """Likelihoods of all (instruction, candidate) pairs of ``samples`` (default: every sample), batched.
    ``drop_target``: each sample's scene without its target (a copy whose target is absent; samples without
    a target or without another candidate are left out), for the candidate sets' "none" calibration."""
    model.eval()
    liks: list[np.ndarray] = []
    srcs: list[np.ndarray | None] = []
    named: list[np.ndarray] = []
    per_pair: dict[str, list[np.ndarray]] = {f: [] for f in PER_PAIR}
    todo = [int(s) for s in (range(fs.n_samples) if samples is None else samples)]

    def cands(s: int) -> np.ndarray:
        c = fs.scene_candidates(s)
        return c[c != fs.sample_target[s]] if drop_target else c

    if drop_target:
        todo = [s for s in todo if fs.sample_target[s] >= 0 and len(cands(s))]
    with torch.inference_mode():
        for ps, pc, bounds in pair_batches(todo, cands, max_pairs):
            out = model(make_batch(fs, ps, pc, device=device))
            y, ysrc, ynamed = _numpy(out.y_targ), _numpy(out.y_src), _numpy(out.y_named_src)
            # a sample's pairs are consecutive, in candidate order: a pair's slot is its candidate index
            ys = {f: _numpy(getattr(out, o)) for f, o in PER_PAIR.items()}
            start = 0
            for n in bounds:
                liks.append(y[start : start + n])
                srcs.append(ysrc[start : start + n] if ysrc is not None else None)
                if ynamed is not None:
                    named.append(ynamed[start])
                for f, v in ys.items():
                    if v is not None:
                        per_pair[f].append(v[start : start + n])
                start += n
    complete = lambda xs: xs if len(xs) == len(liks) else None
    if fs.named_by_words is not None:  # the scene's own source names, not the head's source index
        named = [fs.named_by_words[s] for s in todo]
    return Scores(liks, srcs, named_source=complete(named), **{f: complete(v) for f, v in per_pair.items()})
