"""Text, vision and proprio encoders: shapes, caching, loading from a local folder, clear errors."""

from __future__ import annotations

import json

import pytest
import torch

from hyperpolicy.vla.encoders import (
    ConvEncoder,
    Dinov2Encoder,
    ImageAugment,
    ProprioTokenizer,
    TextEncoder,
    ViTEncoder,
    build_vision,
    normalize,
    resize,
)
from hyperpolicy.vla.errors import ModelFolderError

from .tiny_models import make_tiny_dinov2, make_tiny_t5

# ---- text -------------------------------------------------------------------------------------------


def test_text_tokens_padding_and_cache(tiny_text):
    enc = tiny_text
    enc.cache.clear()
    calls = []
    model = enc.model
    hook = model.register_forward_hook(lambda *a: calls.append(1))
    try:
        tokens, pad = enc.encode(["press the button", "open the door to the left", "press the button"])
        assert tokens.shape[0] == 3 and tokens.shape[2] == enc.dim == 16
        assert pad.dtype == torch.bool and pad.shape == tokens.shape[:2]
        n_short = int((~pad[0]).sum())
        assert n_short == 5  # [CLS] press the button [SEP]
        assert not pad[1].any() and pad[0, n_short:].all()
        assert (tokens[0, n_short:] == 0).all()
        torch.testing.assert_close(tokens[0], tokens[2])
        assert len(calls) == 1 and set(enc.cache) == {"press the button", "open the door to the left"}
        enc.encode(["open the door to the left"])
        assert len(calls) == 1  # served from the cache
        alone, _ = enc.encode(["press the button"])
        torch.testing.assert_close(alone[0], tokens[0, :n_short])
    finally:
        hook.remove()
    with pytest.raises(TypeError, match="list"):
        enc.encode("press the button")


def test_text_encoder_is_frozen(tiny_text):
    assert not any(p.requires_grad for p in tiny_text.model.parameters())
    tokens, _ = tiny_text.encode(["reach the goal"])
    assert not tokens.requires_grad


def test_tiny_t5_from_folder_equals_in_memory_model(tmp_path):
    model = make_tiny_t5(tmp_path / "t5")
    enc = TextEncoder(str(tmp_path / "t5"))
    assert type(enc.model).__name__ == "T5EncoderModel" and enc.dim == 16
    sentences = ["pick the puck and place it", "close the drawer"]
    tokens, pad = enc.encode(sentences)
    ids = enc.tokenizer(sentences, padding=True, return_tensors="pt")
    with torch.no_grad():
        ref = model(input_ids=ids["input_ids"], attention_mask=ids["attention_mask"]).last_hidden_state
    valid = ids["attention_mask"].bool()
    assert torch.equal(~pad, valid)
    torch.testing.assert_close(tokens[valid], ref[valid], atol=1e-6, rtol=1e-6)


def test_minilm_from_the_package():
    enc = TextEncoder("minilm")
    assert enc.dim == 384 and enc.folder.is_dir()
    tokens, pad = enc.encode(["Press the button.", "Open the door."])
    assert tokens.shape[0] == 2 and tokens.shape[2] == 384
    assert (~pad).sum(1).tolist() == [6, 6]  # [CLS] press the button . [SEP]
    assert not torch.allclose(tokens[0, 1:4], tokens[1, 1:4])


def test_missing_and_malformed_text_folders_name_the_folder(tmp_path):
    with pytest.raises(ModelFolderError, match="does not exist") as e:
        TextEncoder(str(tmp_path / "nope"))
    assert str(tmp_path / "nope") in str(e.value)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ModelFolderError, match="config.json is missing"):
        TextEncoder(str(empty))
    (empty / "config.json").write_text("{not json")
    with pytest.raises(ModelFolderError, match="not valid JSON"):
        TextEncoder(str(empty))
    (empty / "config.json").write_text(json.dumps({"hidden_size": 4}))
    with pytest.raises(ModelFolderError, match="model_type"):
        TextEncoder(str(empty))


def test_truncated_weights_and_missing_tokenizer(tmp_path):
    make_tiny_t5(tmp_path / "t5")
    weights = tmp_path / "t5" / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:200])
    with pytest.raises(ModelFolderError, match="could not load the model") as e:
        TextEncoder(str(tmp_path / "t5"))
    assert str(tmp_path / "t5") in str(e.value)
    make_tiny_t5(tmp_path / "t5b")
    for f in (tmp_path / "t5b").glob("tokenizer*"):
        f.unlink()
    with pytest.raises(ModelFolderError, match="tokenizer"):
        TextEncoder(str(tmp_path / "t5b"))


# ---- vision -----------------------------------------------------------------------------------------


def test_cnn_and_vit_shapes():
    images = torch.rand(2, 3, 48, 48)
    cnn = ConvEncoder(image_size=32, channels=(8, 16, 16))
    tokens, pooled = cnn(images)  # resized 48 -> 32, three stride-2 convs -> 4 x 4
    assert tokens.shape == (2, 16, 16) and cnn.num_tokens == 16 and cnn.dim == 16
    torch.testing.assert_close(pooled, tokens.mean(1))
    vit = ViTEncoder(image_size=32, patch=8, dim=16, layers=1, heads=2, mlp=32)
    tokens, cls = vit(images)
    assert tokens.shape == (2, 16, 16) and cls.shape == (2, 16) and vit.num_tokens == 16
    with pytest.raises(ValueError, match="multiple of patch"):
        ViTEncoder(image_size=30, patch=8)
    with pytest.raises(ValueError, match=r"\(B, 3, H, W\)"):
        cnn(torch.rand(2, 1, 32, 32))
    with pytest.raises(ValueError, match="unknown kind"):
        build_vision("resnet")
    with pytest.raises(ValueError, match="vision_dir"):
        build_vision("dinov2")


def test_dinov2_from_folder_equals_in_memory_model(tmp_path):
    model = make_tiny_dinov2(tmp_path / "dino")
    enc = Dinov2Encoder(tmp_path / "dino").eval()
    assert enc.image_size == 28 and enc.num_tokens == 16 and enc.dim == 16
    images = torch.rand(2, 3, 28, 28)
    tokens, cls = enc(images)
    with torch.no_grad():
        ref = model(pixel_values=normalize(images, (0.485, 0.456, 0.406), (0.229, 0.224, 0.225))).last_hidden_state
    torch.testing.assert_close(cls, ref[:, 0], atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(tokens, ref[:, 1:], atol=1e-6, rtol=1e-6)
    assert any(p.requires_grad for p in enc.parameters())  # fine-tunable unless the policy freezes it
    with pytest.raises(ModelFolderError, match="does not exist"):
        Dinov2Encoder(tmp_path / "missing")
    make_tiny_t5(tmp_path / "t5")
    with pytest.raises(ValueError, match="expected 'dinov2'"):
        Dinov2Encoder(tmp_path / "t5")
    (tmp_path / "dino" / "model.safetensors").write_bytes(b"\x00" * 10)
    with pytest.raises(ModelFolderError, match="could not load"):
        Dinov2Encoder(tmp_path / "dino")


def test_resize_and_normalize():
    x = torch.rand(2, 3, 16, 16)
    assert resize(x, 16) is x
    assert resize(x, 8).shape == (2, 3, 8, 8)
    torch.testing.assert_close(resize(torch.full((1, 3, 16, 16), 0.25), 8), torch.full((1, 3, 8, 8), 0.25))
    y = normalize(x, (0.5, 0.5, 0.5), (0.25, 0.25, 0.25))
    torch.testing.assert_close(y, (x - 0.5) / 0.25)


def test_augment_is_identity_in_eval_and_a_shift_in_training():
    torch.manual_seed(0)
    x = torch.rand(4, 3, 12, 12)
    aug = ImageAugment(shift=2, brightness=0, contrast=0, saturation=0)
    assert aug.eval()(x) is x
    aug.train()
    y = aug(x)
    assert y.shape == x.shape
    padded = torch.nn.functional.pad(x, (2, 2, 2, 2), mode="replicate")
    for i in range(4):  # every output is some 12 x 12 window of the padded image
        windows = [(dy, dx) for dy in range(5) for dx in range(5)
                   if torch.equal(padded[i, :, dy: dy + 12, dx: dx + 12], y[i])]
        assert windows
    assert any(not torch.equal(y[i], x[i]) for i in range(4))


def test_colour_jitter_and_crop_stay_in_range():
    torch.manual_seed(1)
    x = torch.rand(3, 3, 16, 16)
    aug = ImageAugment(shift=0, crop_scale=0.7, brightness=0.5, contrast=0.5, saturation=0.5).train()
    y = aug(x)
    assert y.shape == x.shape and y.min() >= 0 and y.max() <= 1 and not torch.allclose(y, x)
    grey = x.mean(1, keepdim=True).expand(-1, 3, -1, -1).contiguous()
    sat = ImageAugment(shift=0, brightness=0, contrast=0, saturation=0.9).train()(grey)
    torch.testing.assert_close(sat, grey, atol=1e-6, rtol=0)  # saturation leaves greys grey
    with pytest.raises(ValueError, match="crop_scale"):
        ImageAugment(crop_scale=0.0)


def test_proprio_token():
    tok = ProprioTokenizer(4, 8)
    out = tok(torch.randn(5, 4))
    assert out.shape == (5, 1, 8)
