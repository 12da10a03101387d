"""Export benchmark -> bench/results/export.json.

For every artifact of a preset (default demo) and each precision it is built at: file size, latency in onnxruntime
and in PyTorch measured in the same run with the same warm-up and statistic (p50, p95 beside; `ort_over_torch` =
ORT p50 / torch p50), and parity. For the
decoder (SmolLM2 demo, and a paper-width Llama/Phi-3 layer stack with random weights at 2 and 4 of its 32 layers):
prefill ms for an 800-token prompt and decode ms per token at ~800 context, at fp32 / int8 (MatMulNBits and
quantize_dynamic, measured against each other) / int4, plus the linear extrapolation to 32 layers.

    .venv/bin/python -m bench.export [--preset demo] [--skip-paper] [--repeats N] [--prefill 800]
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from bench.common import BenchRun, percentiles_ms, summary_ms
from export import decoder as dec
from export.onnx_io import export_module
from export.parity import compare, graph_parity, session
from export.pipeline import _artifact_specs, _Models
from export.presets import get_preset
from export.quantize import quantize_dynamic_int8, quantize_matmul_nbits
from models.llm import decoder_facts, random_llama

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "bench" / "results" / "export.json"
CODE_PATHS = ("bench/export.py", "export", "models")


def _size(path: Path) -> int:
    extra = [p for p in path.parent.iterdir() if p.name.startswith(path.name) and p != path]
    return path.stat().st_size + sum(p.stat().st_size for p in extra)


def bench_artifacts(preset: str, m: _Models, work: Path, repeats: int) -> list[dict]:
    """Each small graph and CLIP tower: fp32 (and int8 for the two vision towers) vs torch eager."""
    pr = get_preset(preset)
    rows = []
    for spec in _artifact_specs(m, pr, np.random.default_rng(0)):
        path = work / f"{spec['name']}.onnx"
        sample = tuple(torch.from_numpy(a) for a in spec["sample"])
        export_module(spec["module"], sample, path, spec["inputs"], spec["outputs"], spec["dyn"])
        case = spec["cases"][0]
        tin = [torch.from_numpy(v) for v in case.values()]
        with torch.no_grad():
            torch_t = percentiles_ms(lambda f=spec["module"], t=tin: f(*t), repeats)
        torch_ms = torch_t["p50"]
        variants = [("fp32", path)]
        if spec["name"] in ("memory_clip", "vlm_vision"):
            q = work / f"{spec['name']}.int8.onnx"
            quantize_dynamic_int8(path, q, per_channel=True)
            variants.append(("int8", q))
        fs = session(path)
        for prec, p in variants:
            s = session(p)
            ort_t = percentiles_ms(lambda s=s, c=case: s.run(None, c), repeats)
            ort_ms = ort_t["p50"]
            if prec == "fp32":
                par = graph_parity(spec["module"], s, spec["cases"])
                parity = {"vs": "torch", "max_abs_err": par["max_abs_err"], "min_cosine": par["min_cosine"]}
            else:
                errs = [compare(a, b) for a, b in zip(fs.run(None, case), s.run(None, case))]
                parity = {"vs": "fp32", "max_abs_err": max(e for e, _ in errs), "min_cosine": min(c for _, c in errs)}
            rows.append({"artifact": spec["name"], "preset": preset, "precision": prec, "size_mb": _size(p) / 1e6,
                         "input": {k: list(v.shape) for k, v in case.items()}, "ort_ms_p50": ort_ms,
                         "ort_ms_p95": ort_t["p95"], "torch_ms_p50": torch_ms, "torch_ms_p95": torch_t["p95"],
                         "ort_over_torch": ort_ms / torch_ms, "parity": parity})
            print(f"{preset:5s} {spec['name']:20s} {prec:5s} {rows[-1]['size_mb']:8.2f} MB  ort {ort_ms:8.2f} ms  "
                  f"torch {torch_ms:8.2f} ms  x{ort_ms / torch_ms:.2f}", flush=True)
    return rows


def _decoder_timing(decoder, hidden: int, prefill: int, decode_steps: int, repeats: int) -> dict[str, float]:
    """Prefill and per-token decode ms of one decoder (ORT or torch: the same procedure and statistic for both).

    Prefill: one untimed warm-up prefill, then p50/p95 over `repeats` timed prefills of the same prompt. Decode:
    after a fresh prefill, `decode_steps` single-token steps at ~`prefill` context, the first two untimed (warm-up),
    p50/p95 over the rest.
    """
    emb = (np.random.default_rng(0).standard_normal((1, prefill, hidden)) * 0.02).astype(np.float32)

    def run_prefill() -> None:
        decoder.reset()
        decoder.step(emb)

    pre = percentiles_ms(run_prefill, max(1, repeats), warmup=1)
    run_prefill()
    one = emb[:, :1]
    ts = []
    for _ in range(decode_steps):
        t0 = time.perf_counter()
        decoder.step(one)
        ts.append(time.perf_counter() - t0)
    dcd = summary_ms(ts[2:])
    return {"prefill_ms_p50": pre["p50"], "prefill_ms_p95": pre["p95"], "decode_ms_p50": dcd["p50"],
            "decode_ms_p95": dcd["p95"]}


def bench_decoder(label: str, model, tokenizer, work: Path, prefill: int, decode_steps: int, repeats: int,
                  parity_prompts: int) -> list[dict]:
    """fp32 / int8 NBits / int8 quantize_dynamic / int4 of one decoder: size, prefill, decode, parity vs fp32."""
    facts = decoder_facts(model)
    big = facts["hidden_size"] >= 2048
    fp32 = work / f"{label}.fp32.onnx"
    t0 = time.time()
    dec.export_decoder(model, fp32, external_data=big)
    export_s = time.time() - t0
    variants = {"fp32": fp32}
    variants["int8_nbits"] = quantize_matmul_nbits(fp32, work / f"{label}.int8.onnx", bits=8, external_data=big)
    variants["int8_dynamic"] = quantize_dynamic_int8(fp32, work / f"{label}.int8dyn.onnx", per_channel=False,
                                                     external_data=big)
    variants["int4_nbits"] = quantize_matmul_nbits(fp32, work / f"{label}.int4.onnx", bits=4, external_data=big)
    table = model.get_input_embeddings().weight.detach().float().numpy()
    prompts = dec.prompt_embeds(tokenizer, table, n_prompts=parity_prompts, n_3d=8)
    with torch.no_grad():
        t = _decoder_timing(dec.TorchDecoder(model), facts["hidden_size"], prefill, decode_steps, max(1, repeats // 3))
    fs = session(fp32)
    rows = []
    for prec, path in variants.items():
        s = session(path)
        o = _decoder_timing(dec.OrtDecoder(s, facts), facts["hidden_size"], prefill, decode_steps, max(1, repeats // 3))
        pre, dcd, t_pre, t_dec = o["prefill_ms_p50"], o["decode_ms_p50"], t["prefill_ms_p50"], t["decode_ms_p50"]
        if prec == "fp32":
            par = dec.decoder_parity_vs_torch(model, s, table, prompts[:2], decode_steps=5, greedy_steps=6)
        else:
            par = dec.decoder_parity_vs_fp32(fs, s, facts, table, prompts)
        rows.append({"decoder": label, "layers": facts["num_layers"], "hidden": facts["hidden_size"],
                     "precision": prec, "size_mb": _size(path) / 1e6, "prefill_tokens": prefill,
                     "prefill_ms": pre, "prefill_ms_p95": o["prefill_ms_p95"], "decode_ms_per_token": dcd,
                     "decode_ms_per_token_p95": o["decode_ms_p95"], "torch_prefill_ms": t_pre,
                     "torch_prefill_ms_p95": t["prefill_ms_p95"], "torch_decode_ms_per_token": t_dec,
                     "torch_decode_ms_per_token_p95": t["decode_ms_p95"], "prefill_ort_over_torch": pre / t_pre,
                     "decode_ort_over_torch": dcd / t_dec, "parity": par, "fp32_export_s": export_s})
        print(f"{label:10s} L={facts['num_layers']:2d} {prec:12s} {rows[-1]['size_mb']:9.1f} MB  prefill {pre:9.1f} "
              f"ms  decode {dcd:7.2f} ms/tok  (torch {t_pre:.0f} / {t_dec:.1f})", flush=True)
        del s
    return rows


def extrapolate(rows: list[dict], target_layers: int = 32) -> list[dict]:
    """Two-point linear fit cost = a + b * layers per precision (a = lm_head and fixed cost)."""
    out = []
    for prec in sorted({r["precision"] for r in rows}):
        pts = sorted((r for r in rows if r["precision"] == prec), key=lambda r: r["layers"])
        if len(pts) < 2:
            continue
        lo, hi = pts[0], pts[-1]
        est = {}
        for key in ("size_mb", "prefill_ms", "decode_ms_per_token"):
            b = (hi[key] - lo[key]) / (hi["layers"] - lo["layers"])
            # more layers measured faster: contention swamped the per-layer cost, so no extrapolation is honest
            est[key] = lo[key] + b * (target_layers - lo["layers"]) if b > 0 else None
        out.append({"precision": prec, "layers": target_layers, "from_layers": [lo["layers"], hi["layers"]], **est,
                    "note": "linear fit a + b*layers; None where the 4-layer run was not slower than the 2-layer run"})
        if None in est.values():
            print(f"paper x{target_layers} {prec:12s} not extrapolated (timings too noisy)", flush=True)
            continue
        print(f"paper x{target_layers} {prec:12s} ~{est['size_mb']:8.0f} MB  prefill ~{est['prefill_ms']:8.0f} ms  "
              f"decode ~{est['decode_ms_per_token']:6.1f} ms/tok", flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="demo", help="preset whose artifacts are timed (tiny|demo)")
    ap.add_argument("--skip-paper", action="store_true", help="skip the paper-width 2/4-layer decoder")
    ap.add_argument("--repeats", type=int, default=10, help="timed repeats per measurement")
    ap.add_argument("--prefill", type=int, default=800, help="prompt length for the prefill timing")
    ap.add_argument("--decode-steps", type=int, default=16, help="decode steps timed after the prefill")
    args = ap.parse_args()
    torch.set_num_threads(os.cpu_count() or 1)
    t_start = time.time()
    run = BenchRun.start()
    work = Path(tempfile.mkdtemp(prefix="bench-export-", dir=REPO / "build" if (REPO / "build").exists() else None))
    result: dict = {"machine": {"platform": platform.platform(), "processor": platform.processor(),
                                "cpus": os.cpu_count(), "torch_threads": torch.get_num_threads()},
                    "preset": args.preset}
    try:
        m = _Models(get_preset(args.preset), {}, random_init=True, llm_layers=None)
        result["artifacts"] = bench_artifacts(args.preset, m, work / "art", args.repeats)
        if args.preset != "demo":
            m = _Models(get_preset("demo"), {}, random_init=True, llm_layers=None)
        result["decoder"] = bench_decoder("smollm2", m.llm, m.tokenizer, work / "dec", args.prefill,
                                          args.decode_steps, args.repeats, parity_prompts=10)
        if not args.skip_paper:
            paper = []
            spec = get_preset("paper").llm
            for layers in (2, 4):
                model = random_llama(spec.hidden, layers, spec.heads, spec.kv_heads, spec.intermediate, spec.vocab,
                                     spec.max_context, spec.rope_theta, seed=0)
                paper += bench_decoder(f"paper{layers}", model, None, work / f"p{layers}", args.prefill,
                                       args.decode_steps, max(3, args.repeats // 3), parity_prompts=3)
                del model
                shutil.rmtree(work / f"p{layers}", ignore_errors=True)
            result["paper_decoder"] = paper
            result["paper_decoder_extrapolated_32_layers"] = extrapolate(paper)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    result["seconds"] = round(time.time() - t_start, 1)
    # provenance.machine.others_cpu_share: the timings are only comparable when it is near 0
    run.write(RESULTS, result, CODE_PATHS, extra_versions=("torch", "onnx"))
    print(f"wrote {RESULTS} in {result['seconds']} s")


if __name__ == "__main__":
    main()
