"""The export stages of one build, in order: each small graph (fp32 checked against PyTorch, then converted to the
table's recipe and checked against fp32), the embedding table, the tokenizer files, the decoder, and FastSAM when
given. Which recipe each artifact gets comes from export/formats.py `plan` (the artifact x precision x provider table).
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import numpy as np
import torch

from export import decoder as dec
from export.errors import ExportError
from export.onnx_io import export_module
from export.parity import compare, graph_parity, session, worse
from export.presets import Preset
from export.quantize import convert_fp16, quantize_dynamic_int8, quantize_matmul_nbits
from export.writer import ArtifactWriter
from formats import sha256_file as sha_file
from models.llm import decoder_facts


def export_graph(w: ArtifactWriter, root: Path, spec: dict, recipe: str, big: bool) -> None:
    """One spec of `export.specs`: export, parity vs torch, then the table's `recipe` (export/formats.py): fp32 as is,
    fp16 (fp32 I/O) or int8-dynamic, each checked against the fp32 graph."""
    t0 = time.time()
    path = root / f"{spec['name']}.onnx"
    # a converted graph's fp32 source lives in its own folder, so their external-data files never share a name
    fp32 = path if recipe == "fp32" else _scratch(root, spec["name"]) / path.name
    sample = tuple(torch.from_numpy(a) for a in spec["sample"])
    export_module(spec["module"], sample, fp32, spec["inputs"], spec["outputs"], spec["dyn"], external_data=big)
    parity = graph_parity(spec["module"], session(fp32), spec["cases"])
    if parity["min_cosine"] < 0.999 or not np.isfinite(parity["max_abs_err"]):
        raise ExportError(f"{spec['name']}: ONNX does not match PyTorch (max err {parity['max_abs_err']:.3g}, "
                          f"min cosine {parity['min_cosine']:.6f})")
    if recipe != "fp32":
        if recipe == "fp16":
            convert_fp16(fp32, path, keep_io_types=True, external_data=big)
        elif recipe == "int8-dynamic":
            quantize_dynamic_int8(fp32, path, per_channel=True, external_data=big)
        else:
            raise ExportError(f"{spec['name']}: recipe {recipe!r} is not one this stage makes")
        qs, fs = session(path, fp16=recipe.startswith("fp16")), session(fp32)
        worst_err, worst_cos = 0.0, 1.0
        for case in spec["cases"]:
            for a, b in zip(fs.run(None, case), qs.run(None, case)):
                e, c = compare(a, np.asarray(b, np.float32))
                worst_err, worst_cos = worse(worst_err, e), worse(worst_cos, c, larger_is_worse=False)
        key = "int8_vs_fp32" if recipe == "int8-dynamic" else f"{recipe}_vs_fp32"
        parity = {"fp32_vs_torch": parity, key: {"vs": "fp32", "recipe": recipe, "max_abs_err": worst_err,
                                                 "min_cosine": worst_cos}}
        del qs, fs
        shutil.rmtree(fp32.parent)
    w.finish(spec["name"], path, spec["source"], parity, t0)


def _scratch(root: Path, name: str) -> Path:
    """An empty folder for the intermediate graphs of one artifact (removed once the artifact is written)."""
    d = root / f".{name}-intermediate"
    shutil.rmtree(d, ignore_errors=True)
    d.mkdir()
    return d


def write_embed_table(w: ArtifactWriter, root: Path, recipe: str) -> np.ndarray:
    """`embed_tokens.npy` in the table's recipe (fp32 or fp16); returns the fp32 table."""
    t0 = time.time()
    table = w.m.llm.get_input_embeddings().weight.detach().float().numpy()
    np.save(root / "embed_tokens.npy", table.astype(np.float32 if recipe == "fp32" else np.float16))
    p = root / "embed_tokens.npy"
    entry = {"path": p.name, "sha256": sha_file(p), "inputs": [], "outputs": [],
             "metadata": {**w.base_meta, "dynam3d.source": w.m.source["llm"]},
             "parity": {"exact": True}, "size_bytes": p.stat().st_size,
             "shape": list(table.shape), "dtype": str(np.load(p, mmap_mode="r").dtype)}
    w.add("embed_tokens", entry, t0, {})
    return table


def write_tokenizer(w: ArtifactWriter, root: Path) -> None:
    """`tokenizer.json` + `tokenizer_config.json` (with the chat template) at the build's top level."""
    t0 = time.time()
    tok_dir = root / "tokenizer"
    w.m.tokenizer.save_pretrained(str(tok_dir))
    cfg_path = tok_dir / "tokenizer_config.json"
    cfg = json.loads(cfg_path.read_text())
    if getattr(w.m.tokenizer, "chat_template", None):
        cfg["chat_template"] = w.m.tokenizer.chat_template
    cfg_path.write_text(json.dumps(cfg, indent=2))
    for fname in ("tokenizer.json", "tokenizer_config.json"):
        shutil.move(str(tok_dir / fname), str(root / fname))
    shutil.rmtree(tok_dir)
    entry = {"path": "tokenizer.json", "sha256": sha_file(root / "tokenizer.json"), "inputs": [],
             "outputs": [], "metadata": {"dynam3d.source": w.m.source["llm"]}, "parity": {},
             "external_data": [{"path": "tokenizer_config.json", "sha256": sha_file(root / "tokenizer_config.json")}],
             "size_bytes": (root / "tokenizer.json").stat().st_size}
    w.add("tokenizer", entry, t0)


def export_decoder_stage(w: ArtifactWriter, root: Path, pr: Preset, quant: str, recipe: str, table: np.ndarray
                         ) -> tuple[dict, list[int]]:
    """`decoder.onnx`: fp32 parity vs torch, then the table's `recipe` (fp16, nbits8/4 = MatMulNBits on the fp32
    graph, fp16+nbits8/4 = MatMulNBits on the fp16 graph) checked against fp32 under `{quant}_vs_fp32`; returns
    (facts, eos ids)."""
    t0 = time.time()
    m = w.m
    facts = decoder_facts(m.llm)
    path = root / "decoder.onnx"
    big_dec = pr.name == "paper" and facts["hidden_size"] * facts["hidden_size"] * facts["num_layers"] * 12 * 4 > 1.5e9
    scratch = _scratch(root, "decoder") if recipe != "fp32" else None
    fp32 = path if scratch is None else scratch / "decoder.onnx"
    dec.export_decoder(m.llm, fp32, external_data=big_dec)
    n_prompts = 10 if pr.name == "demo" else 3
    prompts = dec.prompt_embeds(m.tokenizer, table, n_prompts=n_prompts, n_3d=8)
    fs = session(fp32)
    parity = dec.decoder_parity_vs_torch(m.llm, fs, table, prompts)
    if not parity["max_abs_logit_err"] < 1e-2:
        raise ExportError(f"decoder: ONNX logits differ from PyTorch by {parity['max_abs_logit_err']:.3g}")
    del fs
    if scratch is not None:
        src = fp32
        if recipe.startswith("fp16"):
            src = path if recipe == "fp16" else scratch / "decoder.fp16.onnx"
            convert_fp16(fp32, src, keep_io_types=False, external_data=big_dec)
        if "nbits" in recipe:
            quantize_matmul_nbits(src, path, bits=int(recipe[-1]), external_data=big_dec)
        fs = session(fp32)
        par_q = dec.decoder_parity_vs_fp32(fs, session(path, fp16=recipe.startswith("fp16")), facts, table, prompts)
        parity = {"fp32_vs_torch": parity, f"{quant}_vs_fp32": {**par_q, "recipe": recipe}}
        del fs
        shutil.rmtree(scratch)
    eos = m.tokenizer.convert_tokens_to_ids([t for t in ("<|im_end|>", "<|end|>", "<|endoftext|>")
                                             if t in m.tokenizer.get_vocab()])
    w.finish("decoder", path, "llm", parity, t0,
             {"dynam3d.kv_layout": "concat", "dynam3d.decoder": json.dumps(facts, sort_keys=True),
              "dynam3d.recipe": recipe})
    return facts, eos


def add_fastsam_stage(w: ArtifactWriter, root: Path, fastsam_onnx: Path) -> None:
    """Copy a checked FastSAM ONNX into the build."""
    from export.fastsam import add_fastsam

    t0 = time.time()
    path = add_fastsam(fastsam_onnx, root)
    w.m.source["fastsam"], w.m.source_sha["fastsam"] = str(fastsam_onnx), sha_file(fastsam_onnx)
    w.finish("fastsam", path, "fastsam", {"copied": True}, t0)
