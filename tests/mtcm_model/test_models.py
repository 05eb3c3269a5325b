"""Shapes, losses and learning of MTCM, MTCM-GAN and Classic on small random batches."""

from __future__ import annotations

import pytest
import torch

from mtcm_model import DEMO, PAPER, MTCMConfig, build_model


def _batch(cfg: MTCMConfig, n_text=6, pairs_per_text=3, seed=0, word=False):
    g = torch.Generator().manual_seed(seed)
    P = n_text * pairs_per_text
    b = {"text_len": torch.randint(2, 9, (n_text,), generator=g),
         "pair_text": torch.arange(n_text).repeat_interleave(pairs_per_text),
         "img": torch.randn(P, cfg.img_dim, generator=g), "rel": torch.rand(P, cfg.rel_dim, generator=g),
         "y_targ": torch.tensor([1, 0, 0] * n_text)[:P], "y_src": torch.randint(0, cfg.n_sources, (P,), generator=g)}
    if word:
        b["tokens"] = torch.randint(1, cfg.vocab_size, (n_text, 8), generator=g)
    else:
        b["text"] = torch.randn(n_text, 8, cfg.text_dim, generator=g)
    b["triplets"] = torch.stack([torch.arange(0, P, 3), torch.arange(1, P, 3), torch.arange(2, P, 3)], 1)
    return b


SMALL = DEMO.replace(text_dim=12, img_dim=20, lstm_hidden=16, mlp_i=(32, 32), mlp_v=(32, 32), mlp_s=(32, 8),
                     targ_hidden=32, g_hidden=(16, 16), d_hidden=(16, 32), dropout=0.0)


@pytest.mark.parametrize("model", ["mtcm", "mtcm-gan", "classic"])
def test_shapes_and_losses(model):
    cfg = SMALL.replace(model=model)
    net = build_model(cfg)
    b = _batch(cfg)
    out = net(b)
    assert out.y_targ.shape == (18,) and ((out.y_targ >= 0) & (out.y_targ <= 1)).all()
    assert out.y_src.shape == (18, 4)
    torch.testing.assert_close(out.y_src.sum(-1), torch.ones(18))
    assert out.loss.ndim == 0 and torch.isfinite(out.loss)
    net.eval()
    unlabeled = {k: v for k, v in b.items() if k not in ("y_targ", "y_src", "triplets")}
    assert net(unlabeled).loss is None


def test_no_source_head_ablation():
    net = build_model(SMALL.replace(source_head=False))
    out = net(_batch(SMALL))
    assert out.y_src is None and "J_src" not in out.losses


def test_mtcm_loss_is_lambda_weighted_sum():
    cfg = SMALL.replace(lambda1=1.0, lambda2=0.7)
    out = build_model(cfg)(_batch(cfg))
    assert out.losses["loss"] == pytest.approx(out.losses["J_targ"] + 0.7 * out.losses["J_src"], rel=1e-5)


def test_gan_generator_input_follows_conditioning():
    cond = build_model(PAPER.replace(model="mtcm-gan"))
    uncond = build_model(PAPER.replace(model="mtcm-gan", conditioning=False))
    assert cond.G.net[0][0].in_features == 1124  # (z, o_V): 100 + 1024, paper §V-A
    assert uncond.G.net[0][0].in_features == 100
    assert cond.G.net[-2].out_features == 2048  # dim(o_I) + dim(o_V)
    o_V = torch.randn(5, 1024)
    cond.eval()
    assert cond.G(o_V).abs().max() <= 1  # tanh output


@pytest.mark.parametrize("model, word", [("mtcm", False), ("mtcm-gan", False), ("classic", True)])
def test_a_few_steps_lower_the_loss(model, word):
    torch.manual_seed(0)
    cfg = SMALL.replace(model=model, text_mode="word" if word else "subword", vocab_size=30)
    net = build_model(cfg)
    b = _batch(cfg, word=word)
    key = {"mtcm": "J_targ", "mtcm-gan": "J_targ", "classic": "J_sim"}[model]
    params = net.d_parameters() if model == "mtcm-gan" else net.parameters()
    opt = torch.optim.Adam(params, lr=3e-3)
    first = None
    for _ in range(40):
        opt.zero_grad()
        out = net(b)
        out.loss.backward()
        opt.step()
        first = first if first is not None else out.losses[key]
    assert out.losses[key] < 0.5 * first


def test_config_rejects_impossible_values():
    with pytest.raises(ValueError, match="lstm_layers must be an integer >= 1, got 0"):
        MTCMConfig(lstm_layers=0)
    with pytest.raises(ValueError, match="model must be one of"):
        MTCMConfig(model="bert")
    with pytest.raises(ValueError, match="betas must be two values"):
        MTCMConfig(betas=(1.2, 0.9))
    with pytest.raises(ValueError, match="mlp_i must be a non-empty list"):
        MTCMConfig(mlp_i=())
    with pytest.raises(ValueError, match="classic needs equal output widths"):
        MTCMConfig(model="classic", mlp_i=(8,), mlp_v=(16,))


def test_paper_preset_is_table_one():
    p = PAPER
    assert (p.lstm_layers, p.lstm_hidden) == (3, 1024)
    assert p.mlp_i == p.mlp_v == (1024, 1024, 1024) and p.mlp_s == (1024, 128)
    assert (p.lambda1, p.lambda2, p.lr, p.betas, p.batch_size) == (1.0, 0.7, 2e-5, (0.99, 0.9), 128)
    assert (p.g_hidden, p.d_hidden, p.gan_lambda, p.gan_lr, p.gan_betas, p.gan_batch_size) == (
        (100,) * 4, (100, 200, 400, 1000), 0.2, 2e-4, (0.5, 0.9), 64)
