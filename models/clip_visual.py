"""The memory's CLIP: the OpenAI ViT visual tower (`visual.*` keys of `ViT-L-14-336px.pt`) at configurable size.

It returns the 576 patch tokens projected to the memory width both with `ln_post` (the VLN code, reference §1.2 step 3)
and without it (the pre-training copy); the compat profile picks one at run time. Attention and MLP follow the OpenAI
layout (`transformer.resblocks.{i}.attn.in_proj_weight`, `mlp.c_fc`, `mlp.c_proj`, QuickGELU).
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class ClipVisualConfig:
    """Shape of the tower; the defaults are ViT-L/14@336 with a 768-d projection."""

    width: int = 1024
    layers: int = 24
    heads: int = 16
    patch_size: int = 14
    image_size: int = 336
    output_dim: int = 768

    def __post_init__(self) -> None:
        if self.image_size % self.patch_size:
            raise ValueError(f"image_size {self.image_size} must be a multiple of patch_size {self.patch_size}")
        if self.width % self.heads:
            raise ValueError(f"width {self.width} must be divisible by heads {self.heads}")

    @property
    def grid(self) -> int:
        return self.image_size // self.patch_size


class QuickGELU(nn.Module):
    """x * sigmoid(1.702 x), the activation OpenAI CLIP was trained with."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * torch.sigmoid(1.702 * x)


class ResidualAttentionBlock(nn.Module):
    """Pre-norm block: x + attn(ln_1(x)); x + mlp(ln_2(x))."""

    def __init__(self, width: int, heads: int) -> None:
        super().__init__()
        self.attn = nn.MultiheadAttention(width, heads, batch_first=True)
        self.ln_1 = nn.LayerNorm(width)
        self.mlp = nn.Sequential(OrderedDict(
            [("c_fc", nn.Linear(width, 4 * width)), ("gelu", QuickGELU()), ("c_proj", nn.Linear(4 * width, width))]
        ))
        self.ln_2 = nn.LayerNorm(width)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.ln_1(x)
        x = x + self.attn(h, h, h, need_weights=False)[0]
        return x + self.mlp(self.ln_2(x))


class Transformer(nn.Module):
    """`transformer.resblocks.*` of the OpenAI visual tower."""

    def __init__(self, width: int, layers: int, heads: int) -> None:
        super().__init__()
        self.resblocks = nn.Sequential(*[ResidualAttentionBlock(width, heads) for _ in range(layers)])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.resblocks(x)


class ClipVisual(nn.Module):
    """OpenAI `VisionTransformer` (`visual.` of a CLIP archive): patch features with and without ln_post."""

    def __init__(self, config: ClipVisualConfig = ClipVisualConfig()) -> None:
        super().__init__()
        c = self.config = config
        scale = c.width**-0.5
        self.conv1 = nn.Conv2d(3, c.width, kernel_size=c.patch_size, stride=c.patch_size, bias=False)
        self.class_embedding = nn.Parameter(scale * torch.randn(c.width))
        self.positional_embedding = nn.Parameter(scale * torch.randn(c.grid**2 + 1, c.width))
        self.ln_pre = nn.LayerNorm(c.width)
        self.transformer = Transformer(c.width, c.layers, c.heads)
        self.ln_post = nn.LayerNorm(c.width)
        self.proj = nn.Parameter(scale * torch.randn(c.width, c.output_dim))

    def forward(self, pixel_values: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """[B,3,S,S] normalised RGB -> (patch_features_ln_post, patch_features_no_ln), each [B, grid², output_dim]."""
        x = self.conv1(pixel_values).flatten(2).transpose(1, 2)
        cls = self.class_embedding.to(x.dtype).expand(x.shape[0], 1, -1)
        x = torch.cat([cls, x], dim=1) + self.positional_embedding.to(x.dtype)
        x = self.transformer(self.ln_pre(x))
        patches = x[:, 1:, :]
        return self.ln_post(patches) @ self.proj, patches @ self.proj


def hf_clip_vision_to_openai(sd: dict[str, torch.Tensor], prefix: str = "vision_model.") -> dict[str, torch.Tensor]:
    """Rename a Hugging Face CLIPVisionModel(WithProjection) state dict into the OpenAI `visual.` layout (no prefix)."""
    out: dict[str, torch.Tensor] = {}
    g = lambda k: sd[prefix + k]  # noqa: E731
    out["conv1.weight"] = g("embeddings.patch_embedding.weight")
    out["class_embedding"] = g("embeddings.class_embedding")
    out["positional_embedding"] = g("embeddings.position_embedding.weight")
    out["ln_pre.weight"], out["ln_pre.bias"] = g("pre_layrnorm.weight"), g("pre_layrnorm.bias")
    out["ln_post.weight"], out["ln_post.bias"] = g("post_layernorm.weight"), g("post_layernorm.bias")
    if "visual_projection.weight" in sd:
        out["proj"] = sd["visual_projection.weight"].t().contiguous()
    i = 0
    while f"{prefix}encoder.layers.{i}.self_attn.q_proj.weight" in sd:
        s, d = f"encoder.layers.{i}.", f"transformer.resblocks.{i}."
        out[d + "attn.in_proj_weight"] = torch.cat([g(s + f"self_attn.{n}_proj.weight") for n in "qkv"])
        out[d + "attn.in_proj_bias"] = torch.cat([g(s + f"self_attn.{n}_proj.bias") for n in "qkv"])
        out[d + "attn.out_proj.weight"], out[d + "attn.out_proj.bias"] = g(s + "self_attn.out_proj.weight"), g(
            s + "self_attn.out_proj.bias")
        pairs = (("layer_norm1", "ln_1"), ("layer_norm2", "ln_2"), ("mlp.fc1", "mlp.c_fc"), ("mlp.fc2", "mlp.c_proj"))
        for a, b in pairs:
            out[d + b + ".weight"], out[d + b + ".bias"] = g(s + a + ".weight"), g(s + a + ".bias")
        i += 1
    return out
