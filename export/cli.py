"""`dynam3d export`: checkpoints -> a verified ONNX build, one progress line per artifact and a final table."""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

from export.formats import help_text, table

HELP = "export checkpoints into a verified ONNX build (needs the [export] extra)"


def _positive_int(text: str) -> int:
    """--llm-layers N: checked while parsing, before minutes of export (export never imports runtime)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `dynam3d export`."""
    parser.add_argument("--preset", choices=["tiny", "demo", "paper"], default="demo",
                        help="size preset: tiny (random, seconds), demo (SmolLM2-135M), paper (real sizes)")
    parser.add_argument("--quant", choices=table()["precisions"], default="fp32",
                        help="build precision; what it means for each artifact on each provider is the table below")
    parser.add_argument("--providers", default="cpu",
                        help="execution providers the build is for, in order of preference, comma separated "
                             f"({', '.join(table()['providers'])}); each artifact gets the recipe of the first one "
                             "that may run it (default cpu)")
    parser.epilog = help_text()
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument("--out", type=Path, required=True, help="output folder, e.g. build/demo")
    parser.add_argument("--force", action="store_true", help="replace --out if it exists")
    parser.add_argument("--compat", choices=["reference", "paper"], default=None,
                        help="compat profile recorded in the manifest (default: reference with --vln-ckpt, else paper)")
    parser.add_argument("--dynam3d-ckpt", type=Path, help="dynam3d.pth or a VLN/pre-training checkpoint")
    parser.add_argument("--clip", type=Path, help="OpenAI ViT-L-14-336px.pt or an HF clip-vit-large-patch14-336 folder")
    parser.add_argument("--vln-ckpt", type=Path, help="VLN checkpoint ckpt.iter{N}.pth (heads, vision tower)")
    parser.add_argument("--llm", type=Path, help="decoder: a Llama .gguf file or an HF folder (default per preset)")
    parser.add_argument("--fastsam-onnx", type=Path, help="FastSAM ONNX exported with ultralytics (optional)")
    parser.add_argument("--random-init", action="store_true", help="paper preset without checkpoints (for sizing)")
    parser.add_argument("--llm-layers", type=_positive_int, help="random-init decoder with N layers (e.g. 4 of 32)")


def _fmt_parity(p: dict) -> str:
    if not p:
        return "-"
    if "fp32_vs_torch" in p:
        q = {k: v for k, v in p.items() if k != "fp32_vs_torch"}
        (name, v), = q.items()
        if "greedy_token_agreement" in v:
            return (f"{_fmt_parity(p['fp32_vs_torch'])}; {name}: rel {v['mean_rel_logit_err']:.3f} "
                    f"agree {v['greedy_token_agreement']:.0%}")
        return f"{_fmt_parity(p['fp32_vs_torch'])}; {name}: max|d| {v['max_abs_err']:.2e} cos {v['min_cosine']:.5f}"
    if "max_abs_logit_err" in p:
        return f"max|dlogit| {p['max_abs_logit_err']:.2e} greedy {p['greedy_sequences_equal']}/{p['prompts']}"
    if "max_abs_err" in p:
        return f"max|d| {p['max_abs_err']:.2e} cos {p['min_cosine']:.6f}"
    return ", ".join(f"{k}={v}" for k, v in p.items())


def main(args: argparse.Namespace) -> int:
    """Run the export; print a line per artifact and a final size/parity table."""
    from tqdm import tqdm

    from export.pipeline import export_build

    for noisy in ("onnxruntime", "onnx_ir", "onnxscript", "torch.onnx", "transformers"):
        logging.getLogger(noisy).setLevel(logging.WARNING)
    t0 = time.time()
    rows: list[tuple[str, int, float, str]] = []

    # a live bar on a terminal (none in logs and tests: tqdm turns itself off without a TTY); the lines stay
    bar = tqdm(desc="export", unit="artifact", disable=None, leave=False)

    def progress(name: str, info: dict) -> None:
        rows.append((name, info["size_bytes"], info["seconds"], _fmt_parity(info["parity"])))
        bar.update(1)
        bar.set_postfix_str(name)
        bar.write(f"[{len(rows):2d}] {name:<20} {info['size_bytes'] / 1e6:9.2f} MB {info['seconds']:6.1f} s  "
                  f"{rows[-1][3]}")

    with bar:
        out = export_build(preset=args.preset, out=args.out, quant=args.quant, force=args.force, profile=args.compat,
                           random_init=args.random_init, llm_layers=args.llm_layers, progress=progress,
                           providers=args.providers,
                           dynam3d_ckpt=args.dynam3d_ckpt, clip=args.clip, vln_ckpt=args.vln_ckpt, llm=args.llm,
                           fastsam_onnx=args.fastsam_onnx)
    print(f"\n{'artifact':<20} {'MB':>9} {'s':>6}  parity", file=sys.stdout)
    for name, size, secs, par in rows:
        print(f"{name:<20} {size / 1e6:9.2f} {secs:6.1f}  {par}")
    total = sum(r[1] for r in rows)
    print(f"{'total':<20} {total / 1e6:9.2f} {time.time() - t0:6.1f}  -> {out}")
    return 0
