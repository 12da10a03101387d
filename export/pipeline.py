"""`export_build`: PyTorch models -> a complete, verified build folder (ONNX files, tokenizer, manifest.json).

Everything is written into a hidden temporary folder next to `out` and renamed at the very end, so an export that fails
halfway never leaves a folder that looks like a build. Each fp32 graph is checked against PyTorch at several dynamic
sizes; quantized graphs are checked against their fp32 graph; all figures go into the manifest.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import subprocess
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from export import decoder as dec
from export.errors import ExportError
from export.onnx_io import export_module, external_files, set_metadata, signature
from export.parity import compare, graph_parity, session, worse
from export.presets import Preset, get_preset
from export.quantize import quantize_dynamic_int8, quantize_matmul_nbits
from export.weights import default_compat_for, weights_source_of
from formats import MANIFEST_FORMAT_VERSION as FORMAT_VERSION
from formats import project_version
from formats import sha256_file as _sha
from formats import sha256_file as sha256_of
from models.clip_visual import ClipVisual
from models.errors import ModelError
from models.llava import is_llava_folder, load_llava_folder
from models.llm import decoder_facts, load_llm, load_tokenizer, random_llama, smollm2_gguf_path
from models.loaders import LoadReport, load_clip_visual, load_memory_checkpoint, load_vln_checkpoint
from models.memory import Dynam3DMemoryNets, InstanceEncoder, MergeDiscriminator, ZoneEncoder
from models.vlm import InstanceHead, PatchPositionHead, TokenHeads, VlmVision, ZoneHead, vision_config

log = logging.getLogger(__name__)

QUANTS = ("fp32", "int8", "int4")
REPO = Path(__file__).resolve().parents[1]
Progress = Callable[[str, dict], None]


def _git_revision() -> str:
    try:
        return subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, timeout=10).stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _rand(rng: np.random.Generator, *shape: int, scale: float = 1.0) -> np.ndarray:
    return (rng.standard_normal(shape) * scale).astype(np.float32)


def _mask(rng: np.random.Generator, b: int, n: int) -> np.ndarray:
    """Random padding masks: row i has 1..n real points, in front (as the runtime pads)."""
    counts = rng.integers(1, n + 1, size=b)
    counts[0] = n
    return np.arange(n)[None, :] < counts[:, None]


class _Models:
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


def _artifact_specs(m: _Models, preset: Preset, rng: np.random.Generator) -> list[dict]:
    """What to export: module, sample inputs, names, dynamic axes, parity cases (three sizes where it matters)."""
    d = preset.feature_dim
    specs = []

    def enc_cases(pos_dim: int) -> list[dict]:
        return [{"features": _rand(rng, b, n, d), "pos_features": _rand(rng, b, n, pos_dim), "mask": _mask(rng, b, n)}
                for b, n in ((3, 50), (5, 17), (1, 200))]

    img = lambda b: _rand(rng, b, 3, 336, 336)  # noqa: E731
    clip_b = (1, 2) if preset.name != "paper" else (1,)
    specs.append(dict(name="memory_clip", module=m.clip, source="clip", inputs=["pixel_values"],
                      outputs=["patch_features_ln_post", "patch_features_no_ln"],
                      dyn={"pixel_values": {0: "batch"}}, sample=[img(2)], cases=[{"pixel_values": img(b)}
                                                                                    for b in clip_b]))
    for name, wrapper, pos_dim in (("instance_encoder", InstanceEncoder, 7), ("zone_encoder", ZoneEncoder, 4)):
        specs.append(dict(name=name, module=wrapper(m.memory), source="memory",
                          inputs=["features", "pos_features", "mask"], outputs=["embedding"],
                          dyn={k: {0: "batch", 1: "points"} for k in ("features", "pos_features", "mask")},
                          sample=list(enc_cases(pos_dim)[0].values()), cases=enc_cases(pos_dim)))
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


def export_build(preset: str, out: Path, quant: str = "fp32", force: bool = False, profile: str | None = None,
                 random_init: bool = False, llm_layers: int | None = None, progress: Progress | None = None,
                 **sources) -> Path:
    """Export every artifact of `preset` into `out` (refused if it exists unless `force`) and return `out`.

    `sources`: dynam3d_ckpt, clip, vln_ckpt, llm (a .gguf or HF folder), fastsam_onnx; each a path or None.
    `profile` None: `reference` for a VLN checkpoint, else `paper` (issue 18, `default_compat_for`).
    """
    t_start = time.time()
    pr = get_preset(preset)
    profile = profile or default_compat_for(weights_source_of(sources))  # issue 18: the profile follows the weights
    if quant not in QUANTS:
        raise ExportError(f"unknown --quant {quant!r}; choose one of {list(QUANTS)}")
    if profile not in ("reference", "paper"):
        raise ExportError(f"unknown compat profile {profile!r}; choose reference or paper")
    unknown = set(sources) - {"dynam3d_ckpt", "clip", "vln_ckpt", "llm", "fastsam_onnx"}
    if unknown:
        raise ExportError(f"unknown export sources {sorted(unknown)}")
    sources = {k: (Path(v) if v else None) for k, v in sources.items()}
    for k, v in sources.items():
        if v is not None and not v.exists():
            raise ExportError(f"--{k.replace('_', '-')} {v} does not exist")
    if sources.get("fastsam_onnx"):
        from export.fastsam import check_fastsam

        check_fastsam(sources["fastsam_onnx"])  # fail before the long part of the export
    out = Path(out)
    if out.exists() and not force:
        raise ExportError(f"{out} already exists; pass --force to replace it, or choose another --out")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.partial-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        manifest = _export_into(tmp, pr, quant, profile, random_init, llm_layers, progress or (lambda n, i: None),
                                sources)
        manifest["export_seconds"] = round(time.time() - t_start, 1)
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=2))
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except ModelError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise ExportError(str(exc)) from exc
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    log.info("build %s written in %.1f s", out, time.time() - t_start)
    return out


def _export_into(root: Path, pr: Preset, quant: str, profile: str, random_init: bool, llm_layers: int | None,
                 progress: Progress, sources: dict) -> dict:
    rng = np.random.default_rng(0)
    m = _Models(pr, sources, random_init, llm_layers)
    args = {"preset": pr.name, "quant": quant, "profile": profile, "random_init": random_init,
            "llm_layers": llm_layers, **{k: str(v) if v else None for k, v in sources.items()}}
    base_meta = {"dynam3d.preset": pr.name, "dynam3d.profile": profile, "dynam3d.quant": quant,
                 "dynam3d.export_args": json.dumps(args, sort_keys=True), "dynam3d.version": project_version(),
                 "dynam3d.git_revision": _git_revision()}
    artifacts: dict[str, dict] = {}

    def finish(name: str, path: Path, source_key: str, parity: dict, t0: float, extra_meta: dict | None = None) -> None:
        meta = {**base_meta, "dynam3d.artifact": name, "dynam3d.source": m.source.get(source_key, source_key),
                "dynam3d.source_sha256": m.source_sha.get(source_key, ""), **(extra_meta or {})}
        set_metadata(path, meta)
        sig = signature(path)
        entry = {"path": path.name, "sha256": _sha(path), **sig, "metadata": meta, "parity": parity,
                 "size_bytes": path.stat().st_size}
        ext = external_files(path)
        if ext:
            entry["external_data"] = [{"path": e.name, "sha256": _sha(e)} for e in ext]
            entry["size_bytes"] += sum(e.stat().st_size for e in ext)
        artifacts[name] = entry
        progress(name, {"seconds": round(time.time() - t0, 1), "size_bytes": entry["size_bytes"], "parity": parity})

    big = pr.name == "paper"
    for spec in _artifact_specs(m, pr, rng):
        t0 = time.time()
        path = root / f"{spec['name']}.onnx"
        sample = tuple(torch.from_numpy(a) for a in spec["sample"])
        export_module(spec["module"], sample, path, spec["inputs"], spec["outputs"], spec["dyn"], external_data=big)
        parity = graph_parity(spec["module"], session(path), spec["cases"])
        if parity["min_cosine"] < 0.999 or not np.isfinite(parity["max_abs_err"]):
            raise ExportError(f"{spec['name']}: ONNX does not match PyTorch (max err {parity['max_abs_err']:.3g}, "
                              f"min cosine {parity['min_cosine']:.6f})")
        if quant != "fp32" and spec["name"] in ("memory_clip", "vlm_vision"):
            fp32 = path.with_name(path.stem + ".fp32.onnx")
            os.replace(path, fp32)
            quantize_dynamic_int8(fp32, path, per_channel=True, external_data=big)
            qs, fs = session(path), session(fp32)
            worst_err, worst_cos = 0.0, 1.0
            for case in spec["cases"]:
                for a, b in zip(fs.run(None, case), qs.run(None, case)):
                    e, c = compare(a, b)
                    worst_err, worst_cos = worse(worst_err, e), worse(worst_cos, c, larger_is_worse=False)
            parity = {"fp32_vs_torch": parity, "int8_vs_fp32": {"vs": "fp32", "max_abs_err": worst_err,
                                                                "min_cosine": worst_cos}}
            for f in [fp32, *external_files(fp32)]:
                f.unlink()
        finish(spec["name"], path, spec["source"], parity, t0)

    # embedding table, tokenizer, decoder
    t0 = time.time()
    table = m.llm.get_input_embeddings().weight.detach().float().numpy()
    np.save(root / "embed_tokens.npy", table.astype(np.float32 if quant == "fp32" else np.float16))
    p = root / "embed_tokens.npy"
    artifacts["embed_tokens"] = {"path": p.name, "sha256": _sha(p), "inputs": [], "outputs": [],
                                 "metadata": {**base_meta, "dynam3d.source": m.source["llm"]},
                                 "parity": {"exact": True}, "size_bytes": p.stat().st_size,
                                 "shape": list(table.shape), "dtype": str(np.load(p, mmap_mode="r").dtype)}
    progress("embed_tokens", {"seconds": round(time.time() - t0, 1), "size_bytes": p.stat().st_size, "parity": {}})
    t0 = time.time()
    tok_dir = root / "tokenizer"
    m.tokenizer.save_pretrained(str(tok_dir))
    cfg_path = tok_dir / "tokenizer_config.json"
    cfg = json.loads(cfg_path.read_text())
    if getattr(m.tokenizer, "chat_template", None):
        cfg["chat_template"] = m.tokenizer.chat_template
    cfg_path.write_text(json.dumps(cfg, indent=2))
    for fname in ("tokenizer.json", "tokenizer_config.json"):
        shutil.move(str(tok_dir / fname), str(root / fname))
    shutil.rmtree(tok_dir)
    artifacts["tokenizer"] = {"path": "tokenizer.json", "sha256": _sha(root / "tokenizer.json"), "inputs": [],
                              "outputs": [], "metadata": {"dynam3d.source": m.source["llm"]}, "parity": {},
                              "external_data": [{"path": "tokenizer_config.json",
                                                 "sha256": _sha(root / "tokenizer_config.json")}],
                              "size_bytes": (root / "tokenizer.json").stat().st_size}
    progress("tokenizer", {"seconds": round(time.time() - t0, 1), "size_bytes": artifacts["tokenizer"]["size_bytes"],
                           "parity": {}})

    t0 = time.time()
    facts = decoder_facts(m.llm)
    path = root / "decoder.onnx"
    big_dec = big and facts["hidden_size"] * facts["hidden_size"] * facts["num_layers"] * 12 * 4 > 1.5e9
    dec.export_decoder(m.llm, path, external_data=big_dec)
    n_prompts = 10 if pr.name == "demo" else 3
    prompts = dec.prompt_embeds(m.tokenizer, table, n_prompts=n_prompts, n_3d=8)
    fs = session(path)
    parity = dec.decoder_parity_vs_torch(m.llm, fs, table, prompts)
    if not parity["max_abs_logit_err"] < 1e-2:
        raise ExportError(f"decoder: ONNX logits differ from PyTorch by {parity['max_abs_logit_err']:.3g}")
    if quant != "fp32":
        fp32 = path.with_name("decoder.fp32.onnx")
        os.replace(path, fp32)
        ext = external_files(fp32)
        quantize_matmul_nbits(fp32, path, bits=4 if quant == "int4" else 8, external_data=big_dec)
        fs = session(fp32)
        parity = {"fp32_vs_torch": parity,
                  f"{quant}_vs_fp32": dec.decoder_parity_vs_fp32(fs, session(path), facts, table, prompts)}
        del fs
        for f in [fp32, *ext]:
            f.unlink()
    eos = m.tokenizer.convert_tokens_to_ids([t for t in ("<|im_end|>", "<|end|>", "<|endoftext|>")
                                             if t in m.tokenizer.get_vocab()])
    finish("decoder", path, "llm", parity, t0,
           {"dynam3d.kv_layout": "concat", "dynam3d.decoder": json.dumps(facts, sort_keys=True)})

    if sources.get("fastsam_onnx"):
        from export.fastsam import add_fastsam

        t0 = time.time()
        path = add_fastsam(sources["fastsam_onnx"], root)
        m.source["fastsam"], m.source_sha["fastsam"] = str(sources["fastsam_onnx"]), sha256_of(sources["fastsam_onnx"])
        finish("fastsam", path, "fastsam", {"copied": True}, t0)

    return {
        "format_version": FORMAT_VERSION, "preset": pr.name, "profile": profile, "quant": quant,
        "feature_dim": pr.feature_dim, "hidden_size": facts["hidden_size"],
        "decoder": {**facts, "eos_token_ids": sorted(set(int(i) for i in eos)), "kv_layout": "concat"},
        "preset_config": json.loads(json.dumps(asdict(pr), default=str)),
        "sources": m.source, "sources_sha256": m.source_sha,
        "weights_source": weights_source_of(sources),  # issue 18: runtime Build.weights_source / .compat
        "load_reports": [{"source": r.source, "loaded": len(r.loaded), "missing": r.missing,
                          "unexpected": r.unexpected} for r in m.reports],
        "version": project_version(), "git_revision": _git_revision(), "export_args": args,
        "artifacts": artifacts,
    }
