"""Encoders of the VLA policies: frozen text (MiniLM, T5, any local encoder), vision (CNN, ViT, DINOv2)
and proprioception. Shapes: B batch, T text tokens, N image tokens, D width."""

from hyperpolicy.vla.encoders.proprio import ProprioTokenizer
from hyperpolicy.vla.encoders.state import StateEncoder
from hyperpolicy.vla.encoders.text import TextEncoder
from hyperpolicy.vla.encoders.vision import (
    VISION_KINDS,
    ConvEncoder,
    Dinov2Encoder,
    ImageAugment,
    VisionEncoder,
    ViTEncoder,
    build_vision,
    normalize,
    resize,
)

__all__ = ["VISION_KINDS", "ConvEncoder", "Dinov2Encoder", "ImageAugment", "ProprioTokenizer", "StateEncoder",
           "TextEncoder", "ViTEncoder", "VisionEncoder", "build_vision", "normalize", "resize"]
