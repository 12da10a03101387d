"""Policy benchmark: per-step prefill/decode cost at fp32/int8/int4 for the tiny and demo builds, constrained vs
unconstrained decoding over the same prompts, and parse rates. Writes bench/results/policy.json.

The baselines measured in the same run are unconstrained greedy decoding on the same 50 prompts, twice: as the
reference's `generate` runs it (stops at the end marker or after 20 new tokens: with an untrained model that is
usually the cap), and with a "\n" stop as well (the action is one line, so a fair decoder stops at the line's end).
`constrained_speedup` = unconstrained total / constrained total, for each baseline. Every output is scored twice:
by the strict grammar (`is_grammatical`) and by the production parser (`parse_action`, as `Policy.step` reads it),
whose reading is "motion", "stop" (the text says stop), "fallback_stop" (no action in the text, STOP chosen) or
"unparsable"; `production_parse_rate` counts motion and stop.
Builds are exported once into build/test-cache/<preset>-<quant> and reused while they verify.

`--compare-old-decoder build/OLD/decoder.onnx` instead measures the decoder contract change side by side in one run
(-> bench/results/policy_lastlogits.json): the format-1 graph that returns logits [1,S,V] for every position against
the demo build's [1,1,V] graph, prefill ms of the same ~680-token prompts and whole `Policy.step` ms, alternated
call by call, with the chosen actions and the last-position logits compared.

    .venv/bin/python -m bench.policy [--presets tiny demo] [--quants fp32 int8 int4]
    .venv/bin/python -m bench.policy --compare-old-decoder build/demo-fp32-allpos/decoder.onnx [--repeats 7]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from bench.common import BenchRun, cpu_snapshot, others_share
from runtime.artifacts.manifest import load_build
from runtime.artifacts.sessions import SessionFactory
from runtime.policy.actions import ActionParseError, is_grammatical, parse_action
from runtime.policy.decoder import ValuesDecoder as OrtDecoder  # format-1 graphs: the host-side driver
from runtime.policy.generate import greedy
from runtime.policy.policy import Policy, PolicyInput, StepStats

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "bench" / "results" / "policy.json"
CODE_PATHS = ("bench/policy.py", "runtime/policy", "runtime/artifacts", "export", "models")
WORDS = ["go", "to", "the", "kitchen", "turn", "left", "right", "walk", "past", "sofa", "stop", "at", "door", "red",
         "chair", "table", "hallway", "exit", "bedroom", "stairs", "wait", "near", "window", "and", "then"]


def get_build(preset: str, quant: str):
    from tools.build_cache import cached_build

    return load_build(cached_build(preset, quant))


def random_input(rng: np.random.Generator, feature_dim: int) -> PolicyInput:
    """A random step: random image tensor and cell geometry, 0-30 instances within 5 m, 0-10 zones."""
    ni, nz = int(rng.integers(0, 31)), int(rng.integers(0, 11))
    return PolicyInput(
        instruction=" ".join(rng.choice(WORDS, size=int(rng.integers(5, 40)))),
        pixel_values=rng.normal(size=(1, 3, 336, 336)).astype(np.float32),
        patch_pos=np.concatenate([rng.uniform(-3, 3, (576, 3)), np.sin(rng.uniform(-1, 1, (576, 1))),
                                  np.cos(rng.uniform(-1, 1, (576, 1))), rng.uniform(0, 1, (576, 1))], 1),
        instance_features=rng.normal(size=(ni, feature_dim)).astype(np.float32),
        instance_positions=rng.uniform(-3.5, 3.5, (ni, 3)).astype(np.float32),
        zone_features=rng.normal(size=(nz, feature_dim)).astype(np.float32),
        zone_positions=rng.uniform(-30, 30, (nz, 3)).astype(np.float32),
    )


def _p50(values: list[float]) -> float:
    return round(statistics.median(values), 3) if values else float("nan")


def _p95(values: list[float]) -> float:
    return round(float(np.percentile(values, 95)), 3) if values else float("nan")


MODES = ("constrained", "unconstrained", "unconstrained_newline_stop")


def newline_stop_ids(policy: Policy) -> set[int]:
    """The policy's stop ids plus every token whose text contains a line break (the "\n" stop string)."""
    vocab = policy.tokenizer.get_vocab_size()
    return set(policy.stop_ids) | {i for i in range(vocab) if "\n" in policy.tokenizer.decode([i])}


def production_reading(text: str) -> str:
    """How the production parser reads a generated text: motion, stop, fallback_stop or unparsable."""
    try:
        action = parse_action(text)
    except ActionParseError:
        return "unparsable"
    if not action.stop:
        return "motion"
    return "stop" if "stop" in text else "fallback_stop"


def generate_mode(policy: Policy, embeds: np.ndarray, mode: str, newline_ids: set[int], prefix: tuple | None = None):
    """(generation, text) of one prompt in one decoding mode; the newline mode's text is cut at its first line."""
    if mode == "unconstrained_newline_stop":
        gen = greedy(policy.decoder, policy.embed_table, embeds, policy.config.max_new_tokens, newline_ids,
                     prefix=prefix)
        return gen, policy.decode_text(gen.token_ids).split("\n", 1)[0]
    gen = policy.generate(embeds, constrained_mode=(mode == "constrained"), prefix=prefix)
    return gen, policy.decode_text(gen.token_ids)


def score(texts: list[str]) -> dict:
    """Strict-grammar rate, production-parser rate and the count of each production reading."""
    readings = [production_reading(t) for t in texts]
    n = max(1, len(texts))
    return {"parse_rate": sum(is_grammatical(t) for t in texts) / n,
            "production_parse_rate": sum(r in ("motion", "stop") for r in readings) / n,
            "production_readings": {k: readings.count(k) for k in ("motion", "stop", "fallback_stop", "unparsable")}}


def measure(policy: Policy, inputs: list[tuple[PolicyInput, list[str]]], mode: str, newline_ids: set[int]) -> dict:
    """Decode every prompt (same embeddings for every mode); per-step stats and both parse scores."""
    rows = []
    for inp, history in inputs:
        policy.history.load(history)
        stats = StepStats()
        t0 = time.perf_counter()
        _, embeds = policy.build_embeds(inp, stats)
        gen, text = generate_mode(policy, embeds, mode, newline_ids)
        total = (time.perf_counter() - t0) * 1e3
        rows.append({"prefill_ms": gen.prefill_ms, "decode_calls": gen.decode_calls, "decode_ms": gen.decode_ms,
                     "total_ms": total, "tokens_ms": stats.tokens_ms, "prompt_tokens": stats.prompt_tokens,
                     "new_tokens": len(gen.token_ids), "grammatical": is_grammatical(text), "text": text})
    return {
        "n": len(rows),
        "prefill_ms_p50": _p50([r["prefill_ms"] for r in rows]),
        "decode_ms_p50": _p50([r["decode_ms"] for r in rows]),
        "total_ms_p50": _p50([r["total_ms"] for r in rows]),
        "total_ms_p95": _p95([r["total_ms"] for r in rows]),
        "total_ms_sum": round(sum(r["total_ms"] for r in rows), 1),
        "tokens_ms_p50": _p50([r["tokens_ms"] for r in rows]),
        "decode_calls_p50": _p50([r["decode_calls"] for r in rows]),
        "decode_calls_max": max(r["decode_calls"] for r in rows),
        "decode_ms_per_call_p50": _p50([r["decode_ms"] / r["decode_calls"] for r in rows if r["decode_calls"]]),
        "new_tokens_p50": _p50([r["new_tokens"] for r in rows]),
        "tokens_in_prompt_p50": _p50([r["prompt_tokens"] for r in rows]),
        **score([r["text"] for r in rows]),
        "examples": sorted({r["text"] for r in rows})[:8],
    }


def make_inputs(rng: np.random.Generator, feature_dim: int, n: int) -> list[tuple[PolicyInput, list[str]]]:
    hist_pool = ["none\n", "stop.\n", "turn left 2 steps, move 3 steps.\n", "turn right 1 steps, move 4 steps.\n",
                 "turn left 0 steps, move 6 steps.\n"]
    return [(random_input(rng, feature_dim), [str(h) for h in rng.choice(hist_pool, 4)]) for _ in range(n)]


def shared_prefix_groups(policy: Policy, feature_dim: int, views: int, per_view: int, seed: int) -> list[tuple]:
    """`views` random views/memories, each with `per_view` random instructions and histories.

    Prompts of one view share every position up to the instruction (view, memory tokens, "Instruction:"): that
    prefix is prefilled once and each input runs only its own tail from the KV snapshot. Returns
    [(snapshot, [embeds, ...]), ...].
    """
    rng = np.random.default_rng(seed)
    groups = []
    for _ in range(views):
        inputs = make_inputs(rng, feature_dim, per_view)
        view = inputs[0][0]
        embeds = []
        for inp, history in inputs:
            inp.pixel_values, inp.patch_pos = view.pixel_values, view.patch_pos
            inp.instance_features, inp.instance_positions = view.instance_features, view.instance_positions
            inp.zone_features, inp.zone_positions = view.zone_features, view.zone_positions
            policy.history.load(history)
            embeds.append(policy.build_embeds(inp, StepStats())[1])
        shared = min(len(e) for e in embeds)
        for e in embeds[1:]:
            same = np.all(e[:shared] == embeds[0][:shared], axis=1)
            shared = shared if same.all() else int(np.argmin(same))
        if shared <= 576:
            raise RuntimeError("prompts of one view should share the patch and memory tokens")
        policy.decoder.prefill(embeds[0][: shared - 1])
        groups.append((policy.decoder.snapshot(), embeds))
    return groups


def parse_rates(policy: Policy, groups: list[tuple], n_unconstrained: int, newline_ids: set[int]) -> dict:
    """Parse scores of constrained output on every input, of both unconstrained baselines on the first n per view."""
    texts: dict[str, list[str]] = {m: [] for m in MODES}
    calls: dict[str, list[int]] = {m: [] for m in MODES}
    per_view = max(1, n_unconstrained // max(1, len(groups)))
    for prefix, embeds in groups:
        for i, e in enumerate(embeds):
            for mode in MODES if i < per_view else MODES[:1]:
                gen, text = generate_mode(policy, e, mode, newline_ids, prefix=prefix)
                texts[mode].append(text)
                calls[mode].append(gen.decode_calls)
    out: dict = {f"n_{m}": len(texts[m]) for m in MODES}
    for mode in MODES:
        sc = score(texts[mode])
        out[f"{mode}_parse_rate"] = sc["parse_rate"]
        out[f"{mode}_production_parse_rate"] = sc["production_parse_rate"]
        out[f"{mode}_production_readings"] = sc["production_readings"]
        out[f"{mode}_decode_calls_p50"] = _p50(calls[mode])
        out[f"{mode}_decode_calls_max"] = max(calls[mode])
        out[f"{mode}_examples"] = sorted(set(texts[mode]))[:6]
    return out


def bench_build(preset: str, quant: str, n_prompts: int, n_parse: int, seed: int, n_unconstrained: int = 200
                ) -> dict:
    t0 = time.perf_counter()
    build = get_build(preset, quant)
    sessions = SessionFactory(build)
    policy = Policy(build, sessions)
    setup_s = time.perf_counter() - t0
    rng = np.random.default_rng(seed)
    inputs = make_inputs(rng, build.feature_dim, n_prompts)
    newline_ids = newline_stop_ids(policy)
    cons = measure(policy, inputs, "constrained", newline_ids)
    unc = measure(policy, inputs, "unconstrained", newline_ids)
    unc_nl = measure(policy, inputs, "unconstrained_newline_stop", newline_ids)
    out = {
        "preset": preset, "quant": quant, "setup_s": round(setup_s, 1),
        "max_context": build.decoder["max_context"], "hidden_size": build.hidden_size,
        "trie_max_branching_points": policy.trie.max_branching_points(),
        "trie_max_decode_calls": policy.trie.max_branching_points() - 1,
        "trie_strings": len(policy.trie.sequences),
        "constrained": cons, "unconstrained": unc, "unconstrained_newline_stop": unc_nl,
        "constrained_speedup": round(unc["total_ms_sum"] / cons["total_ms_sum"], 3),
        "constrained_speedup_vs_newline_stop": round(unc_nl["total_ms_sum"] / cons["total_ms_sum"], 3),
        "decode_speedup": round(unc["decode_ms_p50"] / max(cons["decode_ms_p50"], 1e-9), 3),
        "decode_speedup_vs_newline_stop": round(unc_nl["decode_ms_p50"] / max(cons["decode_ms_p50"], 1e-9), 3),
    }
    if n_parse:
        views = max(1, n_parse // 20)
        groups = shared_prefix_groups(policy, build.feature_dim, views, n_parse // views, seed + 1)
        out["parse"] = parse_rates(policy, groups, n_unconstrained, newline_ids)
    return out


class AllPositionDecoder(OrtDecoder):
    """The format-1 decoder graph (logits [1,S,V]) driven exactly as before the contract change: ORT computes and
    copies out every position, the caller keeps the last. Only for the before/after measurement."""

    @staticmethod
    def _check_logits(session) -> None:
        return None

    def _run(self, embeds: np.ndarray) -> np.ndarray:
        return super()._run(embeds)[-1:]


def sized_input(rng: np.random.Generator, policy: Policy, feature_dim: int, target_tokens: int) -> PolicyInput:
    """A random step whose prompt has `target_tokens` +- a few tokens (instances fill the gap to the target)."""
    inp = random_input(rng, feature_dim)
    inp.instance_features, inp.instance_positions = inp.instance_features[:0], inp.instance_positions[:0]
    policy.history.reset()
    base = policy.build_embeds(inp, StepStats())[1].shape[0]
    n = max(0, target_tokens - base)
    inp.instance_features = rng.normal(size=(n, feature_dim)).astype(np.float32)
    inp.instance_positions = rng.uniform(-3.5, 3.5, (n, 3)).astype(np.float32)
    return inp


def compare_decoders(old_decoder: Path, preset: str = "demo", quant: str = "fp32", prompts: int = 5,
                     repeats: int = 7, target_tokens: int = 680, seed: int = 0) -> dict:
    """Format-1 (all-position logits) vs format-2 (last position) decoder on one build's other artifacts.

    Per prompt: prefill ms of each graph `repeats` times, alternated so both see the same machine load; then the
    whole `Policy.step` (tokens + prefill + constrained decode) `repeats` times with each decoder swapped in.
    """
    import onnxruntime as ort

    build = get_build(preset, quant)
    sessions = SessionFactory(build)
    policy = Policy(build, sessions)
    new = policy.decoder
    old_sess = ort.InferenceSession(str(old_decoder), sessions.options("decoder"), providers=sessions.providers)
    old_shape = next(o.shape for o in old_sess.get_outputs() if o.name == "logits")
    old = AllPositionDecoder(old_sess, policy.decoder_info)
    rng = np.random.default_rng(seed)
    inputs = [sized_input(rng, policy, build.feature_dim, target_tokens) for _ in range(prompts)]
    cpu0 = cpu_snapshot()
    pre = {"old": [], "new": []}
    step = {"old": [], "new": []}
    lengths, worst, same_text = [], 0.0, 0
    for inp in inputs:
        policy.history.reset()
        _, embeds = policy.build_embeds(inp, StepStats())
        lengths.append(int(embeds.shape[0]))
        a, b = old.prefill(embeds)[-1], new.prefill(embeds)[-1]  # warm both at this length
        worst = max(worst, float(np.abs(a - b).max()))
        for _ in range(repeats):
            for name, d in (("old", old), ("new", new)):
                t0 = time.perf_counter()
                d.prefill(embeds)
                pre[name].append((time.perf_counter() - t0) * 1e3)
        texts = {}
        for _ in range(repeats):
            for name, d in (("old", old), ("new", new)):
                policy.decoder = d
                policy.reset()
                t0 = time.perf_counter()
                out = policy.step(inp)
                step[name].append((time.perf_counter() - t0) * 1e3)
                texts[name] = out.text
        policy.decoder = new
        same_text += int(texts["old"] == texts["new"])
    share = others_share(cpu0)
    p50 = {f"{k}_{n}_ms_p50": _p50(v) for k, d in (("prefill", pre), ("step", step)) for n, v in d.items()}
    low = {f"{k}_{n}_ms_min": round(min(v), 3) for k, d in (("prefill", pre), ("step", step)) for n, v in d.items()}
    return {
        "preset": preset, "quant": quant, "old_decoder": str(old_decoder), "old_logits_shape": old_shape,
        "new_logits_shape": next(o.shape for o in new.session.get_outputs() if o.name == "logits"),
        "prompts": prompts, "repeats_per_prompt": repeats, "prompt_tokens": lengths, **p50, **low,
        "prefill_speedup": round(p50["prefill_old_ms_p50"] / p50["prefill_new_ms_p50"], 3),
        "step_speedup": round(p50["step_old_ms_p50"] / p50["step_new_ms_p50"], 3),
        "last_logits_max_abs_diff": worst, "same_action_text": f"{same_text}/{prompts}",
        "old_logits_mb_per_prefill": round(float(np.mean(lengths)) * build.decoder["vocab_size"] * 4 / 1e6, 1),
        "others_cpu_share": round(share, 3),  # other processes' share of all CPUs during the timing (0 = idle)
    }


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", nargs="+", default=["tiny", "demo"])
    ap.add_argument("--quants", nargs="+", default=["fp32", "int8", "int4"])
    ap.add_argument("--prompts", type=int, default=50, help="prompts for the constrained-vs-unconstrained timing")
    ap.add_argument("--parse-inputs", type=int, default=200, help="random inputs for the demo fp32 parse rates")
    ap.add_argument("--parse-unconstrained", type=int, default=200,
                    help="how many of those also run unconstrained (about 20 decoder calls each)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="result file (default bench/results/policy.json, or "
                    "policy_lastlogits.json with --compare-old-decoder)")
    ap.add_argument("--compare-old-decoder", type=Path, default=None,
                    help="a format-1 decoder.onnx (all-position logits) to time against the demo fp32 build's")
    ap.add_argument("--repeats", type=int, default=7, help="timed repeats per prompt and decoder (comparison)")
    ap.add_argument("--compare-prompts", type=int, default=3, help="different prompts in the comparison")
    ap.add_argument("--prompt-tokens", type=int, default=680, help="prompt length of the comparison")
    args = ap.parse_args(argv)
    t0 = time.monotonic()
    run = BenchRun.start()
    if args.compare_old_decoder:
        out = args.out or RESULTS.with_name("policy_lastlogits.json")
        cmp = compare_decoders(args.compare_old_decoder, prompts=args.compare_prompts, repeats=args.repeats,
                               target_tokens=args.prompt_tokens, seed=args.seed)
        result = {"benchmark": "policy_lastlogits", **cmp, "seconds": round(time.monotonic() - t0, 1)}
        run.write(out, result, CODE_PATHS)
        print(f"prefill {cmp['prompt_tokens']} tok: all-position {cmp['prefill_old_ms_p50']:.1f} ms, last-position "
              f"{cmp['prefill_new_ms_p50']:.1f} ms (x{cmp['prefill_speedup']:.2f}); Policy.step "
              f"{cmp['step_old_ms_p50']:.1f} -> {cmp['step_new_ms_p50']:.1f} ms (x{cmp['step_speedup']:.2f}); "
              f"same actions {cmp['same_action_text']}, last logits max |diff| {cmp['last_logits_max_abs_diff']:.2e}")
        print(f"wrote {out}")
        return result
    args.out = args.out or RESULTS
    runs = []
    for preset in args.presets:
        for quant in args.quants:
            n_parse = args.parse_inputs if (preset == "demo" and quant == "fp32") else 0
            print(f"policy bench: {preset} {quant} ...", flush=True)
            runs.append(bench_build(preset, quant, args.prompts, n_parse, args.seed, args.parse_unconstrained))
    parse = next((r["parse"] for r in runs if "parse" in r), {})
    result = {
        "benchmark": "policy",
        "runs": runs,
        **{k: parse.get(k) for k in (f"{m}_{r}" for m in MODES for r in ("parse_rate", "production_parse_rate"))},
        "tokens_in_prompt_p50": next((r["constrained"]["tokens_in_prompt_p50"] for r in runs
                                      if r["preset"] == "demo"), runs[0]["constrained"]["tokens_in_prompt_p50"]),
        "seconds": round(time.monotonic() - t0, 1),
    }
    run.write(args.out, result, CODE_PATHS)
    for r in runs:
        c, u, n = r["constrained"], r["unconstrained"], r["unconstrained_newline_stop"]
        print(f"{r['preset']:5s} {r['quant']:5s} prefill {c['prefill_ms_p50']:8.1f} ms  decode calls "
              f"{c['decode_calls_p50']:.0f}/{u['decode_calls_p50']:.0f}/{n['decode_calls_p50']:.0f} (constrained/"
              f"unconstrained/newline stop)  total {c['total_ms_p50']:.1f}/{u['total_ms_p50']:.1f}/"
              f"{n['total_ms_p50']:.1f} ms  speedup {r['constrained_speedup']:.2f}x / "
              f"{r['constrained_speedup_vs_newline_stop']:.2f}x  prompt {c['tokens_in_prompt_p50']:.0f} tok")
    if parse:
        for m in MODES:
            print(f"parse on demo, {m}: grammar {parse[f'{m}_parse_rate']:.3f}, production parser "
                  f"{parse[f'{m}_production_parse_rate']:.3f} over {parse[f'n_{m}']}")
    print(f"wrote {args.out}")
    return result


if __name__ == "__main__":
    main()
