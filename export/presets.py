"""Size presets: tiny (tests, random, seconds), demo (real SmolLM2-135M + small random encoders), paper (real sizes)."""

from __future__ import annotations

from dataclasses import dataclass, field

from models.clip_visual import ClipVisualConfig


@dataclass(frozen=True)
class LlmSpec:
    """A random Llama decoder's shape, or `source="smollm2"` for the embedded GGUF."""

    source: str = "random"  # "random" | "smollm2"
    hidden: int = 64
    layers: int = 2
    heads: int = 4
    kv_heads: int = 2
    intermediate: int = 128
    vocab: int | None = None  # None: the tokenizer's size
    max_context: int = 2048
    rope_theta: float = 10000.0


@dataclass(frozen=True)
class Preset:
    """Every width of one build. `feature_dim` is the memory width D; the heads map D into the LLM width H."""

    name: str
    feature_dim: int
    clip: ClipVisualConfig
    vision_width: int
    vision_layers: int
    vision_heads: int
    llm: LlmSpec = field(default_factory=LlmSpec)
    needs_weights: bool = False  # paper: refuse random weights unless --random-init

    def __post_init__(self) -> None:
        if self.clip.output_dim != self.feature_dim:
            raise ValueError(f"preset {self.name}: CLIP output_dim {self.clip.output_dim} != feature_dim "
                             f"{self.feature_dim}")
        if self.clip.grid != 24:
            raise ValueError(f"preset {self.name}: the runtime needs a 24x24 patch grid (336 px, patch 14)")


PRESETS: dict[str, Preset] = {
    "tiny": Preset("tiny", feature_dim=128, clip=ClipVisualConfig(width=64, layers=2, heads=2, output_dim=128),
                   vision_width=64, vision_layers=2, vision_heads=2, llm=LlmSpec()),
    "demo": Preset("demo", feature_dim=256, clip=ClipVisualConfig(width=256, layers=4, heads=4, output_dim=256),
                   vision_width=256, vision_layers=4, vision_heads=4, llm=LlmSpec(source="smollm2")),
    "paper": Preset("paper", feature_dim=768, clip=ClipVisualConfig(), vision_width=1024, vision_layers=24,
                    vision_heads=16,
                    llm=LlmSpec(hidden=3072, layers=32, heads=32, kv_heads=32, intermediate=8192, vocab=32064,
                                max_context=4096),
                    needs_weights=True),
}


def get_preset(name: str) -> Preset:
    """Look a preset up by name, with an error that lists the valid ones."""
    from export.errors import ExportError

    try:
        return PRESETS[name]
    except KeyError:
        raise ExportError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}") from None
