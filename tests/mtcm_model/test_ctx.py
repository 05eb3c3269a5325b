"""mtcm-ctx: only the scene can tell two identical cans apart; a neighbour moves mtcm-ctx's likelihood, not MTCM's."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from mtcm_model import DEMO, MTCMCtxConfig, TrainConfig, build_model
from mtcm_model.batch import Batch
from mtcm_model.configuration_ctx import NEAREST
from mtcm_model.modeling_ctx import SuperlativeModule, pair_geometry

D_TEXT, D_IMG = 8, 6
CAN, CUP, BALL = torch.eye(D_IMG)[0], torch.eye(D_IMG)[1], torch.eye(D_IMG)[2]


def _scenes(n: int, g: torch.Generator, text: torch.Tensor, rule: str = "near") -> tuple[Batch, torch.Tensor]:
    """n scenes of two identical red cans, a cup and a ball; "the red can next to the cup" (``rule``
    near) is the can nearer the cup, "the leftmost / rightmost red can" the can further left / right.
    Candidate order is random, so nothing but the geometry tells them apart."""
    imgs, rels, ys, pair_text, targets = [], [], [], [], []
    for u in range(n):
        pos = torch.rand(4, 2, generator=g) * 0.8
        feats = torch.stack([CAN, CAN, CUP, BALL])
        if rule == "near":
            near = int(torch.argmin(((pos[:2] - pos[2]) ** 2).sum(-1)))
        else:
            near = int(torch.argmin(pos[:2, 0]) if rule == "leftmost" else torch.argmax(pos[:2, 0]))
        perm = torch.randperm(4, generator=g)
        rel = torch.cat([pos, torch.full((4, 2), 0.1), torch.full((4, 1), 0.01)], dim=1)
        imgs.append(feats[perm])
        rels.append(rel[perm])
        target = int((perm == near).nonzero())
        ys.append((torch.arange(4) == target).long())
        pair_text.append(torch.full((4,), u))
        targets.append(target)
    batch = Batch(
        text_len=torch.full((n,), text.shape[0]),
        pair_text=torch.cat(pair_text),
        img=torch.cat(imgs),
        rel=torch.cat(rels),
        text=text.expand(n, -1, -1).clone(),
        y_targ=torch.cat(ys),
        y_src=torch.zeros(4 * n, dtype=torch.long),
    )
    return batch, torch.tensor(targets)


def _config(model: str):
    dims = dict(text_dim=D_TEXT, img_dim=D_IMG, rel_dim=5, n_sources=1)
    if model == "mtcm-ctx":
        return MTCMCtxConfig(
            d_model=32, n_layers=2, n_heads=2, ff_dim=64, dropout=0.0, neighbours=NEAREST, superlatives=True, **dims
        )
    small = dict(lstm_hidden=16, mlp_i=(32, 32), mlp_v=(32, 32), mlp_s=(16, 8), targ_hidden=32, dropout=0.0)
    return DEMO.model_config("mtcm").replace(**dims, **small)


def _top1(net, batch: Batch, targets: torch.Tensor) -> float:
    net.eval()
    with torch.no_grad():
        y = net(batch.without_labels()).y_targ.view(-1, 4)
    return float((y.argmax(1) == targets).float().mean())


def _train(model: str, steps: int = 150, rules: tuple[str, ...] = ("near",)):
    """A model trained on ``rules`` in turn, each with its own instruction (token features)."""
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(1)
    texts = [torch.randn(6, D_TEXT, generator=g) for _ in rules]  # "the red can next to the cup", ...
    net = build_model(_config(model))
    opts = net.configure_optimizers(TrainConfig(lr=3e-3, betas=(0.9, 0.999)))
    for step in range(steps):
        net.train()
        k = step % len(rules)
        net.training_step(net, _scenes(32, g, texts[k], rules[k])[0], opts)
    return net, g, texts[0] if len(rules) == 1 else texts


def test_only_the_context_model_finds_the_can_next_to_the_cup():
    ctx, g, text = _train("mtcm-ctx")
    test_batch, targets = _scenes(200, g, text)
    assert _top1(ctx, test_batch, targets) >= 0.9
    mtcm, _, _ = _train("mtcm")
    assert _top1(mtcm, test_batch, targets) <= 0.7  # the two cans look alike pair by pair: a coin toss


def test_the_context_model_tells_the_leftmost_can_from_the_rightmost():
    rules = ("leftmost", "rightmost")
    ctx, g, texts = _train("mtcm-ctx", steps=300, rules=rules)  # at 200, one thread's sums left "leftmost" at 0.4
    for text, rule in zip(texts, rules, strict=True):
        test_batch, targets = _scenes(200, g, text, rule)
        assert _top1(ctx, test_batch, targets) >= 0.9, rule


def test_superlative_counts_the_fitting_others_to_the_left():
    module = SuperlativeModule(2)
    with torch.no_grad():
        module.weights.bias.copy_(torch.tensor([-10.0, 0, 0, 0, 0, 0]))  # "leftmost": others to my left count against
    boxes = torch.tensor([[[0.5, 0, 0.1, 0.1], [0.1, 0, 0.1, 0.1], [0.3, 0, 0.1, 0.1], [0.0, 0, 0.1, 0.1]]])
    fit = torch.tensor([[1.0, 1.0, 0.0, 0.9]])  # the third does not fit the words; the fourth is padding
    pad = torch.tensor([[False, False, False, True]])
    score = module(torch.zeros(1, 2), fit, boxes, pad)[0]
    torch.testing.assert_close(score[:3], torch.tensor([-10.0, 0.0, -10.0]), atol=1e-3, rtol=0)


def _ordinal_scenes(n: int, g: torch.Generator, u: torch.Tensor, v: torch.Tensor):
    """Instructions of ten token features: nine that vary from one instruction to the next (the colour, the
    category, the verb) and one "leftmost" (u + v) or "rightmost" (u - v) somewhere among them; four
    candidates that all fit the words, the target at one end."""
    d = u.shape[0]
    x = 2 * torch.randn(n, 10, d, generator=g)
    left = torch.rand(n, generator=g) < 0.5
    x[torch.arange(n), torch.randint(0, 10, (n,), generator=g)] = u + torch.where(left[:, None], v, -v)
    boxes = torch.zeros(n, 4, 4)
    boxes[..., 0], boxes[..., 2:] = torch.rand(n, 4, generator=g), 0.05
    return x, boxes, torch.where(left, boxes[..., 0].argmin(1), boxes[..., 0].argmax(1))


def _superlative_top1(words: bool) -> float:
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    u, v = torch.randn(16, generator=g), torch.randn(16, generator=g)
    module = SuperlativeModule(16, words=words)
    opt = torch.optim.Adam(module.parameters(), lr=1e-2)

    def score(x: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
        n = x.shape[0]
        phrase = module.phrase(x, torch.zeros(n, 10, dtype=torch.bool), x.mean(1))
        return module(phrase, torch.ones(n, 4), boxes, torch.zeros(n, 4, dtype=torch.bool))

    for _ in range(300):
        x, boxes, target = _ordinal_scenes(64, g, u, v)
        loss = nn.functional.cross_entropy(score(x, boxes), target)
        opt.zero_grad()
        loss.backward()
        opt.step()
    x, boxes, target = _ordinal_scenes(500, g, u, v)
    with torch.no_grad():
        return float((score(x, boxes).argmax(1) == target).float().mean())


def test_superlative_words_start_as_the_mean_and_find_the_ordinal_among_the_other_words():
    x = torch.randn(2, 5, 8)
    tok_pad = torch.tensor([[False] * 5, [False, False, False, True, True]])
    mean = torch.stack([x[0].mean(0), x[1, :3].mean(0)])
    torch.testing.assert_close(
        SuperlativeModule(8, words=True).phrase(x, tok_pad, mean), mean[:, None].expand(-1, 6, -1)
    )
    # the mean dilutes "leftmost" among the other words; a learned word attention picks it out
    assert _superlative_top1(words=True) >= 0.9
    assert _superlative_top1(words=False) <= 0.85


def test_a_neighbour_changes_the_context_likelihood_and_not_mtcms():
    g = torch.Generator().manual_seed(2)
    text = torch.randn(6, D_TEXT, generator=g)
    batch, _ = _scenes(1, g, text)
    moved = Batch(**{**batch.__dict__, "rel": batch.rel.clone()})
    cup = int((batch.img[:, 1] == 1).nonzero())
    moved.rel[cup, :2] = 1.0 - moved.rel[cup, :2]  # the cup elsewhere; the cans untouched
    cans = (batch.img[:, 0] == 1).nonzero().flatten()
    for model, changes in (("mtcm-ctx", True), ("mtcm", False)):
        torch.manual_seed(0)
        net = build_model(_config(model)).eval()
        with torch.no_grad():
            before = net(batch.without_labels()).y_targ[cans]
            after = net(moved.without_labels()).y_targ[cans]
        assert (not torch.allclose(before, after)) == changes, model


def test_scores_do_not_depend_on_candidate_order_and_attention_points_at_another_candidate():
    g = torch.Generator().manual_seed(3)
    text = torch.randn(5, D_TEXT, generator=g)
    batch, _ = _scenes(3, g, text)
    torch.manual_seed(0)
    net = build_model(_config("mtcm-ctx")).eval()
    perm = torch.cat([torch.randperm(4, generator=g) + 4 * u for u in range(3)])
    shuffled = Batch(**{**batch.__dict__, "img": batch.img[perm], "rel": batch.rel[perm], "y_targ": None})
    with torch.no_grad():
        out = net(batch.without_labels())
        out_p = net(shuffled.without_labels())
    torch.testing.assert_close(out_p.y_targ, out.y_targ[perm], rtol=1e-5, atol=1e-6)
    slot = torch.arange(12) % 4
    assert ((out.attended >= 0) & (out.attended < 4) & (out.attended != slot)).all()
    assert ((out.attention > 0) & (out.attention <= 1)).all()
    torch.testing.assert_close(out.y_src.sum(-1), torch.ones(12))


def test_nearest_other_regions_and_scenes_with_fewer_candidates():
    # one scene of three regions on a line (0 - 1 - 2, 1 nearer 2), one of a lone region (padded to 3)
    rel = torch.tensor([[[0.0, 0, 0.1, 0.1], [0.3, 0, 0.1, 0.1], [0.45, 0, 0.1, 0.1]], [[0.5, 0.5, 0.1, 0.1]] * 3])
    pad = torch.tensor([[False, False, False], [False, True, True]])
    geometry, nearest, found = pair_geometry(rel, pad)
    assert nearest[0, :, 0].tolist() == [1, 2, 1] and nearest[0, :, 1].tolist() == [2, 0, 0]
    assert found[0, :, :2].all() and not found[0, :, 2].any() and not found[1, 0].any()
    assert geometry[0, 0, 1, 5] == 1 and geometry[0, 0, 2, 6] == 1  # 1st / 2nd nearest one-hot
    # the model scores a lone candidate and a two-candidate scene (fewer than NEAREST others)
    net = build_model(_config("mtcm-ctx")).eval()
    g = torch.Generator().manual_seed(4)
    batch = Batch(
        text_len=torch.tensor([3, 3]),
        pair_text=torch.tensor([0, 1, 1]),
        img=torch.randn(3, D_IMG, generator=g),
        rel=torch.rand(3, 5, generator=g),
        text=torch.randn(2, 3, D_TEXT, generator=g),
    )
    with torch.no_grad():
        out = net(batch)
    assert torch.isfinite(out.y_targ).all() and out.attended.tolist() == [-1, 2 - 1, 0]


def test_ctx_config_checks():
    with pytest.raises(ValueError, match="neighbours must be at most"):
        MTCMCtxConfig(neighbours=NEAREST + 1)
    with pytest.raises(ValueError, match="multiple of n_heads"):
        MTCMCtxConfig(d_model=30, n_heads=4)
    with pytest.raises(ValueError, match="superlative_words needs superlatives"):
        MTCMCtxConfig(superlatives=False, superlative_words=True)
    assert MTCMCtxConfig.from_dict(MTCMCtxConfig().to_dict()) == MTCMCtxConfig()
    assert DEMO.train_config("mtcm-ctx").negatives == "all"


def test_a_config_from_before_the_superlative_words_keeps_the_mean():
    cfg = _config("mtcm-ctx").to_dict()
    cfg.pop("superlative_words")  # as config.json files written before the option
    net = build_model(MTCMCtxConfig.from_dict(cfg))
    assert net.superlative is not None and net.superlative.word_attn is None
    assert build_model(_config("mtcm-ctx").replace(superlative_words=True)).superlative.word_attn is not None
