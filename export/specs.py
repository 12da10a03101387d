"""What one build exports besides the decoder: each graph's module, sample inputs, I/O names, dynamic axes and the
parity cases it is checked on (three sizes where a dynamic axis matters)."""

from __future__ import annotations

import numpy as np

from export.presets import Preset
from export.torch_models import Models
from models.memory import InstanceEncoder, MergeDiscriminator, ZoneEncoder
from models.vlm import InstanceHead, PatchPositionHead, ZoneHead


def _rand(rng: np.random.Generator, *shape: int, scale: float = 1.0) -> np.ndarray:
    return (rng.standard_normal(shape) * scale).astype(np.float32)


def _mask(rng: np.random.Generator, b: int, n: int) -> np.ndarray:
    """Random padding masks: row i has 1..n real points, in front (as the runtime pads)."""
    counts = rng.integers(1, n + 1, size=b)
    counts[0] = n
    return np.arange(n)[None, :] < counts[:, None]


def artifact_specs(m: Models, preset: Preset, rng: np.random.Generator) -> list[dict]:
    """What to export: module, sample inputs, names, dynamic axes, parity cases (three sizes where it matters)."""
    d = preset.feature_dim
    specs = []

    def enc_cases(pos_dim: int, features_dtype: type) -> list[dict]:
        return [{"features": _rand(rng, b, n, d).astype(features_dtype), "pos_features": _rand(rng, b, n, pos_dim),
                 "mask": _mask(rng, b, n)} for b, n in ((3, 50), (5, 17), (1, 200))]

    img = lambda b: _rand(rng, b, 3, 336, 336)  # noqa: E731
    clip_b = (1, 2) if preset.name != "paper" else (1,)
    specs.append(dict(name="memory_clip", module=m.clip, source="clip", inputs=["pixel_values"],
                      outputs=["patch_features_ln_post", "patch_features_no_ln"],
                      dyn={"pixel_values": {0: "batch"}}, sample=[img(2)], cases=[{"pixel_values": img(b)}
                                                                                    for b in clip_b]))
    # the instance encoder takes the memory's stored float16 rows (its graph casts them first); the zone encoder
    # takes instance features, which the memory keeps in float32
    for name, wrapper, pos_dim, fdt in (("instance_encoder", InstanceEncoder, 7, np.float16),
                                        ("zone_encoder", ZoneEncoder, 4, np.float32)):
        cases = enc_cases(pos_dim, fdt)
        specs.append(dict(name=name, module=wrapper(m.memory), source="memory",
                          inputs=["features", "pos_features", "mask"], outputs=["embedding"],
                          dyn={k: {0: "batch", 1: "points"} for k in ("features", "pos_features", "mask")},
                          sample=list(cases[0].values()), cases=cases))
    disc_cases = [{"old_features": _rand(rng, p, d), "new_features": _rand(rng, p, d), "delta": _rand(rng, p, 3)}
                  for p in (1, 6, 40)]
    specs.append(dict(name="merge_discriminator", module=MergeDiscriminator(m.memory), source="memory",
                      inputs=["old_features", "new_features", "delta"], outputs=["logits"],
                      dyn={k: {0: "pairs"} for k in ("old_features", "new_features", "delta")},
                      sample=list(disc_cases[1].values()), cases=disc_cases))
    specs.append(dict(name="vlm_vision", module=m.vision, source="vlm", inputs=["pixel_values"],
                      outputs=["patch_embeds"], dyn={"pixel_values": {0: "batch"}}, sample=[img(2)],
                      cases=[{"pixel_values": img(b)} for b in clip_b]))
    pp_cases = [{"patch_pos": _rand(rng, n, 6)} for n in (576, 37, 1)]
    specs.append(dict(name="patch_position_head", module=PatchPositionHead(m.heads), source="vlm",
                      inputs=["patch_pos"], outputs=["embeds"], dyn={"patch_pos": {0: "tokens"}},
                      sample=[pp_cases[1]["patch_pos"]], cases=pp_cases))
    for name, wrapper in (("instance_head", InstanceHead), ("zone_head", ZoneHead)):
        cases = [{"features": _rand(rng, n, d), "positions": _rand(rng, n, 3)} for n in (1, 9, 64)]
        specs.append(dict(name=name, module=wrapper(m.heads), source="vlm", inputs=["features", "positions"],
                          outputs=["tokens"], dyn={"features": {0: "tokens"}, "positions": {0: "tokens"}},
                          sample=list(cases[1].values()), cases=cases))
    return specs
