"""Checkpoint loaders: `dynam3d.pth`, VLN checkpoints (`net.` / `net.module.` prefixes), OpenAI CLIP archives, HF CLIP.

Loading is by name and non-strict (the released files carry extra renderer keys, reference §8.1), but a tensor whose
shape differs is an error, and every load returns a `LoadReport` listing missing and unexpected keys.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import nn

from models.errors import ModelError

log = logging.getLogger(__name__)

MEMORY_PREFIXES = ("net.module.feature_fields.", "net.feature_fields.", "module.feature_fields.", "feature_fields.")
VLN_PREFIXES = ("net.module.", "net.")


@dataclass
class LoadReport:
    """What a non-strict load did: keys loaded, keys the model wanted but the file lacked, keys the file had extra."""

    source: str
    loaded: list[str] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)
    unexpected: list[str] = field(default_factory=list)

    def summary(self) -> str:
        return (f"{self.source}: loaded {len(self.loaded)} tensors, missing {len(self.missing)}"
                f"{' ' + str(self.missing[:5]) if self.missing else ''}, unexpected {len(self.unexpected)}"
                f"{' ' + str(self.unexpected[:5]) if self.unexpected else ''}")


def read_state_dict(path: Path) -> dict[str, torch.Tensor]:
    """A flat state dict from a torch file (`state_dict` / `model` wrappers unwrapped; TorchScript archives too)."""
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"checkpoint {path} does not exist; check the path, or export with --random-init")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as first:
        try:
            obj = torch.jit.load(str(path), map_location="cpu").state_dict()
        except Exception:
            raise ModelError(f"{path}: not a readable torch checkpoint ({first}); download it again if it was cut "
                             f"short, or give the .pth/.pt file itself") from first
    for key in ("state_dict", "model"):
        if isinstance(obj, dict) and key in obj and isinstance(obj[key], dict):
            obj = obj[key]
    if not isinstance(obj, dict) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise ModelError(f"{path}: does not hold a state dict of tensors; give the model's weights file (a "
                         f"state_dict), not a training snapshot or optimizer file")
    return dict(obj)


def strip_prefix(sd: dict[str, torch.Tensor], prefixes: tuple[str, ...]) -> dict[str, torch.Tensor]:
    """Keep keys under the first prefix that occurs in `sd` (prefix removed); no prefix present -> unchanged."""
    for prefix in prefixes:
        if any(k.startswith(prefix) for k in sd):
            return {k[len(prefix):]: v for k, v in sd.items() if k.startswith(prefix)}
    return sd


def load_into(module: nn.Module, sd: dict[str, torch.Tensor], source: str, require_all: bool = True) -> LoadReport:
    """Copy matching tensors into `module`; wrong shapes raise; missing keys raise when `require_all`."""
    own = module.state_dict()
    report = LoadReport(source=source)
    bad = [f"{k}: file {tuple(v.shape)}, model {tuple(own[k].shape)}" for k, v in sd.items()
           if k in own and tuple(v.shape) != tuple(own[k].shape)]
    if bad:
        raise ModelError(f"{source}: {len(bad)} tensors have the wrong shape (first: {bad[0]}); is this checkpoint "
                         f"for another width? pick the preset that matches it")
    report.missing = sorted(k for k in own if k not in sd)
    report.unexpected = sorted(k for k in sd if k not in own)
    report.loaded = sorted(k for k in sd if k in own)
    if require_all and report.missing:
        raise ModelError(f"{source}: {len(report.missing)} required tensors are missing (first: {report.missing[0]}); "
                         f"give the full checkpoint (`dynam3d export --help` names the file each flag takes)")
    if not report.loaded:
        raise ModelError(f"{source}: no tensor name matches the model: a checkpoint of another model? give the one "
                         f"this flag names in `dynam3d export --help`")
    merged = {**own, **{k: sd[k].to(own[k].dtype) for k in report.loaded}}
    module.load_state_dict(merged, strict=True)
    log.info(report.summary())
    return report


def load_memory_checkpoint(nets: nn.Module, path: Path) -> LoadReport:
    """Load `dynam3d.pth` (plain keys) or a VLN / pre-training checkpoint (`net.[module.]feature_fields.`)."""
    sd = strip_prefix(read_state_dict(path), MEMORY_PREFIXES)
    return load_into(nets, sd, str(path))


def load_clip_visual(visual: nn.Module, source: Path) -> LoadReport:
    """Load the OpenAI `ViT-L-14-336px.pt` (keys `visual.*`) or an HF `clip-vit-large-patch14-336` folder."""
    from models.clip_visual import hf_clip_vision_to_openai

    source = Path(source)
    if source.is_dir():
        from safetensors.torch import load_file

        files = sorted(source.glob("*.safetensors")) or sorted(source.glob("pytorch_model*.bin"))
        if not files:
            raise ModelError(f"{source}: no model.safetensors or pytorch_model.bin in this folder; give the Hugging "
                             f"Face model folder that holds the weights")
        sd: dict[str, torch.Tensor] = {}
        for f in files:
            sd.update(load_file(str(f)) if f.suffix == ".safetensors" else torch.load(f, map_location="cpu"))
        if not any(k.startswith("vision_model.") for k in sd):
            raise ModelError(f"{source}: no vision_model.* tensors; not a CLIPVisionModel / CLIPModel folder: give "
                             f"--clip a CLIP ViT-L/14@336 folder")
        try:
            sd = hf_clip_vision_to_openai(sd)
        except KeyError as exc:
            raise ModelError(f"{source}: CLIP vision tensor {exc} is missing; give the complete CLIP folder") from exc
    else:
        sd = strip_prefix(read_state_dict(source), ("visual.",))
    return load_into(visual, sd, str(source))


def load_vln_checkpoint(heads: nn.Module, vision: nn.Module | None, llm: nn.Module | None, path: Path
                        ) -> list[LoadReport]:
    """Load the five heads, the LLaVA vision tower + projector and the LLM from a VLN `ckpt.iter{N}.pth`."""
    sd = strip_prefix(read_state_dict(path), VLN_PREFIXES)
    reports = [load_into(heads, {k: v for k, v in sd.items() if k.split(".")[0] in dict(heads.named_children())},
                         f"{path} [heads]")]
    if vision is not None:
        from models.vlm import normalize_vision_keys

        vsd = normalize_vision_keys({k[len("llava."):]: v for k, v in sd.items()
                                     if k.startswith(("llava.vision_tower.", "llava.multi_modal_projector."))}, vision)
        reports.append(load_into(vision, vsd, f"{path} [vision]"))
    lsd = {k[len("llava.language_model."):]: v for k, v in sd.items() if k.startswith("llava.language_model.")}
    if llm is not None and lsd:  # fine-tuned LLM weights override the ones from --llm (which gives config+tokenizer)
        reports.append(load_into(llm, lsd, f"{path} [llm]"))
    return reports
