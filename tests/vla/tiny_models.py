"""Tiny models the VLA tests make themselves: a word-level tokenizer, a tiny random BERT and a tiny random
T5 encoder saved with ``save_pretrained``, and a tiny random DINOv2 (helpers; fixtures in conftest.py)."""

from __future__ import annotations

import os
from pathlib import Path

import torch

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # the loaders pass local_files_only anyway

WORDS = ["press", "the", "button", "open", "door", "drawer", "close", "window", "push", "puck", "pick", "place",
         "reach", "goal", "peg", "insert", "side", "a", "an", "to", "it", "from", "top", "down", "up", "left", "right",
         "grab", "put", "move"]


def save_word_tokenizer(folder: Path, t5: bool = False) -> int:
    """A lower-casing word-level fast tokenizer over ``WORDS`` saved in ``folder``; returns the vocab size."""
    from tokenizers import Tokenizer, normalizers, pre_tokenizers, processors
    from tokenizers.models import WordLevel
    from transformers import PreTrainedTokenizerFast

    special = ["<pad>", "<unk>", "</s>"] if t5 else ["[PAD]", "[UNK]", "[CLS]", "[SEP]"]
    vocab = {w: i for i, w in enumerate(special + sorted(set(WORDS)))}
    tok = Tokenizer(WordLevel(vocab, unk_token=special[1]))
    tok.normalizer = normalizers.Lowercase()
    tok.pre_tokenizer = pre_tokenizers.Whitespace()
    if t5:
        tok.post_processor = processors.TemplateProcessing(single="$A </s>", special_tokens=[("</s>", 2)])
        fast = PreTrainedTokenizerFast(tokenizer_object=tok, pad_token="<pad>", unk_token="<unk>", eos_token="</s>")
    else:
        tok.post_processor = processors.TemplateProcessing(single="[CLS] $A [SEP]",
                                                           special_tokens=[("[CLS]", 2), ("[SEP]", 3)])
        fast = PreTrainedTokenizerFast(tokenizer_object=tok, pad_token="[PAD]", unk_token="[UNK]")
    fast.save_pretrained(folder)
    return len(vocab)


def make_tiny_bert(folder: Path) -> Path:
    from transformers import BertConfig, BertModel

    n = save_word_tokenizer(folder)
    torch.manual_seed(0)
    BertModel(BertConfig(vocab_size=n, hidden_size=16, num_hidden_layers=1, num_attention_heads=2,
                         intermediate_size=32, max_position_embeddings=64), add_pooling_layer=False
              ).save_pretrained(folder)
    return folder


def make_tiny_t5(folder: Path):
    from transformers import T5Config, T5EncoderModel

    n = save_word_tokenizer(folder, t5=True)
    torch.manual_seed(0)
    model = T5EncoderModel(T5Config(vocab_size=n, d_model=16, d_kv=8, d_ff=32, num_layers=1, num_heads=2,
                                    pad_token_id=0, eos_token_id=2, decoder_start_token_id=0)).eval()
    model.save_pretrained(folder)
    return model


def make_tiny_dinov2(folder: Path):
    from transformers import Dinov2Config, Dinov2Model

    torch.manual_seed(0)
    model = Dinov2Model(Dinov2Config(hidden_size=16, num_hidden_layers=1, num_attention_heads=2,
                                     intermediate_size=32, image_size=28, patch_size=7)).eval()
    model.save_pretrained(folder)
    return model
