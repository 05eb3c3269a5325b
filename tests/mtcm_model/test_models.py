"""Shapes, losses and learning of MTCM, MTCM-GAN and Classic on small random batches; the configs."""

from __future__ import annotations

import pytest
import torch

from mtcm_model import DEMO, PAPER, ClassicConfig, MTCMConfig, MTCMGANConfig, TrainConfig, build_model, config_class
from mtcm_model.batch import Batch


def _batch(cfg, n_text=6, pairs_per_text=3, seed=0, word=False) -> Batch:
    m = cfg.backbone_config
    g = torch.Generator().manual_seed(seed)
    P = n_text * pairs_per_text
    b = Batch(
        text_len=torch.randint(2, 9, (n_text,), generator=g),
        pair_text=torch.arange(n_text).repeat_interleave(pairs_per_text),
        img=torch.randn(P, m.img_dim, generator=g),
        rel=torch.rand(P, m.rel_dim, generator=g),
        y_targ=torch.tensor([1, 0, 0] * n_text)[:P],
        y_src=torch.randint(0, m.n_sources, (P,), generator=g),
        triplets=torch.stack([torch.arange(0, P, 3), torch.arange(1, P, 3), torch.arange(2, P, 3)], 1),
    )
    if word:
        b.tokens = torch.randint(1, m.vocab_size, (n_text, 8), generator=g)
    else:
        b.text = torch.randn(n_text, 8, m.text_dim, generator=g)
    return b


SMALL_ARCH = dict(
    text_dim=12, img_dim=20, lstm_hidden=16, mlp_i=(32, 32), mlp_v=(32, 32), mlp_s=(32, 8), targ_hidden=32, dropout=0.0
)
SMALL = {
    "mtcm": DEMO.model_config("mtcm").replace(**SMALL_ARCH),
    "mtcm-gan": DEMO.model_config("mtcm-gan").replace(g_hidden=(16, 16), d_hidden=(16, 32), **SMALL_ARCH),
    "classic": DEMO.model_config("classic").replace(**SMALL_ARCH),
}


@pytest.mark.parametrize("model", ["mtcm", "mtcm-gan", "classic"])
def test_shapes_and_losses(model):
    cfg = SMALL[model]
    net = build_model(cfg)
    b = _batch(cfg)
    out = net(b)
    assert out.y_targ.shape == (18,) and ((out.y_targ >= 0) & (out.y_targ <= 1)).all()
    assert out.y_src.shape == (18, 4)
    assert out.y_sim.shape == (18,) and (out.y_sim.abs() <= 1 + 1e-5).all()  # cos(o_I, o_V), similarity matching

    torch.testing.assert_close(out.y_src.sum(-1), torch.ones(18))
    assert out.loss.ndim == 0 and torch.isfinite(out.loss)
    assert all(isinstance(v, torch.Tensor) and v.ndim == 0 and not v.requires_grad for v in out.losses.values())
    net.eval()
    assert net(b.without_labels()).loss is None


def test_no_source_head_ablation():
    net = build_model(SMALL["mtcm"].replace(source_head=False))
    out = net(_batch(SMALL["mtcm"]))
    assert out.y_src is None and "J_src" not in out.losses


def test_mtcm_loss_is_lambda_weighted_sum():
    cfg = SMALL["mtcm"].replace(lambda1=1.0, lambda2=0.7, lambda_list=0.0, named_source=False)  # the paper's J_MTCM
    out = build_model(cfg)(_batch(cfg))
    assert float(out.losses["loss"]) == pytest.approx(float(out.losses["J_targ"] + 0.7 * out.losses["J_src"]), rel=1e-5)


def test_gan_generator_input_follows_conditioning():
    cond = build_model(PAPER.model_config("mtcm-gan"))
    uncond = build_model(PAPER.model_config("mtcm-gan").replace(conditioning=False))
    assert cond.G.net[0][0].in_features == 1124  # (z, o_V): 100 + 1024, paper §V-A
    assert uncond.G.net[0][0].in_features == 100
    assert cond.G.net[-2].out_features == 2048  # dim(o_I) + dim(o_V)
    o_V = torch.randn(5, 1024)
    cond.eval()
    assert cond.G(o_V).abs().max() <= 1  # tanh output


def test_gan_composes_an_mtcm_and_owns_its_phases():
    gan = build_model(SMALL["mtcm-gan"])
    assert type(gan.mtcm).__name__ == "MTCM" and gan.mtcm.cfg == SMALL["mtcm-gan"].mtcm
    opts = gan.configure_optimizers(TrainConfig(lr=1e-3, gan_lr=2e-3))
    assert set(opts) == {"d", "g"}
    d_params = {id(p) for g in opts["d"].param_groups for p in g["params"]}
    assert d_params == {id(p) for p in [*gan.mtcm.parameters(), *gan.D.parameters()]}
    assert [g["lr"] for g in opts["d"].param_groups] == [1e-3, 2e-3]
    assert {id(p) for p in opts["g"].param_groups[0]["params"]} == {id(p) for p in gan.G.parameters()}
    g_before = [p.detach().clone() for p in gan.G.parameters()]
    losses = gan.training_step(gan, _batch(SMALL["mtcm-gan"]), opts)
    assert {"J_S", "J_targ", "J_mtcm", "J_src", "loss", "J_G"} <= set(losses)
    assert any(not torch.equal(a, b) for a, b in zip(g_before, gan.G.parameters()))  # the G phase stepped G


@pytest.mark.parametrize("model, word", [("mtcm", False), ("mtcm-gan", False), ("classic", True)])
def test_a_few_steps_lower_the_loss(model, word):
    torch.manual_seed(0)
    cfg = SMALL[model].replace(text_mode="word" if word else "subword", vocab_size=30)
    net = build_model(cfg)
    b = _batch(cfg, word=word)
    key = {"mtcm": "J_targ", "mtcm-gan": "J_targ", "classic": "J_sim"}[model]
    opts = net.configure_optimizers(TrainConfig(lr=3e-3, gan_lr=3e-3))
    first = None
    for _ in range(40):
        losses = net.training_step(net, b, opts)
        first = first if first is not None else float(losses[key])
    assert float(losses[key]) < 0.5 * first


def test_config_rejects_impossible_values():
    with pytest.raises(ValueError, match=r"lstm_layers must be an integer in \[1, 64\], got 0"):
        MTCMConfig(lstm_layers=0)
    with pytest.raises(ValueError, match="model must be one of"):
        config_class("bert")
    for bad in (-1, 17, True, 2.0):  # levels per channel of the colour histogram
        with pytest.raises(ValueError, match=r"colour_bins must be an integer in \[0, 16\]"):
            MTCMConfig(colour_bins=bad)
    with pytest.raises(ValueError, match="betas must be two values"):
        TrainConfig(betas=(1.2, 0.9))
    with pytest.raises(ValueError, match="mlp_i must be a list of 1 to 64 widths"):
        MTCMConfig(mlp_i=())
    with pytest.raises(ValueError, match="classic needs equal output widths"):
        ClassicConfig(mlp_i=(8,), mlp_v=(16,))
    with pytest.raises(ValueError, match="mtcm has no field.*conditioning"):
        MTCMConfig().replace(conditioning=False)


def test_gan_config_routes_mtcm_fields_and_round_trips():
    cfg = MTCMGANConfig().replace(lstm_hidden=64, z_dim=8)
    assert cfg.mtcm.lstm_hidden == 64 and cfg.z_dim == 8 and cfg.backbone_config is cfg.mtcm
    assert MTCMGANConfig.from_dict(cfg.to_dict()) == cfg
    assert ClassicConfig.from_dict(ClassicConfig(margin=0.3).to_dict()).margin == 0.3


def test_paper_preset_is_table_one():
    m, t = PAPER.model_config("mtcm"), PAPER.train_config("mtcm")
    assert (m.lstm_layers, m.lstm_hidden) == (3, 1024)
    assert m.mlp_i == m.mlp_v == (1024, 1024, 1024) and m.mlp_s == (1024, 128)
    assert (m.lambda1, m.lambda2, t.lr, t.betas, t.batch_size) == (1.0, 0.7, 2e-5, (0.99, 0.9), 128)
    g, tg = PAPER.model_config("mtcm-gan"), PAPER.train_config("mtcm-gan")
    assert (g.g_hidden, g.d_hidden, g.gan_lambda, tg.gan_lr, tg.gan_betas, tg.batch_size) == (
        (100,) * 4,
        (100, 200, 400, 1000),
        0.2,
        2e-4,
        (0.5, 0.9),
        64,
    )
    assert g.mtcm == m and PAPER.model_config("classic").mlp_i == m.mlp_i
    assert (m.fusion, m.lambda_list, t.negatives) == ("concat", 0.0, "random")  # the paper's recipe, not ours
    d, td = DEMO.model_config("mtcm"), DEMO.train_config("mtcm")
    assert (d.fusion, d.lambda_list, td.negatives) == ("product", 1.0, "all")  # what a plain `train` gets


def test_listwise_loss_is_the_targets_cross_entropy_among_its_candidates():
    from mtcm_model.modeling_common import listwise_loss

    s = torch.tensor([2.0, 0.0, 1.0, 5.0, 1.0])
    b = Batch(
        text_len=torch.tensor([1, 1]),
        pair_text=torch.tensor([0, 0, 0, 1, 1]),
        img=torch.zeros(5, 1),
        rel=torch.zeros(5, 1),
        y_targ=torch.tensor([1, 0, 0, 0, 1]),
    )
    expect = (torch.logsumexp(s[:3], 0) - s[0] + torch.logsumexp(s[3:], 0) - s[4]) / 2
    assert float(listwise_loss(s, b)) == pytest.approx(float(expect))
    cfg = SMALL["mtcm"].replace(lambda_list=0.5)
    out = build_model(cfg)(_batch(cfg))
    assert float(out.losses["loss"]) == pytest.approx(
        float(out.losses["J_targ"] + 0.5 * out.losses["J_list"] + 0.7 * (out.losses["J_src"] + out.losses["J_named"])),
        rel=1e-5,
    )
    paper = SMALL["mtcm"].replace(lambda_list=0.0)
    assert "J_list" not in build_model(paper)(_batch(paper)).losses  # the paper's J_MTCM


def test_listwise_none_option_is_chosen_by_instructions_without_a_target():
    from mtcm_model.modeling_common import listwise_loss

    s = torch.tensor([2.0, 0.0, 1.0, -1.0, -3.0], requires_grad=True)
    b = Batch(
        text_len=torch.tensor([1, 1]),
        pair_text=torch.tensor([0, 0, 0, 1, 1]),
        img=torch.zeros(5, 1),
        rel=torch.zeros(5, 1),
        y_targ=torch.tensor([1, 0, 0, 0, 0]),  # instruction 1 has no target (absent, or a copy without it)
    )
    with_target = torch.logsumexp(torch.cat([s[:3], torch.zeros(1)]), 0) - s[0]
    absent = torch.logsumexp(torch.cat([s[3:], torch.zeros(1)]), 0) - 0.0
    loss = listwise_loss(s, b, none=True)
    assert float(loss.detach()) == pytest.approx(float((with_target + absent).detach() / 2))
    loss.backward()
    assert (s.grad[3:] > 0).all()  # "none" fits: descending the loss lowers every candidate of the absent one
    d = s.detach()
    assert float(listwise_loss(d, b)) == pytest.approx(float(torch.logsumexp(d[:3], 0) - d[0]))  # without "none"
    assert DEMO.model_config("mtcm").list_none and not PAPER.model_config("mtcm").list_none
    assert DEMO.train_config("mtcm").absent_copies > 0 and PAPER.train_config("mtcm").absent_copies == 0
    with pytest.raises(ValueError, match="absent_copies"):
        TrainConfig(absent_copies=1.5)


@pytest.mark.parametrize("model", ["mtcm", "mtcm-gan", "classic"])
def test_named_source_reads_the_words_alone(model):
    cfg = SMALL[model]
    net = build_model(cfg.replace(named_source=True))
    b = _batch(cfg)
    out = net(b)
    assert "J_named" in out.losses and out.y_named_src.shape == (18, 4)
    net.eval()
    with torch.no_grad():
        a = net(b.without_labels()).y_named_src
        moved = Batch(**{**b.without_labels().__dict__, "img": torch.randn_like(b.img), "rel": torch.rand_like(b.rel)})
        c = net(moved).y_named_src
    torch.testing.assert_close(a, c)  # the candidates do not change what the words name
    torch.testing.assert_close(a[0], a[2])  # the same for every pair of an instruction


def test_gan_stabilisers_spectral_norm_label_smoothing_and_ttur():
    from torch.nn.utils import parametrize

    cfg = SMALL["mtcm-gan"].replace(spectral_norm=True, real_label=0.9)
    gan = build_model(cfg)
    assert not any(isinstance(m, torch.nn.BatchNorm1d) for m in gan.D.modules())  # SN replaces BN in D
    linears = [m for m in gan.D.modules() if isinstance(m, torch.nn.Linear)]
    assert linears and all(parametrize.is_parametrized(m, "weight") for m in linears)
    opts = gan.configure_optimizers(TrainConfig(gan_lr=4e-4, g_lr=1e-4))
    assert opts["g"].param_groups[0]["lr"] == 1e-4 and opts["d"].param_groups[1]["lr"] == 4e-4
    assert (
        build_model(SMALL["mtcm-gan"]).configure_optimizers(TrainConfig(gan_lr=4e-4))["g"].param_groups[0]["lr"] == 4e-4
    )  # without g_lr, G shares gan_lr (Table I)
    b = _batch(cfg)
    for _ in range(20):  # power iteration runs once a training forward: the spectral norms approach 1
        losses = gan.training_step(gan, b, opts)
    assert all(torch.isfinite(v) for v in losses.values())
    for m in linears:
        assert float(torch.linalg.matrix_norm(m.weight.detach(), ord=2)) == pytest.approx(1.0, abs=0.1)
    assert 0 <= float(losses["discriminator/real_accuracy"]) <= 1
    state = gan.state_dict()  # parametrised weights save and load as tensors (safetensors-friendly)
    again = build_model(cfg)
    again.load_state_dict(state)
    gan.eval()
    again.eval()
    with torch.no_grad():
        torch.testing.assert_close(gan(b.without_labels()).y_targ, again(b.without_labels()).y_targ)
    with pytest.raises(ValueError, match="real_label"):
        cfg.replace(real_label=0.4)
    with pytest.raises(ValueError, match="g_lr"):
        TrainConfig(g_lr=0.0)


def test_gan_d_fusion_product_gives_d_the_match_of_the_two_halves():
    cfg = SMALL["mtcm-gan"].replace(d_fusion="product")
    gan = build_model(cfg)
    assert gan.D.body[0].in_features == cfg.o_dim + cfg.mtcm.mlp_v[-1]  # (o_I, o_V, o_I * o_V)
    losses = gan.training_step(gan, _batch(cfg), gan.configure_optimizers(TrainConfig()))
    assert all(torch.isfinite(v) for v in losses.values())
    with pytest.raises(ValueError, match="d_fusion"):
        cfg.replace(d_fusion="sum")
    assert PAPER.model_config("mtcm-gan").d_fusion == "concat"  # Table I's D takes the pair as it is


def test_gan_d_trains_mtcm_off_keeps_d_gradients_out_of_the_mtcm_part():
    """With ``d_trains_mtcm`` off, J_D moves D only: with the MTCM part's own losses off, it gets no gradient."""

    def mtcm_grad(cfg) -> float:
        gan = build_model(cfg)
        gan(_batch(cfg)).loss.backward()
        return sum(float(p.grad.abs().sum()) for p in gan.mtcm.parameters() if p.grad is not None)

    cfg = SMALL["mtcm-gan"].replace(lambda1=0.0, lambda2=0.0, lambda_list=0.0, source_head=False)
    assert cfg.d_trains_mtcm and PAPER.model_config("mtcm-gan").d_trains_mtcm  # the paper's J_D
    assert mtcm_grad(cfg) > 0
    assert mtcm_grad(cfg.replace(d_trains_mtcm=False)) == 0
    with pytest.raises(ValueError, match="d_trains_mtcm"):
        cfg.replace(d_trains_mtcm="no")


def test_a_fine_tuned_text_encoder_learns_at_its_own_rate():
    """``text_lr`` reaches the attached encoder's parameters in every model's optimiser; the rest keep ``lr``."""
    from torch import nn

    train = TrainConfig(lr=1e-3, text_lr=2e-5)
    configs = {**SMALL, "mtcm-ctx": DEMO.model_config("mtcm-ctx").replace(text_dim=12, img_dim=20, d_model=16)}
    for name in ("mtcm", "classic", "mtcm-ctx", "mtcm-gan"):
        model = build_model(configs[name])
        bert = nn.Linear(3, 3)
        model.attach_text_encoder(bert)
        opt = next(iter(model.configure_optimizers(train).values()))
        rate = {id(p): g["lr"] for g in opt.param_groups for p in g["params"]}
        assert {rate[id(p)] for p in bert.parameters()} == {2e-5}, name
        part = model.mtcm if name == "mtcm-gan" else model  # MTCM-GAN's D and G keep gan_lr
        others = [p for n, p in part.named_parameters() if "bert" not in n]
        assert others and {rate[id(p)] for p in others} == {1e-3}, name
    assert TrainConfig().text_lr == 2e-5  # Table I's rate for the fine-tuned encoder
    with pytest.raises(ValueError, match="text_lr"):
        TrainConfig(text_lr=0.0)
