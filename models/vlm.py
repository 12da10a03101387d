"""The VLM side (reference §7): LLaVA vision tower + projector and the five heads that map 3D tokens into the LLM width.

Parameter names follow the VLN checkpoint: `patch_position_embedding`, `instance_position_embedding`,
`zone_position_embedding`, `instance_projector`, `zone_projector` (each `Linear -> LayerNorm -> GELU -> Linear`,
indices 0,1,3), and `llava.multi_modal_projector.linear_{1,2}`; the vision tower is a transformers `CLIPVisionModel`.
"""

from __future__ import annotations

import torch
from torch import nn
from transformers import CLIPVisionConfig, CLIPVisionModel

from models.memory import position_mlp


def projector_mlp(in_dim: int, hidden: int) -> nn.Sequential:
    """`Linear(in, H) -> LayerNorm(H) -> GELU -> Linear(H, H)`: the instance/zone projector and patch MLP."""
    return nn.Sequential(
        nn.Linear(in_dim, hidden), nn.LayerNorm(hidden, eps=1e-5), nn.GELU(), nn.Linear(hidden, hidden)
    )


class TokenHeads(nn.Module):
    """The five Dynam3D heads at memory width D and LLM width H (reference: D = 768, H = 3072)."""

    def __init__(self, feature_dim: int, hidden_size: int) -> None:
        super().__init__()
        self.feature_dim, self.hidden_size = feature_dim, hidden_size
        self.patch_position_embedding = projector_mlp(6, hidden_size)
        self.instance_position_embedding = position_mlp(3, feature_dim)
        self.zone_position_embedding = position_mlp(3, feature_dim)
        self.instance_projector = projector_mlp(2 * feature_dim, hidden_size)
        self.zone_projector = projector_mlp(2 * feature_dim, hidden_size)


class PatchPositionHead(nn.Module):
    """Export wrapper: `patch_pos [N,6]` -> `embeds [N,H]`."""

    def __init__(self, heads: TokenHeads) -> None:
        super().__init__()
        self.heads = heads

    def forward(self, patch_pos: torch.Tensor) -> torch.Tensor:
        return self.heads.patch_position_embedding(patch_pos)


class InstanceHead(PatchPositionHead):
    """Export wrapper: `features [N,D]`, `positions [N,3]` -> `tokens [N,H]` = projector([f, MLP3(pos)])."""

    def forward(self, features: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
        h = self.heads
        return h.instance_projector(torch.cat([features, h.instance_position_embedding(positions)], dim=-1))


class ZoneHead(PatchPositionHead):
    """Export wrapper: the zone projector, same signature as the instance head."""

    def forward(self, features: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
        h = self.heads
        return h.zone_projector(torch.cat([features, h.zone_position_embedding(positions)], dim=-1))


class MultiModalProjector(nn.Module):
    """LLaVA's `multi_modal_projector`: linear_1 (vision width -> H), GELU, linear_2 (H -> H)."""

    def __init__(self, vision_width: int, hidden_size: int) -> None:
        super().__init__()
        self.linear_1 = nn.Linear(vision_width, hidden_size)
        self.act = nn.GELU()
        self.linear_2 = nn.Linear(hidden_size, hidden_size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.linear_2(self.act(self.linear_1(x)))


def vision_config(width: int, layers: int, heads: int, image_size: int = 336, patch_size: int = 14) -> CLIPVisionConfig:
    """A CLIPVisionConfig of the LLaVA tower's layout (quick_gelu, eps 1e-5) at the given size."""
    return CLIPVisionConfig(hidden_size=width, intermediate_size=4 * width, num_hidden_layers=layers,
                            num_attention_heads=heads, image_size=image_size, patch_size=patch_size,
                            hidden_act="quick_gelu", layer_norm_eps=1e-5, attn_implementation="eager")


class VlmVision(nn.Module):
    """`pixel_values [B,3,336,336]` -> `patch_embeds [B,576,H]`: tower hidden_states[-2] without CLS, then projector."""

    def __init__(self, config: CLIPVisionConfig, hidden_size: int) -> None:
        super().__init__()
        self.vision_tower = CLIPVisionModel(config)
        self.multi_modal_projector = MultiModalProjector(config.hidden_size, hidden_size)

    def forward(self, pixel_values: torch.Tensor) -> torch.Tensor:
        out = self.vision_tower(pixel_values=pixel_values, output_hidden_states=True)
        return self.multi_modal_projector(out.hidden_states[-2][:, 1:])


def normalize_vision_keys(sd: dict[str, torch.Tensor], vision: VlmVision) -> dict[str, torch.Tensor]:
    """Map `vision_tower.vision_model.X` (transformers 4.x files) and `vision_tower.X` onto this install's names."""
    nested = any(k.startswith("vision_tower.vision_model.") for k in vision.state_dict())
    out = {}
    for k, v in sd.items():
        if k.startswith("vision_tower."):
            rest = k[len("vision_tower."):]
            rest = rest[len("vision_model."):] if rest.startswith("vision_model.") else rest
            k = "vision_tower." + ("vision_model." if nested else "") + rest
        out[k] = v
    return out
