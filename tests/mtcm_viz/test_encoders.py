"""Real pretrained encoders, offline: EfficientNet-Lite0 sees a cat, MiniLM loads with no network."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from mtcm_viz.errors import UserError
from mtcm_viz.features.encoders import IMAGE_ENCODERS, EncoderSpec, build_vocab, word_tokens


def test_efficientnet_lite0_classifies_chelsea_as_a_cat():
    from PIL import Image
    from skimage import data

    enc = IMAGE_ENCODERS["efficientnet-lite0"]
    net = enc.build().eval()
    img = np.asarray(Image.fromarray(data.chelsea()).resize((enc.size, enc.size)), dtype=np.float32) / 255
    x = (torch.from_numpy(img).permute(2, 0, 1)[None] - torch.tensor(enc.mean).view(1, 3, 1, 1)) / torch.tensor(
        enc.std
    ).view(1, 3, 1, 1)
    with torch.inference_mode():
        top = int(net.classify(x).argmax())
        feat = net(x)
    assert 281 <= top <= 285  # ImageNet cat classes
    assert feat.shape == (1, 1280)


def test_minilm_loads_with_the_network_disabled(tmp_path):
    code = (
        "import socket\n"
        "def no_net(*a, **k): raise OSError('network disabled in this test')\n"
        "socket.socket.connect = no_net\nsocket.create_connection = no_net\n"
        "from mtcm_viz.features.cache import extract_text\n"
        "from mtcm_viz.features.encoders import EncoderSpec\n"
        "out = extract_text(['bring me the yelow botle', 'take the red can'], EncoderSpec())\n"
        "print(out[0].shape[1], out[0].shape[0] > 3, float(out[0].abs().sum()) > 0)\n"
    )
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_HOME": str(tmp_path / "hf"), "TRANSFORMERS_OFFLINE": "1"}
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.split() == ["384", "True", "True"]


def test_missing_weights_name_the_offline_default(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    monkeypatch.delenv("MTCM_VIZ_ALLOW_DOWNLOAD", raising=False)
    with pytest.raises(UserError, match="vgg16.*--image-encoder efficientnet-lite0"):
        IMAGE_ENCODERS["vgg16"].build()
    from mtcm_viz.features.encoders import load_text_encoder

    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf"))
    with pytest.raises(UserError, match="bert-large-uncased.*--text-encoder minilm"):
        load_text_encoder("bert-large-uncased")
    with pytest.raises(UserError, match="unknown image encoder"):
        EncoderSpec(image_encoder="resnet")


def test_word_level_tokens_and_unknowns():
    assert word_tokens("Take the topright object!") == ["take", "the", "topright", "object"]
    vocab = build_vocab(["take the can", "the cup"])
    assert vocab["<pad>"] == 0 and vocab["<unk>"] == 1 and "sprayer" not in vocab
