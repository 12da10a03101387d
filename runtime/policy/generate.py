"""Greedy generation over a decoder driver (runtime/policy/decoder.py): unconstrained (reference parity) or
constrained by the action trie.

Constrained decoding (onnx-export.md §9): at a trie node with several children the next token is the argmax of the
logits restricted to those children; at a node with one child the token is appended without a model call; the
pending tokens are fed in one multi-token call when the next choice needs logits; when the path to the end token is
fully determined, generation stops without further calls. The result is always an action string of the grammar.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from runtime.policy.decoder import ValuesDecoder
from runtime.policy.grammar import TokenTrie


@dataclass
class Generation:
    """Token ids produced (end token included if produced), call counts and times of one generation."""

    token_ids: list[int]
    prefill_ms: float
    decode_ms: float
    decode_calls: int  # decoder calls after the prefill
    forced_tokens: int = 0  # tokens appended from the trie without a decision
    decode_call_ms: list[float] = field(default_factory=list)
    prompt_logits: np.ndarray | None = None  # logits of the last prompt position (parity tests)
    step_logits: list[np.ndarray] = field(default_factory=list)  # logits that chose each token (keep_prompt_logits)


def _prefill(decoder: ValuesDecoder, prompt_embeds: np.ndarray, prefix: tuple | None) -> np.ndarray:
    """Logits `[V]` of the last prompt position (the decoder returns only that one, on a 1-long axis); with `prefix`
    (a snapshot after the first P positions), only the rest of the prompt is run. The call that produces the prompt's
    logits counts as the prefill."""
    if prefix is None:
        return decoder.prefill(prompt_embeds)[-1]
    decoder.restore(prefix)
    return decoder.step(prompt_embeds[decoder.past_len:])[-1]


def _embed(table: np.ndarray, ids: list[int], dtype) -> np.ndarray:
    return np.asarray(table[np.asarray(ids, dtype=np.int64)], dtype=dtype)


class TokenEmbeds:
    """Embedding rows of the token runs constrained decoding feeds, looked up once per run and kept.

    The grammar has few distinct runs (a decision plus the tokens it forces), so after the first steps feeding one
    is a dict lookup instead of a table gather, a cast and a copy right after each decoder call, where every numpy
    call meets cold caches. `max_entries` bounds the cache for grammars with many runs."""

    def __init__(self, table: np.ndarray, dtype, max_entries: int = 4096) -> None:
        self.table, self.dtype, self.max_entries = table, dtype, max_entries
        self._rows: dict[tuple[int, ...], np.ndarray] = {}
        self._values: dict[tuple[int, ...], object] = {}

    def __call__(self, ids: list[int]) -> np.ndarray:
        key = tuple(ids)
        rows = self._rows.get(key)
        if rows is None:
            rows = np.ascontiguousarray(_embed(self.table, ids, self.dtype))
            rows.flags.writeable = False
            if len(self._rows) < self.max_entries:
                self._rows[key] = rows
        return rows

    def value(self, decoder: ValuesDecoder, ids: list[int]):
        """The run's rows as the decoder's input value (`embeds_value` of its driver), kept like the rows."""
        key = tuple(ids)
        value = self._values.get(key)
        if value is None:
            value = decoder.embeds_value(self(ids))
            if len(self._values) < self.max_entries:
                self._values[key] = value
        return value


def greedy(decoder: ValuesDecoder, embed_table: np.ndarray, prompt_embeds: np.ndarray, max_new_tokens: int,
           stop_ids: set[int], keep_prompt_logits: bool = False, prefix: tuple | None = None) -> Generation:
    """Unconstrained greedy decoding (the reference's `generate(do_sample=False)`): stop at a stop id or the cap."""
    t0 = time.perf_counter()
    logits = _prefill(decoder, prompt_embeds, prefix)
    prefill_ms = (time.perf_counter() - t0) * 1e3
    first = logits.copy() if keep_prompt_logits else None
    kept: list[np.ndarray] = []
    out: list[int] = []
    t1 = time.perf_counter()
    while True:
        if keep_prompt_logits:
            kept.append(logits.copy())
        tok = int(np.argmax(logits))
        out.append(tok)
        if tok in stop_ids or len(out) >= max_new_tokens:
            break
        logits = decoder.step(_embed(embed_table, [tok], decoder.embed_dtype))[-1]
    decode_ms = (time.perf_counter() - t1) * 1e3
    return Generation(out, prefill_ms, decode_ms, decoder.calls - 1, 0, decoder.call_ms[1:], first, kept)


def constrained(decoder: ValuesDecoder, embed_table: np.ndarray, prompt_embeds: np.ndarray, trie: TokenTrie,
                keep_prompt_logits: bool = False, prefix: tuple | None = None,
                token_embeds: TokenEmbeds | None = None) -> Generation:
    """Greedy decoding restricted to the trie, with fast-forward of forced tokens and early stop. `token_embeds`
    (kept by the caller across steps) caches the rows of the token runs fed; None looks them up each time."""
    if token_embeds is None or token_embeds.table is not embed_table or token_embeds.dtype != decoder.embed_dtype:
        token_embeds = TokenEmbeds(embed_table, decoder.embed_dtype)
    t0 = time.perf_counter()
    logits = _prefill(decoder, prompt_embeds, prefix)
    prefill_ms = (time.perf_counter() - t0) * 1e3
    first = logits.copy() if keep_prompt_logits else None
    t1 = time.perf_counter()
    node = trie.root
    out: list[int] = []
    pending: list[int] = []
    forced = 0
    while not node.is_leaf:
        if len(node.children) == 1:
            tok = next(iter(node.children))
            forced += 1
        else:
            if pending:  # the logits for this choice need every token appended since the last call (the last
                # of them gives the only logits the decoder returns)
                logits = decoder.step(token_embeds.value(decoder, pending))[-1]
                pending = []
            tok = node.allowed_ids[int(logits.take(node.allowed).argmax())]  # first of equal maxima, as np.argmax
        out.append(tok)
        pending.append(tok)
        node = node.children[tok]
    decode_ms = (time.perf_counter() - t1) * 1e3
    return Generation(out, prefill_ms, decode_ms, decoder.calls - 1, forced, decoder.call_ms[1:], first)
