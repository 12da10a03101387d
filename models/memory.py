"""Dynam3D's memory networks (instance encoder, zone encoder, merge discriminator) with `dynam3d.pth` parameter names.

`Dynam3DMemoryNets` owns the modules under exactly the attribute names of the reference `Feature_Fields`
(dynam3d-reference.md §4.2, §4.3, §5, §8.2), so a released state dict loads by name. The `forward`-style methods are
batched over segments with a padding mask (the reference encodes one segment at a time, unpadded; with padding keys
masked the query token's output is the same).
"""

from __future__ import annotations

import torch
from torch import nn


def position_mlp(in_dim: int, width: int) -> nn.Sequential:
    """`Linear(in, w) -> LayerNorm(w, 1e-5) -> GELU -> Linear(w, w)`: the indices 0,1,3 match the reference keys."""
    return nn.Sequential(nn.Linear(in_dim, width), nn.LayerNorm(width, eps=1e-5), nn.GELU(), nn.Linear(width, width))


def aggregate_encoder(width: int, num_layers: int = 2) -> nn.TransformerEncoder:
    """2 post-norm encoder layers (heads = width // 64, FFN 4w, GELU), then a final LayerNorm with eps 1e-12."""
    layer = nn.TransformerEncoderLayer(
        d_model=width, nhead=max(1, width // 64), dim_feedforward=4 * width, dropout=0.1, activation="gelu",
        layer_norm_eps=1e-5, batch_first=True, norm_first=False,
    )
    return nn.TransformerEncoder(
        layer, num_layers=num_layers, norm=nn.LayerNorm(width, eps=1e-12), enable_nested_tensor=False
    )


def _aggregate(query: nn.Parameter, mlp: nn.Sequential, encoder: nn.TransformerEncoder, features: torch.Tensor,
               pos_features: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Prepend the learnable query to `features + mlp(pos)` and return the encoder's output at the query."""
    tokens = features + mlp(pos_features)
    b = tokens.shape[0]
    x = torch.cat([query.unsqueeze(0).expand(b, 1, -1), tokens], dim=1)
    pad = torch.cat([torch.zeros(b, 1, dtype=torch.bool, device=mask.device), ~mask.bool()], dim=1)
    return encoder(x, src_key_padding_mask=pad)[:, 0]


class Dynam3DMemoryNets(nn.Module):
    """The three memory networks of `dynam3d.pth` at width `width` (768 in the paper)."""

    def __init__(self, width: int = 768) -> None:
        super().__init__()
        if width < 64 or width % 64:
            raise ValueError(f"memory width {width} must be a positive multiple of 64 (heads = width // 64)")
        self.width = width
        self.patch_to_instance_position_embedding = position_mlp(7, width)
        self.aggregate_patch_to_instance_embedding = nn.Parameter(torch.randn(1, width) * 0.02)
        self.aggregate_patch_to_instance_encoder = aggregate_encoder(width)
        self.instance_to_zone_position_embedding = position_mlp(4, width)
        self.aggregate_instance_to_zone_embedding = nn.Parameter(torch.randn(1, width) * 0.02)
        self.aggregate_instance_to_zone_encoder = aggregate_encoder(width)
        self.instance_merge_discriminator = nn.Sequential(
            nn.Linear(2 * width + 3, 4 * width), nn.LayerNorm(4 * width, eps=1e-5), nn.GELU(), nn.Linear(4 * width, 2)
        )

    def encode_instances(self, features: torch.Tensor, pos_features: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """[B,N,D] patch features, [B,N,7] e_i, [B,N] bool (True = real) -> [B,D] instance features."""
        return _aggregate(self.aggregate_patch_to_instance_embedding, self.patch_to_instance_position_embedding,
                          self.aggregate_patch_to_instance_encoder, features, pos_features, mask)

    def encode_zones(self, features: torch.Tensor, pos_features: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """[B,N,D] instance features, [B,N,4] e_j, [B,N] bool -> [B,D] zone features."""
        return _aggregate(self.aggregate_instance_to_zone_embedding, self.instance_to_zone_position_embedding,
                          self.aggregate_instance_to_zone_encoder, features, pos_features, mask)

    def discriminate(self, old_features: torch.Tensor, new_features: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
        """[P,D] old, [P,D] new, [P,3] c_new - c_old -> [P,2] logits (class 1 = same instance)."""
        return self.instance_merge_discriminator(torch.cat([old_features, new_features, delta], dim=-1))


class InstanceEncoder(nn.Module):
    """Export wrapper: the instance encoder as a module with the ONNX contract's three inputs. `features` is cast to
    float32 first, so a graph exported from a float16 sample takes the memory's stored float16 rows as they are (the
    cast is the graph's first op; the weights and the rest are as with a float32 input)."""

    def __init__(self, nets: Dynam3DMemoryNets) -> None:
        super().__init__()
        self.nets = nets

    def forward(self, features: torch.Tensor, pos_features: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return self.nets.encode_instances(features.float(), pos_features, mask)


class ZoneEncoder(InstanceEncoder):
    """Export wrapper: the zone encoder."""

    def forward(self, features: torch.Tensor, pos_features: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return self.nets.encode_zones(features, pos_features, mask)


class MergeDiscriminator(InstanceEncoder):
    """Export wrapper: the merge discriminator."""

    def forward(self, old_features: torch.Tensor, new_features: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
        return self.nets.discriminate(old_features, new_features, delta)
