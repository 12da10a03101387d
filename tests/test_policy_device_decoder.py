"""The two decoder drivers on the same sessions: the device-resident one (`OrtDecoder`: IOBinding, KV cache in
pre-allocated buffer sets, logits copied out only; what CUDA runs) against the host values one (`ValuesDecoder`,
run_with_ort_values; what the CPU runs): identical logits and identical greedy sequences, through buffer growth,
snapshots and restores, and the choice between them by provider. The demo build (real SmolLM2 weights) is the
acceptance case."""

from __future__ import annotations

import gc

import numpy as np
import pytest

from runtime.artifacts.manifest import load_build
from runtime.artifacts.sessions import SessionFactory
from runtime.errors import ConfigError
from runtime.policy.decoder import OrtDecoder, ValuesDecoder, driver_for, open_decoder
from runtime.policy.generate import constrained, greedy
from runtime.policy.policy import Policy, PolicyConfig, StepStats
from tests.test_policy_tiny import random_input


def _prompts(policy: Policy, feature_dim: int, n: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [policy.build_embeds(random_input(rng, feature_dim, int(rng.integers(0, 40)), int(rng.integers(0, 4))),
                                StepStats())[1] for _ in range(n)]


@pytest.fixture(scope="module")
def tiny(tiny_build):
    build = load_build(tiny_build)
    sessions = SessionFactory(build)
    return build, sessions, Policy(build, sessions, PolicyConfig())


def test_the_driver_is_chosen_by_the_provider(tiny) -> None:
    """CUDA keeps the cache in device memory (IOBinding); a host memory provider feeds the presents back as values,
    and that is what the policy runs on the CPU."""
    build, sessions, policy = tiny
    assert driver_for("CUDAExecutionProvider") is OrtDecoder
    assert driver_for("CPUExecutionProvider") is ValuesDecoder
    assert type(policy.decoder) is ValuesDecoder
    dec = open_decoder(sessions.session("decoder"), build.decoder, reserve_tokens=8)
    assert type(dec) is ValuesDecoder and dec.session is sessions.session("decoder")


def test_both_drivers_give_the_same_logits_through_growth(tiny) -> None:
    build, sessions, policy = tiny
    sess = sessions.session("decoder")
    new = OrtDecoder(sess, build.decoder, reserve_tokens=8)  # every prompt outgrows the buffers: sets are replaced
    old = ValuesDecoder(sess, build.decoder)
    assert new.device == "cpu" and new.reserve == 8
    for embeds in _prompts(policy, build.feature_dim, 3, seed=1):
        np.testing.assert_array_equal(new.prefill(embeds), old.prefill(embeds))
        for tok in (5, 17, 42, 7):
            rows = policy.embed_table[[tok, tok + 1]]
            np.testing.assert_array_equal(new.step(rows), old.step(rows))
        assert new.past_len == old.past_len == len(embeds) + 8
    assert all(kv.capacity >= new.past_len for kv in new._sets if kv is new._read)


def test_identical_greedy_and_constrained_sequences_on_tiny(tiny) -> None:
    build, sessions, policy = tiny
    sess = sessions.session("decoder")
    new, old = OrtDecoder(sess, build.decoder), ValuesDecoder(sess, build.decoder)
    for embeds in _prompts(policy, build.feature_dim, 4, seed=2):
        a = greedy(new, policy.embed_table, embeds, 12, set(), keep_prompt_logits=True)
        b = greedy(old, policy.embed_table, embeds, 12, set(), keep_prompt_logits=True)
        assert a.token_ids == b.token_ids and len(a.token_ids) == 12
        np.testing.assert_array_equal(np.stack(a.step_logits), np.stack(b.step_logits))
        c, d = (constrained(x, policy.embed_table, embeds, policy.trie) for x in (new, old))
        assert (c.token_ids, c.decode_calls) == (d.token_ids, d.decode_calls)


def test_snapshots_pin_their_buffers_and_restore_exactly(tiny) -> None:
    build, sessions, policy = tiny
    dec = OrtDecoder(sessions.session("decoder"), build.decoder)
    embeds = _prompts(policy, build.feature_dim, 1, seed=3)[0]
    dec.prefill(embeds[:-4])
    snap = dec.snapshot()
    firsts = []
    for _ in range(3):  # the same tail from the same snapshot, with decode calls in between that write other sets
        dec.restore(snap)
        firsts.append(dec.step(embeds[-4:]))
        for tok in (3, 9, 27):
            dec.step(policy.embed_table[[tok]])
    assert all(np.array_equal(f, firsts[0]) for f in firsts)
    np.testing.assert_array_equal(firsts[0], dec.prefill(embeds), "a snapshot's tail equals the whole prompt")
    sets = len(dec._sets)
    assert sets == 3, "one pinned set plus the ping-pong pair"
    del snap
    gc.collect()
    dec.prefill(embeds)
    for tok in (1, 2, 3):
        dec.step(policy.embed_table[[tok]])
    assert len(dec._sets) == sets, "an unpinned set is reused, not leaked"
    with pytest.raises(ConfigError, match="before prefill"):
        dec.reset() or dec.step(embeds[:1])


def test_demo_build_identical_greedy_sequences(demo_build) -> None:
    """The acceptance case: on the demo build (SmolLM2-135M weights) the device-resident decoder gives the same
    greedy sequences (16 tokens, 3 prompts) and the same constrained actions as the previous decoder."""
    build = load_build(demo_build)
    sessions = SessionFactory(build)
    policy = Policy(build, sessions, PolicyConfig())
    sess = sessions.session("decoder")
    new, old = OrtDecoder(sess, build.decoder), ValuesDecoder(sess, build.decoder)
    for embeds in _prompts(policy, build.feature_dim, 3, seed=4):
        a = greedy(new, policy.embed_table, embeds, 16, set(), keep_prompt_logits=True)
        b = greedy(old, policy.embed_table, embeds, 16, set(), keep_prompt_logits=True)
        assert a.token_ids == b.token_ids
        np.testing.assert_allclose(np.stack(a.step_logits), np.stack(b.step_logits), rtol=0, atol=1e-5)
        c, d = (constrained(x, policy.embed_table, embeds, policy.trie) for x in (new, old))
        assert c.token_ids == d.token_ids
