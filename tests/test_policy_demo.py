"""The policy on the demo build (real SmolLM2-135M-Instruct weights): constrained output always parses, and the
unconstrained reference path stays within its token cap and is read safely by the production parser, whatever the
weights (nothing here depends on the model being untrained): 80 random inputs (4 views x 20 texts), sharing prefills.

Inputs are random instructions and histories over 2 random views and memories. Prompts of one view share the
positions up to the instruction (view, memory tokens, "Instruction:"), which are prefilled once per view; only
the differing tail is run per input (the KV snapshot of `OrtDecoder`), so the test stays within its time budget.
"""

from __future__ import annotations

import numpy as np
import pytest

from bench.policy import shared_prefix_groups
from runtime.artifacts.manifest import load_build
from runtime.artifacts.sessions import SessionFactory
from runtime.policy.actions import is_grammatical, try_parse_action
from runtime.policy.policy import Policy, PolicyConfig

VIEWS, TEXTS_PER_VIEW, UNCONSTRAINED = 4, 20, 4


@pytest.fixture(scope="module")
def demo(demo_build):
    build = load_build(demo_build)
    return build, Policy(build, SessionFactory(build), PolicyConfig())


def test_constrained_always_parses_unconstrained_is_capped_and_read_safely(demo) -> None:
    build, policy = demo
    groups = shared_prefix_groups(policy, build.feature_dim, VIEWS, TEXTS_PER_VIEW, seed=11)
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
    assert len(free) == UNCONSTRAINED
    for text, n_calls in free:
        assert n_calls <= policy.config.max_new_tokens - 1, (text, n_calls)
        action = try_parse_action(text)  # never raises: unreadable text becomes STOP, a motion comes out normalised
        assert action.stop or -np.pi < action.turn_rad <= np.pi
