"""From a split and its features to model batches of (instruction, candidate) pairs."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from mtcm_viz.data.schema import Dataset
from mtcm_viz.features.cache import Features
from mtcm_viz.features.encoders import word_tokens

SRC_REL_DIM = 4  # candidate box relative to its source box, for source_context


@dataclass
class FeatureSet:
    """Everything a model needs from a split, as tensors indexed by sample and global candidate."""

    text: list[torch.Tensor]  # per sample: (T, D) features, or (T,) word / sub-word token ids
    text_kind: str  # "features" | "word" (word ids) | "subword" (sub-word ids, fine-tuning)
    sample_scene: np.ndarray  # (n_samples,) scene index
    sample_target: np.ndarray  # (n_samples,) global candidate index, -1 when absent
    sample_source: np.ndarray  # (n_samples,) source index of the target, -1 when absent
    cand_offset: np.ndarray  # (n_scenes + 1,)
    img: torch.Tensor  # (N_cand, D_img) (with the source crop's features when source_context)
    rel: torch.Tensor  # (N_cand, R)
    n_sources: int

    @property
    def n_samples(self) -> int:
        return len(self.text)

    def scene_candidates(self, s: int) -> np.ndarray:
        k = self.sample_scene[s]
        return np.arange(self.cand_offset[k], self.cand_offset[k + 1])


def build_feature_set(ds: Dataset, feats: Features, *, source_context: bool = False,
                      vocab: dict[str, int] | None = None, max_tokens: int = 64,
                      tokenizer=None) -> FeatureSet:
    """With ``vocab``: word ids; with ``tokenizer`` (fine-tuning): sub-word ids; else cached features."""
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
    if vocab is not None:
        unk = vocab["<unk>"]
        text = [torch.tensor([vocab.get(w, unk) for w in word_tokens(s.instruction)][:max_tokens] or [unk])
                for s in ds.samples]
        kind = "word"
    elif tokenizer is not None:
        enc = tokenizer([s.instruction for s in ds.samples], truncation=True, max_length=max_tokens)
        text = [torch.tensor(ids, dtype=torch.long) for ids in enc["input_ids"]]
        kind = "subword"
    else:
        kind = "features"
        assert feats.text is not None
        text = feats.text
    scenes = np.array([scene_index[id(s.scene)] for s in ds.samples], dtype=np.int64)
    targets = np.array([-1 if s.target is None else int(feats.cand_offset[scenes[i]]) + s.target
                        for i, s in enumerate(ds.samples)], dtype=np.int64)
    sources = np.array([-1 if s.target_source is None else s.target_source for s in ds.samples], dtype=np.int64)
    return FeatureSet(text, kind, scenes, targets, sources, feats.cand_offset, img,
                      torch.from_numpy(np.concatenate(rels)), max(len(sc.sources) for sc in ds.scenes))


def make_batch(fs: FeatureSet, pair_sample: np.ndarray, pair_cand: np.ndarray, *,
               y_targ: np.ndarray | None = None, y_src: np.ndarray | None = None,
               triplets: np.ndarray | None = None, device: str | torch.device = "cpu") -> dict[str, torch.Tensor]:
    """A batch of pairs (sample, candidate); each distinct instruction is encoded once."""
    uniq, pair_text = np.unique(pair_sample, return_inverse=True)
    seqs = [fs.text[s] for s in uniq]
    lens = torch.tensor([len(t) for t in seqs])
    padded = torch.nn.utils.rnn.pad_sequence(seqs, batch_first=True)  # (U, T[, D])
    cand = torch.from_numpy(np.asarray(pair_cand, dtype=np.int64))
    key = {"features": "text", "word": "tokens", "subword": "input_ids"}[fs.text_kind]
    batch = {key: padded, "text_len": lens,
             "pair_text": torch.from_numpy(pair_text.astype(np.int64)),
             "img": fs.img[cand], "rel": fs.rel[cand]}
    if fs.text_kind == "subword":  # pad id 0 is masked out
        batch["attention_mask"] = (torch.arange(padded.shape[1])[None] < lens[:, None]).long()
    if y_targ is not None:
        batch["y_targ"] = torch.from_numpy(np.asarray(y_targ, dtype=np.int64))
    if y_src is not None:
        batch["y_src"] = torch.from_numpy(np.asarray(y_src, dtype=np.int64))
    if triplets is not None:
        batch["triplets"] = torch.from_numpy(np.asarray(triplets, dtype=np.int64))
    return {k: v.to(device) for k, v in batch.items()}


def training_pairs(fs: FeatureSet, samples: np.ndarray, gamma: int, rng: np.random.Generator,
                   *, classic: bool = False):
    """Correct pairs (i, i) and gamma incorrect pairs (i, j), j a random other candidate of the image.

    Samples without a target give gamma + 1 incorrect pairs. For Classic, also (k, i): the
    instruction of another candidate k of the same image with candidate i, and the triplets.
    Returns (pair_sample, pair_cand, y_targ, y_src, triplets or None).
    """
    ps, pc, yt, ys, trip = [], [], [], [], []
    by_scene: dict[int, list[int]] = {}
    if classic:
        for s in range(fs.n_samples):
            if fs.sample_target[s] >= 0:
                by_scene.setdefault(int(fs.sample_scene[s]), []).append(s)
    for s in samples:
        cands = fs.scene_candidates(s)
        t = fs.sample_target[s]
        src = fs.sample_source[s]
        others = cands[cands != t]
        if t >= 0:
            pos = len(ps)
            ps.append(s), pc.append(t), yt.append(1), ys.append(src)
        if len(others) == 0:
            continue
        n_neg = gamma if t >= 0 else gamma + 1
        if classic and t < 0:
            continue
        for j in rng.choice(others, size=n_neg, replace=len(others) < n_neg):
            neg = len(ps)
            ps.append(s), pc.append(j), yt.append(0), ys.append(src)
            if classic:
                mates = [m for m in by_scene.get(int(fs.sample_scene[s]), []) if fs.sample_target[m] != t]
                k = -1
                if mates:
                    k = len(ps)
                    ps.append(int(rng.choice(mates))), pc.append(t), yt.append(0), ys.append(-1)
                trip.append((pos, neg, k))
    return (np.asarray(ps), np.asarray(pc), np.asarray(yt), np.asarray(ys),
            np.asarray(trip, dtype=np.int64).reshape(-1, 3) if classic else None)
