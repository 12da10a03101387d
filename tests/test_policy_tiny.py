"""The policy over the tiny build's real ONNX sessions: ORT KV-cache generation vs PyTorch `generate`, constrained
decoding, caps, stall watchdog and per-step stats."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from runtime.artifacts.manifest import load_build
from runtime.artifacts.sessions import SessionFactory
from runtime.errors import ConfigError
from runtime.policy.actions import is_grammatical
from runtime.policy.generate import TokenEmbeds, constrained, greedy
from runtime.policy.policy import Policy, PolicyConfig, PolicyInput, StepStats

LOGIT_TOL = 1e-3  # the export refuses a decoder over 1e-2; fp32 ORT vs torch on a ~600-token prompt


def random_input(rng: np.random.Generator, feature_dim: int, n_inst: int, n_zone: int) -> PolicyInput:
    words = ["go", "to", "the", "kitchen", "turn", "left", "past", "sofa", "stop", "at", "door", "red", "chair"]
    return PolicyInput(
        instruction=" ".join(rng.choice(words, size=int(rng.integers(3, 25)))),
        pixel_values=rng.normal(size=(1, 3, 336, 336)).astype(np.float32),
        patch_pos=np.concatenate([rng.uniform(-3, 3, (576, 3)), np.sin(rng.uniform(-1, 1, (576, 1))),
                                  np.cos(rng.uniform(-1, 1, (576, 1))), rng.uniform(0, 1, (576, 1))], 1),
        instance_features=rng.normal(size=(n_inst, feature_dim)).astype(np.float32),
        instance_positions=rng.uniform(-5, 5, (n_inst, 3)).astype(np.float32),
        zone_features=rng.normal(size=(n_zone, feature_dim)).astype(np.float32),
        zone_positions=rng.uniform(-20, 20, (n_zone, 3)).astype(np.float32),
    )


@pytest.fixture(scope="module")
def build(tiny_build):
    return load_build(tiny_build)


@pytest.fixture(scope="module")
def sessions(build):
    return SessionFactory(build)


@pytest.fixture(scope="module")
def torch_llm(build):
    """The tiny build's decoder rebuilt in PyTorch from its preset and seed; checked against the exported table."""
    pytest.importorskip("torch", reason="needs the [export] extra")
    from export.presets import PRESETS
    from models.llm import random_llama

    s = PRESETS["tiny"].llm
    dec = build.decoder
    model = random_llama(s.hidden, s.layers, s.heads, s.kv_heads, s.intermediate, dec["vocab_size"], s.max_context,
                         s.rope_theta)
    table = np.load(build.path("embed_tokens"))
    ours = model.get_input_embeddings().weight.detach().numpy()
    assert np.array_equal(ours, table), "the tiny preset's decoder cannot be rebuilt: its seed or layout changed"
    return model


def test_ort_generation_matches_torch_generate(build, sessions, torch_llm) -> None:
    import torch

    policy = Policy(build, sessions, PolicyConfig(constrained=False))
    rng = np.random.default_rng(1)
    worst = 0.0
    for k in range(20):
        inp = random_input(rng, build.feature_dim, int(rng.integers(0, 12)), int(rng.integers(0, 5)))
        _, embeds = policy.build_embeds(inp, StepStats())
        gen = greedy(policy.decoder, policy.embed_table, embeds, 20, policy.stop_ids, keep_prompt_logits=True)
        with torch.no_grad():
            out = torch_llm.generate(inputs_embeds=torch.from_numpy(embeds)[None],
                                     attention_mask=torch.ones(1, len(embeds), dtype=torch.long), max_new_tokens=20,
                                     do_sample=False, eos_token_id=sorted(policy.stop_ids), pad_token_id=0,
                                     output_logits=True, return_dict_in_generate=True)
        assert gen.token_ids == out.sequences[0].tolist(), f"prompt {k}: ORT and torch greedy tokens differ"
        assert len(out.logits) == len(gen.step_logits)
        for ref, ours in zip(out.logits, gen.step_logits):  # prefill and every decode step
            worst = max(worst, float(np.abs(ref[0].numpy() - ours).max()))
        assert gen.decode_calls == len(gen.token_ids) - 1
    assert worst < LOGIT_TOL, f"logits differ from torch by {worst:.3g}"


def test_constrained_steps_parse_and_count_calls(build, sessions) -> None:
    policy = Policy(build, sessions, PolicyConfig(constrained=True))
    rng = np.random.default_rng(2)
    for _ in range(6):
        step = policy.step(random_input(rng, build.feature_dim, 7, 3))
        assert is_grammatical(step.text), step.text
        assert step.stats.grammatical
        # one decoder call per branching point on the path, the first of them answered by the prefill
        assert step.stats.decode_calls == policy.trie.branching_points(step.text) - 1
        assert step.stats.decode_calls <= policy.trie.max_branching_points() - 1
        assert step.stats.forced_tokens > 0
        assert (step.stats.instance_tokens, step.stats.zone_tokens) == (7, 3)
        assert step.stats.prompt_tokens > 576 + 10
        assert step.stats.prefill_ms > 0 and step.stats.total_ms >= step.stats.prefill_ms
    assert policy.history.entries[-1] == step.text + "\n"
    assert policy.step_index == 6


def test_cached_token_runs_decode_exactly_as_fresh_lookups(build, sessions) -> None:
    """The policy's kept `TokenEmbeds` gives the same tokens and call counts as looking the rows up every time."""
    policy = Policy(build, sessions, PolicyConfig(constrained=True))
    rng = np.random.default_rng(5)
    for k in range(5):
        _, embeds = policy.build_embeds(random_input(rng, build.feature_dim, 4, 2), StepStats())
        kept = constrained(policy.decoder, policy.embed_table, embeds, policy.trie, token_embeds=policy.token_embeds)
        fresh = constrained(policy.decoder, policy.embed_table, embeds, policy.trie)
        assert kept.token_ids == fresh.token_ids, f"prompt {k}"
        assert (kept.decode_calls, kept.forced_tokens) == (fresh.decode_calls, fresh.forced_tokens)
    for run, rows in policy.token_embeds._rows.items():
        np.testing.assert_array_equal(rows, policy.embed_table[list(run)])
        assert not rows.flags.writeable, "a kept row must not be changed by a caller"
    small = TokenEmbeds(policy.embed_table, np.float32, max_entries=1)
    small([1]), small([2, 3])
    assert list(small._rows) == [(1,)], "the cache stops growing at max_entries"
    np.testing.assert_array_equal(small([2, 3]), policy.embed_table[[2, 3]])


def test_decoder_input_values_give_the_same_logits_and_cache_as_arrays(build, sessions) -> None:
    """A kept `embeds_value` (what constrained decoding feeds) is the same input as the rows it was made from."""
    policy = Policy(build, sessions, PolicyConfig(constrained=True))
    _, embeds = policy.build_embeds(random_input(np.random.default_rng(6), build.feature_dim, 3, 1), StepStats())
    dec = policy.decoder
    dec.prefill(embeds)
    start = dec.snapshot()
    rows = np.ascontiguousarray(policy.embed_table[[5, 17, 42]], dtype=dec.embed_dtype)
    by_array = dec.step(rows)
    after_array = dec.step(rows[:1])
    dec.restore(start)
    value = dec.embeds_value(rows)
    by_value = dec.step(value)
    assert dec.past_len == len(embeds) + 3
    np.testing.assert_array_equal(by_value, by_array)
    np.testing.assert_array_equal(dec.step(dec.embeds_value(rows[:1])), after_array, "the cache after it agrees")
    kept = TokenEmbeds(policy.embed_table, dec.embed_dtype, max_entries=1)
    assert kept.value(dec, [5, 17]) is kept.value(dec, [5, 17]), "a run's value is made once"
    assert kept.value(dec, [3]) is not kept.value(dec, [3]), "past max_entries values are made, not kept"


def test_step_reports_where_its_parts_ran_in_order(build, sessions) -> None:
    """The trace's policy spans are the real intervals: text side around the token heads, then prefill, decode."""
    import time

    from runtime.profiling import StageTimer

    policy = Policy(build, sessions, PolicyConfig(constrained=True))
    timer = StageTimer()
    t_before = time.perf_counter()
    step = policy.step(random_input(np.random.default_rng(8), build.feature_dim, 3, 2))
    t_after = time.perf_counter()
    spans = step.stats.spans_s
    assert [name for name, _, _ in spans] == ["prompt", "tokens", "prompt", "prefill", "decode"]
    for (_, a0, a1), (_, b0, _) in zip(spans, spans[1:]):
        assert a0 <= a1 <= b0 + 1e-6, spans
    assert t_before <= spans[0][1] and spans[-1][2] <= t_after
    assert spans[1][2] - spans[1][1] == pytest.approx(step.stats.tokens_ms / 1e3)
    assert spans[3][2] - spans[3][1] == pytest.approx(step.stats.prefill_ms / 1e3)
    assert "spans_s" not in step.stats.as_dict(), "perf_counter readings are not part of the recorded stats"
    for name, t0, t1 in spans:
        timer.add_interval(name, t0, t1)
    assert timer.spans[0].start_s == pytest.approx(spans[0][1] - (time.perf_counter() - timer.now_s()), abs=1e-3)
    assert set(timer.summary()) == {"prompt", "tokens", "prefill", "decode"}


def test_kept_action_readings_equal_fresh_ones(build, sessions) -> None:
    """Decoded text, parsed action and grammar check are kept per id sequence and equal reading them afresh."""
    from runtime.policy.actions import try_parse_action

    policy = Policy(build, sessions, PolicyConfig(constrained=True))
    sequences = list(policy.trie.sequences.values())[::37] + [[policy.end_id], [5, 6, 7]]
    for ids in sequences:
        first = policy._read_action(ids)
        text = policy.decode_text(ids)
        assert first == (text, try_parse_action(text), is_grammatical(text))
        assert policy._read_action(list(ids)) is first, "read once per id sequence"
    assert policy._read_action([5, 6, 7])[2] is False


def test_step_limit_stops_episode(build, sessions) -> None:
    policy = Policy(build, sessions, PolicyConfig(step_limit=2))
    rng = np.random.default_rng(3)
    policy.step(random_input(rng, build.feature_dim, 1, 1))
    last = policy.step(random_input(rng, build.feature_dim, 1, 1))
    assert last.action.stop
    policy.reset()
    assert policy.step_index == 0 and policy.history.entries == ["none\n"] * 4


def test_overflowing_prompt_is_capped(build, sessions) -> None:
    """3000 instances + 3000 zones cannot fit the tiny decoder's 2048-token context: capped, nearest first."""
    policy = Policy(build, sessions, PolicyConfig(max_instance_tokens=5000, max_zone_tokens=5000))
    rng = np.random.default_rng(4)
    step = policy.step(random_input(rng, build.feature_dim, 3000, 3000))
    ctx = build.decoder["max_context"]
    assert step.stats.prompt_tokens + policy.config.max_new_tokens <= ctx
    assert step.stats.instance_cut > 0 and step.stats.zone_cut == 3000
    assert is_grammatical(step.text)


def test_stall_watchdog_reports_and_calls_back(build, sessions) -> None:
    fired = threading.Event()
    seen: list[float] = []

    def hold_base(elapsed_s: float) -> None:
        seen.append(elapsed_s)
        fired.set()

    policy = Policy(build, sessions, PolicyConfig(stall_bound_s=1e-4), on_stall=hold_base)
    step = policy.step(random_input(np.random.default_rng(5), build.feature_dim, 2, 2))
    assert fired.is_set() and step.stats.stalled and policy.stalled
    assert seen[0] >= 1e-4
    relaxed = Policy(build, sessions, PolicyConfig(stall_bound_s=60.0))
    assert not relaxed.step(random_input(np.random.default_rng(6), build.feature_dim, 2, 2)).stats.stalled


def test_bad_inputs_are_clear_errors(build, sessions) -> None:
    policy = Policy(build, sessions)
    rng = np.random.default_rng(7)
    inp = random_input(rng, build.feature_dim, 2, 0)
    inp.patch_pos = inp.patch_pos[:100]
    with pytest.raises(ConfigError, match="576 rows"):
        policy.step(inp)
    inp = random_input(rng, build.feature_dim, 2, 0)
    inp.instance_features = inp.instance_features[:, :5]
    with pytest.raises(ConfigError, match="instance_head features"):
        policy.step(inp)
    with pytest.raises(ConfigError, match="max_new_tokens"):
        Policy(build, sessions, PolicyConfig(max_new_tokens=5))
    with pytest.raises(ConfigError, match="stall_bound_s"):
        PolicyConfig(stall_bound_s=0)


def test_unconstrained_step_cuts_at_end_and_never_crashes(build, sessions) -> None:
    """The reference path: free text, cut at the end marker, parsed leniently (garbage -> STOP or a no-op)."""
    policy = Policy(build, sessions, PolicyConfig(constrained=False))
    step = policy.step(random_input(np.random.default_rng(8), build.feature_dim, 3, 1))
    assert step.stats.decode_calls == len(step.token_ids) - 1
    assert "<|im_end|>" not in step.text
    assert policy.history.entries[-1] == step.text + "\n"


def test_decoder_graph_with_all_position_logits_is_refused(tmp_path) -> None:
    """A format-1 decoder graph (logits [1,S,V]) handed to the runtime directly: a clear error, not wrong argmaxes."""
    import onnx
    import onnxruntime as ort
    from onnx import TensorProto, helper

    from runtime.policy.decoder import OrtDecoder

    h, v, kvh, hd = 8, 11, 2, 4

    def graph(logits_shape: list) -> ort.InferenceSession:
        ins = [helper.make_tensor_value_info("inputs_embeds", TensorProto.FLOAT, [1, "S", h]),
               helper.make_tensor_value_info("attention_mask", TensorProto.INT64, [1, "T"]),
               helper.make_tensor_value_info("position_ids", TensorProto.INT64, [1, "S"]),
               *[helper.make_tensor_value_info(f"past_key_values.0.{kv}", TensorProto.FLOAT, [1, kvh, "P", hd])
                 for kv in ("key", "value")]]
        outs = [helper.make_tensor_value_info("logits", TensorProto.FLOAT, logits_shape),
                *[helper.make_tensor_value_info(f"present.0.{kv}", TensorProto.FLOAT, [1, kvh, "P", hd])
                  for kv in ("key", "value")]]
        nodes = [helper.make_node("MatMul", ["inputs_embeds", "w"], ["all"]),
                 helper.make_node("Slice", ["all", "minus1", "big", "one"], ["logits"])
                 if logits_shape[1] == 1 else helper.make_node("Identity", ["all"], ["logits"]),
                 # the new tokens' K/V appended to the past (the concat layout: present is [1,kvh,P+S,hd])
                 helper.make_node("MatMul", ["inputs_embeds", "wkv"], ["kv_flat"]),
                 helper.make_node("Reshape", ["kv_flat", "kv_shape"], ["kv_4d"]),
                 helper.make_node("Transpose", ["kv_4d"], ["kv_new"], perm=[0, 2, 1, 3]),
                 *[helper.make_node("Concat", [f"past_key_values.0.{kv}", "kv_new"], [f"present.0.{kv}"], axis=2)
                   for kv in ("key", "value")]]
        inits = [helper.make_tensor("w", TensorProto.FLOAT, [h, v], np.ones(h * v).tolist()),
                 helper.make_tensor("wkv", TensorProto.FLOAT, [h, kvh * hd], np.ones(h * kvh * hd).tolist()),
                 helper.make_tensor("kv_shape", TensorProto.INT64, [4], [1, -1, kvh, hd]),
                 helper.make_tensor("minus1", TensorProto.INT64, [1], [-1]),
                 helper.make_tensor("big", TensorProto.INT64, [1], [2**62]),
                 helper.make_tensor("one", TensorProto.INT64, [1], [1])]
        model = helper.make_model(helper.make_graph(nodes, "dec", ins, outs, inits),
                                  opset_imports=[helper.make_opsetid("", 18)])
        path = tmp_path / f"dec{logits_shape[1]}.onnx"
        onnx.save(model, str(path))
        return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])

    info = {"num_layers": 1, "num_kv_heads": kvh, "head_dim": hd, "hidden_size": h, "max_context": 64}
    with pytest.raises(ConfigError, match=r"logits are \[1, 'S', 11\], this runtime needs \[1, 1, V\].*re-export"):
        OrtDecoder(graph([1, "S", v]), info)
    dec = OrtDecoder(graph([1, 1, v]), info)  # the same graph cut to the last position is accepted
    assert dec.prefill(np.ones((5, h), np.float32)).shape == (1, v)
    assert dec.step(np.ones((2, h), np.float32)).shape == (1, v) and dec.past_len == 7
