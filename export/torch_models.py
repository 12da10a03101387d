"""The torch side of one build: every module of a preset, with its weights loaded from the given checkpoints (or
random ones), and where each came from (path and sha256) for the manifest."""

from __future__ import annotations

from pathlib import Path

import torch

from export.errors import ExportError
from export.presets import Preset
from formats import sha256_file as sha256_of
from models.clip_visual import ClipVisual
from models.llava import is_llava_folder, load_llava_folder
from models.llm import load_llm, load_tokenizer, random_llama, smollm2_gguf_path
from models.loaders import LoadReport, load_clip_visual, load_memory_checkpoint, load_vln_checkpoint
from models.memory import Dynam3DMemoryNets
from models.vlm import TokenHeads, VlmVision, vision_config


class Models:
    """Every torch module of one build plus where its weights came from."""

    def __init__(self, preset: Preset, sources: dict, random_init: bool, llm_layers: int | None) -> None:
        torch.manual_seed(0)
        p = preset
        self.reports: list[LoadReport] = []
        self.source: dict[str, str] = {}
        self.source_sha: dict[str, str] = {}

        def note(key: str, path: Path | None, label: str) -> None:
            self.source[key] = str(path) if path else label
            self.source_sha[key] = sha256_of(Path(path)) if path else ""

        if p.needs_weights and not random_init:
            given = [k for k in ("dynam3d_ckpt", "clip", "vln_ckpt", "llm") if sources.get(k)]
            if len(given) < 4:
                raise ExportError(f"preset {p.name} needs real checkpoints (--dynam3d-ckpt, --clip, --vln-ckpt, --llm);"
                                  f" given {given or 'none'}. Pass --random-init to export random weights for sizing")
        self.memory = Dynam3DMemoryNets(p.feature_dim).eval()
        if sources.get("dynam3d_ckpt"):
            self.reports.append(load_memory_checkpoint(self.memory, sources["dynam3d_ckpt"]))
        note("memory", sources.get("dynam3d_ckpt"), "random-init")
        self.clip = ClipVisual(p.clip).eval()
        if sources.get("clip"):
            self.reports.append(load_clip_visual(self.clip, sources["clip"]))
        note("clip", sources.get("clip"), "random-init")
        self.tokenizer = load_tokenizer(sources.get("llm") if sources.get("llm") else None)
        llava_vision = None
        if sources.get("llm") and is_llava_folder(sources["llm"]):
            self.llm, llava_vision, reports = load_llava_folder(sources["llm"])
            self.reports += reports
            note("llm", sources["llm"], "")
        elif sources.get("llm"):
            self.llm = load_llm(sources["llm"])
            note("llm", sources["llm"], "")
        elif p.llm.source == "smollm2":
            gguf = smollm2_gguf_path()
            self.llm = load_llm(gguf)
            note("llm", gguf, "")
        else:
            s = p.llm
            # the paper vocabulary (32064, Phi-3) needs the Phi-3 tokenizer; with the SmolLM2 stand-in the random
            # decoder takes the stand-in's vocabulary so every token id the runtime produces is valid
            vocab = max(s.vocab or 0, len(self.tokenizer))
            self.llm = random_llama(s.hidden, llm_layers or s.layers, s.heads, s.kv_heads, s.intermediate, vocab,
                                    s.max_context, s.rope_theta)
            note("llm", None, "random-init")
        if llm_layers and sources.get("llm"):
            raise ExportError("--llm-layers only applies to a random-init decoder")
        hidden = self.llm.config.hidden_size
        self.heads = TokenHeads(p.feature_dim, hidden).eval()
        self.vision = llava_vision or VlmVision(vision_config(p.vision_width, p.vision_layers, p.vision_heads),
                                                hidden).eval()
        if sources.get("vln_ckpt"):
            self.reports += load_vln_checkpoint(self.heads, self.vision, self.llm, sources["vln_ckpt"])
        note("vlm", sources.get("vln_ckpt") or (sources.get("llm") if llava_vision else None), "random-init")
        if len(self.tokenizer) > self.llm.config.vocab_size:
            raise ExportError(f"tokenizer has {len(self.tokenizer)} tokens but the LLM vocabulary is "
                              f"{self.llm.config.vocab_size}; pass the tokenizer that belongs to the LLM")
