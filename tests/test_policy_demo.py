"""The policy on the demo build (real SmolLM2-135M-Instruct weights): constrained output always parses, the
unconstrained reference path does not (issue 6). 200 inputs are in `make bench-policy`; here 16, sharing prefills.

Inputs are random instructions and histories over 2 random views and memories. Prompts of one view share the
positions up to the instruction (view, memory tokens, "Instruction:"), which are prefilled once per view; only
the differing tail is run per input (the KV snapshot of `OrtDecoder`), so the test stays within its time budget.
"""

from __future__ import annotations

import numpy as np
import pytest

from bench.policy import make_inputs
from runtime.build.manifest import load_build
from runtime.build.sessions import SessionFactory
from runtime.policy.actions import is_grammatical, try_parse_action
from runtime.policy.policy import Policy, PolicyConfig, StepStats

VIEWS, TEXTS_PER_VIEW, UNCONSTRAINED = 2, 8, 2


@pytest.fixture(scope="module")
def demo(demo_build):
    build = load_build(demo_build)
    return build, Policy(build, SessionFactory(build), PolicyConfig())


def _shared_prefix_groups(policy: Policy, feature_dim: int) -> list[tuple[tuple, list[np.ndarray]]]:
    rng = np.random.default_rng(11)
    groups = []
    for _ in range(VIEWS):
        inputs = make_inputs(rng, feature_dim, TEXTS_PER_VIEW)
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
            shared = int(np.argmin(same)) if not same.all() else shared
        assert shared > 576, "prompts of one view should share the patch and memory tokens"
        policy.decoder.prefill(embeds[0][: shared - 1])
        groups.append((policy.decoder.snapshot(), embeds))
    return groups


def test_constrained_always_parses_unconstrained_does_not(demo) -> None:
    build, policy = demo
    groups = _shared_prefix_groups(policy, build.feature_dim)
    texts, calls = [], []
    for prefix, embeds in groups:
        for e in embeds:
            gen = policy.generate(e, constrained_mode=True, prefix=prefix)
            texts.append(policy.decode_text(gen.token_ids))
            calls.append(gen.decode_calls)
            assert gen.decode_calls == policy.trie.branching_points(texts[-1]) - 1
    assert len(texts) == VIEWS * TEXTS_PER_VIEW
    bad = [t for t in texts if not is_grammatical(t)]
    assert not bad, f"constrained outputs outside the grammar: {bad}"
    assert all(not try_parse_action(t).reason.startswith("unparsable") for t in texts)
    assert max(calls) <= policy.trie.max_branching_points() - 1

    free = []
    for prefix, embeds in groups:
        for e in embeds[: UNCONSTRAINED // VIEWS]:
            gen = policy.generate(e, constrained_mode=False, prefix=prefix)
            free.append((policy.decode_text(gen.token_ids), gen.decode_calls))
    # SmolLM2 was never trained on this task: the reference's free-running greedy decode leaves the grammar
    assert any(not is_grammatical(t) for t, _ in free), f"every unconstrained output parsed: {free}"
    assert np.mean([c for _, c in free]) > np.mean(calls)
