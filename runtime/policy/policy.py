"""`Policy`: (current view, memory read-out, instruction, last four actions) -> one `Action`, per navigation step.

One step = token heads (tokens.py) -> reference prompt + fixed-offset splice (prompt.py) -> prefill + greedy decode
over ORT (decoder.py, generate.py), constrained by the action trie unless configured off -> cut at the end marker
-> the reference parser (actions.py) -> history update. Counts and times of each step land in `StepStats`.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from runtime.artifacts.npy import NpyArtifactError, load_npy
from runtime.errors import ConfigError
from runtime.policy.actions import DEFAULT_STEP_LIMIT, Action, apply_step_limit, is_grammatical, try_parse_action
from runtime.policy.decoder import open_decoder
from runtime.policy.generate import Generation, TokenEmbeds, constrained, greedy
from runtime.policy.grammar import ActionGrammar, TokenTrie
from runtime.policy.prompt import (
    ActionHistory,
    PromptBuilder,
    assemble_embeds,
    choose_chat_format,
    load_tokenizer,
    nearest_first,
    plan_caps,
)
from runtime.policy.tokens import N_PATCH, TokenEncoder
from runtime.policy.watchdog import StallWatchdog

log = logging.getLogger(__name__)


@dataclass
class PolicyConfig:
    """What the policy may do per step. Defaults are the reference's (§9) plus caps it lacks."""

    constrained: bool = True  # decode only action strings of `grammar` (False = reference greedy, for parity)
    max_new_tokens: int = 20  # POL:463
    max_instance_tokens: int = 256  # nearest first; the reference is uncapped (5 m radius)
    max_zone_tokens: int = 256  # nearest first; the reference is uncapped (100 m radius)
    history_length: int = 4
    step_limit: int = DEFAULT_STEP_LIMIT
    stall_bound_s: float | None = None  # None = no watchdog
    grammar: ActionGrammar = field(default_factory=ActionGrammar)

    def __post_init__(self) -> None:
        if self.max_new_tokens < 1:
            raise ConfigError(f"max_new_tokens must be >= 1 (the reference uses 20), got {self.max_new_tokens}")
        for name in ("max_instance_tokens", "max_zone_tokens"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.step_limit < 1:
            raise ConfigError(f"step_limit must be >= 1 (the reference uses 50), got {self.step_limit}")
        if self.stall_bound_s is not None and self.stall_bound_s <= 0:
            raise ConfigError(f"stall_bound_s must be > 0 or None, got {self.stall_bound_s}")


@dataclass
class PolicyInput:
    """One step's inputs. Positions are in the agent frame (x right, y forward, z up; reference §7.2)."""

    instruction: str
    pixel_values: np.ndarray  # [1,3,336,336] CLIP-normalised current view (runtime.perception.preprocess)
    patch_pos: np.ndarray  # [576,6] [x_cam, y_cam, z_cam, sin theta, cos theta, s] of the current cells
    instance_features: np.ndarray | None = None  # [Ni,D] in memory order
    instance_positions: np.ndarray | None = None  # [Ni,3]
    zone_features: np.ndarray | None = None  # [Nz,D]
    zone_positions: np.ndarray | None = None  # [Nz,3]


@dataclass
class StepStats:
    """What the profiler records per step."""

    prompt_tokens: int = 0
    instance_tokens: int = 0
    zone_tokens: int = 0
    instance_cut: int = 0
    zone_cut: int = 0
    new_tokens: int = 0
    decode_calls: int = 0
    forced_tokens: int = 0
    tokens_ms: float = 0.0
    prefill_ms: float = 0.0
    decode_ms: float = 0.0
    llm_ms: float = 0.0
    total_ms: float = 0.0
    stalled: bool = False
    grammatical: bool = False
    # (stage, start, end) in `time.perf_counter` seconds: where the step's parts really ran, for the profiler's
    # trace ("prompt" is the text side: caps, tokenising and the splice, around the token heads). Not recorded.
    spans_s: list[tuple[str, float, float]] = field(default_factory=list, repr=False)

    def as_dict(self) -> dict:
        """The recorded fields as a new dict (scalars, so a shallow copy: `dataclasses.asdict`'s deep copy is 20x
        slower); `spans_s` is left out."""
        out = dict(vars(self))
        del out["spans_s"]
        return out


@dataclass
class PolicyStep:
    """The decision of one step with the raw text and its stats."""

    action: Action
    text: str
    token_ids: list[int]
    stats: StepStats


def cut_at_end(text: str, end: str) -> str:
    """text[:text.find(end)] as the reference does: without the marker, find() is -1 and the last char goes (§7.4)."""
    return text[: text.find(end)]


class Policy:
    """The 3D-VLM policy over a build's ORT sessions. Keep one per episode; `reset()` starts a new one."""

    def __init__(self, build, sessions=None, config: PolicyConfig | None = None,
                 on_stall: Callable[[float], None] | None = None) -> None:
        self.build = build
        self.config = config or PolicyConfig()
        if sessions is None:
            from runtime.artifacts.sessions import SessionFactory

            sessions = SessionFactory(build)
        self.sessions = sessions
        self.decoder_info = dict(build.decoder)
        tok_dir = Path(build.path("tokenizer"))
        self.tokenizer, self.tokenizer_config = load_tokenizer(tok_dir if tok_dir.is_dir() else tok_dir.parent)
        self.format = choose_chat_format(self.tokenizer, self.tokenizer_config)
        self.prompts = PromptBuilder(self.tokenizer, self.format)
        self.end_id = self.prompts.end_id
        self.stop_ids = {self.end_id, *[int(i) for i in self.decoder_info.get("eos_token_ids", [])]}
        self.trie = TokenTrie.from_tokenizer(self.tokenizer, self.config.grammar, self.end_id,
                                             context=self.format.answer_context)
        if self.trie.max_length() > self.config.max_new_tokens:
            raise ConfigError(f"the longest action takes {self.trie.max_length()} tokens but max_new_tokens is "
                              f"{self.config.max_new_tokens}; raise it or narrow the grammar")
        # a plain ndarray view of the mapped file: row lookups skip np.memmap's per-index Python overhead
        path = build.path("embed_tokens")
        try:
            self.embed_table = np.asarray(load_npy(path))
        except NpyArtifactError as exc:
            raise ConfigError(str(exc)) from None
        if self.embed_table.ndim != 2 or self.embed_table.shape[1] != build.hidden_size:
            raise ConfigError(f"{path}: shape {list(self.embed_table.shape)}, the build's LLM needs "
                              f"[vocabulary, {build.hidden_size}]; re-export the build")
        self.tokens = TokenEncoder(sessions, build.hidden_size, build.feature_dim)
        self.decoder = open_decoder(sessions.session("decoder"), self.decoder_info)  # the driver for its provider
        self.token_embeds = TokenEmbeds(self.embed_table, self.decoder.embed_dtype)  # rows of the trie's token runs
        self.history = ActionHistory(self.config.history_length)
        self.watchdog = StallWatchdog(self.config.stall_bound_s, on_stall)
        self._read: dict[tuple[int, ...], tuple[str, Action, bool]] = {}  # generated ids -> text, action, grammatical
        self.step_index = 0

    @property
    def stalled(self) -> bool:
        """True while (and after) the current step's LLM call has run past its bound; the loop holds the base."""
        return self.watchdog.stalled.is_set()

    def reset(self) -> None:
        """New episode: history back to "none" x4, step counter to 0."""
        self.history.reset()
        self.step_index = 0

    def build_embeds(self, inp: PolicyInput, stats: StepStats) -> tuple[np.ndarray, np.ndarray]:
        """Prompt ids and spliced `inputs_embeds` [L,H] for one step, with the caps applied."""
        t_start = time.perf_counter()
        cfg = self.config
        d = self.build.feature_dim
        inst_f = np.zeros((0, d), np.float32) if inp.instance_features is None else inp.instance_features
        inst_p = np.zeros((0, 3), np.float32) if inp.instance_positions is None else inp.instance_positions
        zone_f = np.zeros((0, d), np.float32) if inp.zone_features is None else inp.zone_features
        zone_p = np.zeros((0, 3), np.float32) if inp.zone_positions is None else inp.zone_positions
        history = self.history.entries
        caps = plan_caps(self.prompts, inp.instruction, history, N_PATCH, len(inst_f), len(zone_f),
                         cfg.max_instance_tokens, cfg.max_zone_tokens, int(self.decoder_info["max_context"]),
                         cfg.max_new_tokens)
        ki = nearest_first(np.asarray(inst_p, np.float32).reshape(-1, 3), caps.n_instance)
        kz = nearest_first(np.asarray(zone_p, np.float32).reshape(-1, 3), caps.n_zone)
        t0 = time.perf_counter()
        patch = self.tokens.patch_token_parts(inp.pixel_values, inp.patch_pos)  # summed into the prompt's rows
        inst = self.tokens.instance_tokens(np.asarray(inst_f)[ki], np.asarray(inst_p)[ki])
        zone = self.tokens.zone_tokens(np.asarray(zone_f)[kz], np.asarray(zone_p)[kz])
        t1 = time.perf_counter()
        stats.tokens_ms = (t1 - t0) * 1e3
        prompt = self.prompts.build(caps.instruction, history, N_PATCH, len(ki), len(kz))
        embeds = assemble_embeds(self.embed_table, prompt.input_ids, [patch, inst, zone], prompt.offset)
        stats.spans_s += [("prompt", t_start, t0), ("tokens", t0, t1), ("prompt", t1, time.perf_counter())]
        stats.prompt_tokens = len(prompt)
        stats.instance_tokens, stats.zone_tokens = len(ki), len(kz)
        stats.instance_cut, stats.zone_cut = caps.instance_cut, caps.zone_cut
        return prompt.input_ids, embeds

    def generate(self, embeds: np.ndarray, constrained_mode: bool | None = None, prefix: tuple | None = None
                 ) -> Generation:
        """Greedy generation from spliced embeddings (constrained by default as configured).

        `prefix` is a `decoder.snapshot()` taken after prefilling the first rows of `embeds` (shared-prefix prompts
        in tests and benchmarks); None prefills the whole prompt.
        """
        use_trie = self.config.constrained if constrained_mode is None else constrained_mode
        if use_trie:
            return constrained(self.decoder, self.embed_table, embeds, self.trie, prefix=prefix,
                               token_embeds=self.token_embeds)
        return greedy(self.decoder, self.embed_table, embeds, self.config.max_new_tokens, self.stop_ids,
                      prefix=prefix)

    def decode_text(self, ids: list[int]) -> str:
        """Generated ids -> text cut at the end marker, as the reference does (batch_decode, keep specials)."""
        return cut_at_end(self.tokenizer.decode(ids, skip_special_tokens=False), self.format.end)

    def _read_action(self, ids: list[int]) -> tuple[str, Action, bool]:
        """(text, parsed action, grammatical) of generated ids, kept per id sequence: constrained decoding yields
        one of a few hundred strings, so decoding, parsing and checking each once is enough."""
        key = tuple(ids)
        made = self._read.get(key)
        if made is None:
            text = self.decode_text(ids)
            made = (text, try_parse_action(text), is_grammatical(text))
            if len(self._read) < 4096:
                self._read[key] = made
        return made

    def step(self, inp: PolicyInput) -> PolicyStep:
        """Decide one action and advance the history and step counter."""
        t0 = time.perf_counter()
        stats = StepStats()
        _, embeds = self.build_embeds(inp, stats)
        t_gen = time.perf_counter()
        with self.watchdog:
            gen = self.generate(embeds)
        t_prefilled = t_gen + gen.prefill_ms / 1e3
        stats.spans_s += [("prefill", t_gen, t_prefilled),
                          ("decode", t_prefilled, t_prefilled + gen.decode_ms / 1e3)]
        stats.stalled = self.stalled
        stats.llm_ms = self.watchdog.elapsed_s * 1e3
        text, parsed, grammatical = self._read_action(gen.token_ids)
        action = apply_step_limit(parsed, self.step_index, self.config.step_limit)
        self.history.push(text)
        self.step_index += 1
        stats.prefill_ms, stats.decode_ms = gen.prefill_ms, gen.decode_ms
        stats.decode_calls, stats.forced_tokens, stats.new_tokens = gen.decode_calls, gen.forced_tokens, len(
            gen.token_ids)
        stats.grammatical = grammatical
        stats.total_ms = (time.perf_counter() - t0) * 1e3
        log.debug("policy step %d: %r -> %s (%s)", self.step_index - 1, text, action.describe(), stats)
        return PolicyStep(action, text, gen.token_ids, stats)
