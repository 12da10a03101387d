"""`dynam3d verify build/NAME`: check a build's hashes and ONNX signatures and print its parity table (no torch).

The decoder's parity is that of the last input position's logits at prefill and at each decode step (the only logits
the graph returns, format 2); a format-1 build is refused by `load_build` with the command that re-exports it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from runtime.artifacts.manifest import BuildError, load_build, verify_build
from runtime.commands.arg_types import float_in

HELP = "check a build's hashes and signatures and print its parity table"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `dynam3d verify`."""
    parser.add_argument("build", type=Path, help="build folder, e.g. build/demo")
    parser.add_argument("--max-abs-err", type=float_in(0.0), default=1e-3,
                        help="fail when an fp32 graph's stored max abs error vs torch exceeds this (dimensionless: "
                             "in the graph output's own units; default 1e-3)")
    parser.add_argument("--min-cosine", type=float_in(-1.0, 1.0), default=0.999,
                        help="fail when a graph's stored min cosine vs its reference is below this (dimensionless, "
                             "in [-1, 1]; default 0.999)")


def _parity_cells(p: dict) -> tuple[str, str, str]:
    """(reference, worst error, agreement/cosine) of one parity entry, flattening fp32/quantized pairs."""
    if "fp32_vs_torch" in p:
        base = _parity_cells(p["fp32_vs_torch"])
        extra = [(k, v) for k, v in p.items() if k != "fp32_vs_torch"]
        k, v = extra[0]
        if "greedy_token_agreement" in v:
            return (f"torch; {k}", f"{base[1]}; rel {v['mean_rel_logit_err']:.3f}",
                    f"{base[2]}; {v['greedy_token_agreement']:.1%} tokens")
        return (f"torch; {k}", f"{base[1]}; {v['max_abs_err']:.2e}", f"{base[2]}; cos {v['min_cosine']:.5f}")
    if "max_abs_logit_err" in p:
        return ("torch", f"{p['max_abs_logit_err']:.2e}",
                f"greedy {p['greedy_sequences_equal']}/{p['prompts']} prompts")
    if "max_abs_err" in p:
        return ("torch", f"{p['max_abs_err']:.2e}", f"cos {p['min_cosine']:.6f}")
    return ("-", "-", "-")


def _parity_ok(p: dict, max_abs: float, min_cos: float) -> bool:
    if "fp32_vs_torch" in p:
        return _parity_ok(p["fp32_vs_torch"], max_abs, min_cos)
    if "max_abs_logit_err" in p:
        return p["max_abs_logit_err"] <= max_abs * 10 and p.get("greedy_agreement", 1.0) == 1.0
    if "max_abs_err" in p:
        return p["max_abs_err"] <= max_abs and p["min_cosine"] >= min_cos
    return True


def main(args: argparse.Namespace) -> int:
    """Print one row per artifact: check result, sizes, parity; exit 1 on any mismatch."""
    results = verify_build(args.build)
    build = load_build(args.build, verify=False)
    print(f"build {build.root}: preset {build.preset}, profile {build.compat}, quant {build.quant}, "
          f"D={build.feature_dim}, H={build.hidden_size}")
    if build.has("decoder"):
        d, outs = build.decoder, build.artifact("decoder").get("outputs", [])
        logits = next((o.get("shape") for o in outs if o.get("name") == "logits"), None)
        print(f"decoder: {d['num_layers']} layers, kv {d['kv_layout']} {d['num_kv_heads']}x{d['head_dim']}, "
              f"context {d['max_context']}, logits {logits} (last input position only)")
    print(f"{'artifact':<20} {'check':<6} {'MB':>8}  {'reference':<18} {'max abs err':<22} agreement")
    bad = 0
    for name, status in results:
        if name not in build.artifacts:  # the build-facts row
            bad += status != "ok"
            print(f"{name:<20} {'ok' if status == 'ok' else 'FAIL':<6}")
            if status != "ok":
                print(f"    {status}")
            continue
        entry = build.artifact(name)
        ref, err, agree = _parity_cells(entry.get("parity", {}))
        ok = status == "ok"
        par_ok = _parity_ok(entry.get("parity", {}), args.max_abs_err, args.min_cosine)
        bad += (not ok) + (not par_ok)
        check = "ok" if ok and par_ok else ("PARITY" if ok else "FAIL")
        print(f"{name:<20} {check:<6} {entry.get('size_bytes', 0) / 1e6:8.2f}  {ref:<18} {err:<22} {agree}")
        if not ok:
            print(f"    {status}")
    if bad:
        raise BuildError(f"{args.build}: {bad} problem(s) found (see the table above)")
    print("all artifacts match the manifest")
    return 0
