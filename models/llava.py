"""Load a Hugging Face LLaVA folder (e.g. `xtuner/llava-phi-3-mini-hf`): its Llama LLM and its vision tower + projector.

Reads `config.json` and the safetensors shards directly and accepts both key layouts: the hub's (transformers 4.x:
`language_model.model.*`, `vision_tower.vision_model.*`) and the one transformers 5 writes (`vision_tower.*` without
`vision_model`, `model.language_model.*`, top-level `lm_head`).
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from transformers import CLIPVisionConfig, LlamaConfig, LlamaForCausalLM

from models.errors import ModelError
from models.loaders import LoadReport, load_into
from models.vlm import VlmVision, normalize_vision_keys


def is_llava_folder(path: Path) -> bool:
    """True when `path/config.json` says model_type "llava"."""
    cfg = Path(path) / "config.json"
    return cfg.is_file() and json.loads(cfg.read_text()).get("model_type") == "llava"


def _read_tensors(folder: Path) -> dict[str, torch.Tensor]:
    from safetensors.torch import load_file

    files = sorted(folder.glob("*.safetensors"))
    if not files:
        raise ModelError(f"{folder}: no *.safetensors shards (convert .bin checkpoints with save_pretrained first)")
    sd: dict[str, torch.Tensor] = {}
    for f in files:
        sd.update(load_file(str(f)))
    return sd


def _split(sd: dict[str, torch.Tensor]) -> tuple[dict, dict]:
    """(LLM state dict in LlamaForCausalLM names, vision state dict in VlmVision names)."""
    llm, vision = {}, {}
    for k, v in sd.items():
        k2 = k[len("model."):] if k.startswith("model.") and not k.startswith("model.layers") else k
        if k2.startswith("language_model.model."):
            llm["model." + k2[len("language_model.model."):]] = v
        elif k2.startswith("language_model.lm_head."):
            llm["lm_head." + k2[len("language_model.lm_head."):]] = v
        elif k2.startswith("language_model."):
            llm["model." + k2[len("language_model."):]] = v
        elif k2.startswith("lm_head."):
            llm[k2] = v
        elif k2.startswith("vision_tower."):
            vision[k2] = v
        elif k2.startswith("multi_modal_projector."):
            vision[k2] = v
    return llm, vision


def load_llava_folder(folder: Path) -> tuple[LlamaForCausalLM, VlmVision, list[LoadReport]]:
    """The LLM (must be Llama layout) and the LLaVA vision side (tower layer -2 + projector) of one folder."""
    folder = Path(folder)
    cfg = json.loads((folder / "config.json").read_text())
    text, vis = cfg.get("text_config") or {}, cfg.get("vision_config") or {}
    if text.get("model_type", "llama") != "llama":
        raise ModelError(f"{folder}: the LLM is {text.get('model_type')!r}; only Llama layout can be exported")
    if cfg.get("vision_feature_layer", -2) != -2 or cfg.get("vision_feature_select_strategy", "default") != "default":
        raise ModelError(f"{folder}: vision_feature_layer/select_strategy differ from -2/default (reference §7.1)")
    text = {k: v for k, v in text.items() if k not in ("model_type", "architectures", "transformers_version")}
    llm = LlamaForCausalLM(LlamaConfig(**text)).eval()
    vcfg = CLIPVisionConfig(**{k: v for k, v in vis.items() if k not in ("model_type", "transformers_version")})
    vcfg._attn_implementation = "eager"
    vision = VlmVision(vcfg, llm.config.hidden_size).eval()
    llm_sd, vision_sd = _split(_read_tensors(folder))
    vision_sd = normalize_vision_keys(vision_sd, vision)
    if cfg.get("tie_word_embeddings") or text.get("tie_word_embeddings"):
        llm_sd.setdefault("lm_head.weight", llm_sd.get("model.embed_tokens.weight"))
    reports = [load_into(llm, llm_sd, f"{folder} [llm]"), load_into(vision, vision_sd, f"{folder} [vision]")]
    return llm, vision, reports
