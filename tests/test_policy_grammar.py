"""The action grammar and token trie over real tokenizers (SmolLM2's and a Phi-3-id Llama layout)."""

from __future__ import annotations

import pytest
from tokenizers import Tokenizer

from runtime.errors import ConfigError
from runtime.policy.actions import is_grammatical, parse_action
from runtime.policy.grammar import ActionGrammar, TokenTrie
from runtime.policy.prompt import CHATML, PHI3
from tests.test_policy_prompt import phi3_like_tokenizer, smollm2_tokenizer  # noqa: F401  (fixture)


def test_grammar_strings_all_parse() -> None:
    g = ActionGrammar()
    strings = g.strings()
    assert len(strings) == 1 + 2 * 13 * 12
    assert all(is_grammatical(s) for s in strings)
    assert all(not parse_action(s).stop for s in strings if s != "stop.")


@pytest.mark.parametrize("kwargs, match", [({"turn_steps": (3, 1)}, "turn_steps"), ({"move_steps": (-1, 2)},
                                           "move_steps"), ({"directions": ("up",)}, "directions")])
def test_grammar_validation(kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        ActionGrammar(**kwargs)


def test_trie_in_context_smollm2(smollm2_tokenizer: Tokenizer) -> None:  # noqa: F811
    tok = smollm2_tokenizer
    end = tok.token_to_id("<|im_end|>")
    trie = TokenTrie.from_tokenizer(tok, ActionGrammar(), end, context=CHATML.answer_context)
    # every sequence decodes back to its action and ends with the end token
    for text, ids in trie.sequences.items():
        assert ids[-1] == end
        assert tok.decode(ids[:-1], skip_special_tokens=False) == text
        assert trie.walk(ids).text == text and trie.walk(ids).is_leaf
    # the in-context tokens equal what the full prompt + answer tokenises to
    prompt = "<|im_start|>user\nx<|im_end|>\n" + CHATML.answer_context
    full = tok.encode(prompt + "turn left 12 steps, move 3 steps.").ids
    assert full[len(tok.encode(prompt).ids):] + [end] == trie.sequences["turn left 12 steps, move 3 steps."]
    # root: "turn" or "stop"; "stop." needs one decision, turn+two-digit numbers need up to six
    assert len(trie.root.children) == 2
    assert trie.branching_points("stop.") == 1
    assert trie.max_branching_points() <= 6
    assert trie.walk([tok.token_to_id("Ġxyz") or 0]) is None


def test_trie_phi3_layout() -> None:
    tok = phi3_like_tokenizer()
    trie = TokenTrie.from_tokenizer(tok, ActionGrammar(turn_steps=(0, 4), move_steps=(1, 3)), 32007,
                                    context=PHI3.answer_context)
    assert len(trie.sequences) == 1 + 2 * 5 * 3
    assert all(s[-1] == 32007 for s in trie.sequences.values())


def test_trie_rejects_ambiguity() -> None:
    with pytest.raises(ConfigError, match="prefix"):
        TokenTrie({"a": [1, 2], "b": [1, 2, 3]})
    with pytest.raises(ConfigError, match="no string"):
        TokenTrie({})


def test_every_node_lists_the_same_ids_as_ints_and_as_an_array(smollm2_tokenizer: Tokenizer) -> None:  # noqa: F811
    """Constrained decoding indexes `allowed_ids` with the argmax over `allowed`: the two must agree in order."""
    trie = TokenTrie.from_tokenizer(smollm2_tokenizer, ActionGrammar(), 2, context=CHATML.answer_context)
    stack, seen = [trie.root], 0
    while stack:
        node = stack.pop()
        assert node.allowed_ids == tuple(node.allowed.tolist())
        assert all(type(i) is int for i in node.allowed_ids)
        stack.extend(node.children.values())
        seen += 1
    assert seen > 300
