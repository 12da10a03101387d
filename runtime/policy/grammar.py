"""The action grammar and its token trie, for constrained decoding (onnx-export.md §9).

The VLM's output language is finite: "stop." and "turn left|right N steps, move M steps." for N and M in configured
ranges (dynam3d-reference.md §7.5). Every string is tokenised once, in the context the model sees it (right after
the prompt's "Next action:\\n"), and followed by the end token; the trie over those token sequences tells the
decoder at each step which tokens may follow, which tokens are forced (a single child) and when the action is
fully determined.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from runtime.errors import ConfigError


@dataclass(frozen=True)
class ActionGrammar:
    """Which action strings the decoder may produce. Ranges are inclusive step counts (15 deg / 0.25 m per step).

    The defaults are the training labels' ranges (POL:294-326): turns 0..12 steps (the parser caps them at 4),
    moves 1..12 steps, and "stop.".
    """

    turn_steps: tuple[int, int] = (0, 12)
    move_steps: tuple[int, int] = (1, 12)
    allow_stop: bool = True
    directions: tuple[str, ...] = ("left", "right")

    def __post_init__(self) -> None:
        for name in ("turn_steps", "move_steps"):
            lo, hi = getattr(self, name)
            if not (0 <= lo <= hi <= 99):
                raise ConfigError(f"ActionGrammar.{name} must be (lo, hi) with 0 <= lo <= hi <= 99, got {(lo, hi)}")
        bad = [d for d in self.directions if d not in ("left", "right")]
        if bad or not self.directions:
            raise ConfigError(f"ActionGrammar.directions must be a non-empty subset of ('left', 'right'), got "
                              f"{self.directions}")

    def strings(self) -> list[str]:
        """Every action string the grammar allows, in a fixed order (stop first)."""
        out = ["stop."] if self.allow_stop else []
        for d in self.directions:
            for n in range(self.turn_steps[0], self.turn_steps[1] + 1):
                for m in range(self.move_steps[0], self.move_steps[1] + 1):
                    out.append(f"turn {d} {n} steps, move {m} steps.")
        return out


@dataclass
class TrieNode:
    """One decoding state: `children` maps the allowed next token id to its state; no children = complete."""

    children: dict[int, TrieNode] = field(default_factory=dict)
    text: str | None = None  # the action string, set on the node reached after the end token

    @property
    def is_leaf(self) -> bool:
        return not self.children

    @functools.cached_property
    def allowed(self) -> np.ndarray:
        """The children's token ids as int64, made once (constrained decoding reads it at every choice)."""
        return np.fromiter(self.children, dtype=np.int64, count=len(self.children))

    @functools.cached_property
    def allowed_ids(self) -> tuple[int, ...]:
        """The same ids as Python ints, in the same order (picking one needs no numpy scalar)."""
        return tuple(self.children)


class TokenTrie:
    """Trie over the token ids of every action string + end token, with the facts constrained decoding needs."""

    def __init__(self, sequences: dict[str, list[int]]) -> None:
        if not sequences:
            raise ConfigError("the action grammar allows no string; enable stop or widen the step ranges")
        self.root = TrieNode()
        self.sequences = sequences
        for text, ids in sequences.items():
            node = self.root
            for tok in ids:
                if node.text is not None:
                    raise ConfigError(f"action {node.text!r} tokenises to a prefix of {text!r}; the trie is ambiguous")
                node = node.children.setdefault(tok, TrieNode())
            if node.children:
                raise ConfigError(f"action {text!r} tokenises to a prefix of another action; the trie is ambiguous")
            if node.text is not None:
                raise ConfigError(f"actions {node.text!r} and {text!r} tokenise identically")
            node.text = text

    @classmethod
    def from_tokenizer(cls, tokenizer, grammar: ActionGrammar, end_token_id: int, context: str = "") -> TokenTrie:
        """Tokenise every grammar string after `context` (the prompt's tail) and append `end_token_id`.

        `tokenizer` is a `tokenizers.Tokenizer`. Tokenising `context + action` and stripping the context's tokens
        gives the ids the model sees in the prompt's position (a SentencePiece "▁" differs at the start of a text).
        """
        ctx_ids = tokenizer.encode(context, add_special_tokens=False).ids if context else []
        sequences = {}
        for text in grammar.strings():
            ids = tokenizer.encode(context + text, add_special_tokens=False).ids
            if ids[: len(ctx_ids)] != ctx_ids:
                raise ConfigError(f"the tokenizer merges the prompt tail {context!r} with the action {text!r}; "
                                  "tokens of the action cannot be separated")
            sequences[text] = ids[len(ctx_ids):] + [end_token_id]
        return cls(sequences)

    def walk(self, ids: list[int]) -> TrieNode | None:
        """The node reached by `ids` from the root, or None when they leave the grammar."""
        node = self.root
        for tok in ids:
            node = node.children.get(tok)
            if node is None:
                return None
        return node

    def branching_points(self, text: str) -> int:
        """Nodes with more than one child on the path of `text`: the logits evaluations its decoding needs."""
        node = self.root
        count = 0
        for tok in self.sequences[text]:
            count += len(node.children) > 1
            node = node.children[tok]
        return count

    def max_branching_points(self) -> int:
        """The most logits evaluations (prefill included) any action of the grammar needs."""
        return max(self.branching_points(t) for t in self.sequences)

    def max_length(self) -> int:
        """Longest token sequence (end token included)."""
        return max(len(s) for s in self.sequences.values())
