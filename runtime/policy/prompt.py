"""The reference prompt, its fixed-offset splice, the action history and the token caps (reference §7.3, §7.4).

The prompt string is the reference's (POL:436-459) with the chat markers of the build's tokenizer:

    USER "\\n" IMAGE*T "\\nInstruction:\\n" INSTRUCTION "\\nHistory actions:\\n" H1 H2 H3 H4 END "\\n" ASSISTANT
    "\\nNext action:\\n"

with T = 576 + Ni + Nz. After the embedding lookup the 3D tokens overwrite positions [2, 2+T) - a fixed offset,
not "the <image> positions" - so with a BOS-prepending tokenizer the newline after USER is dropped and the last
placeholder embedding(s) stay in the sequence (reference §11 row 14). A runtime must reproduce that arithmetic.
"""

from __future__ import annotations

import json
import logging
from collections import OrderedDict, deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from runtime.errors import ConfigError
from runtime.norms import row_norms

log = logging.getLogger(__name__)

SPLICE_OFFSET = 2  # POL:452-456: E[0:2] ++ 3D tokens ++ E[2+T:]
HISTORY_LENGTH = 4
HISTORY_PAD = "none\n"
MAX_INSTRUCTION_CHARS = 2000  # iter_train.yaml:42
PROMPT_CACHE_SIZE = 64  # (instruction, history) encodes kept by a PromptBuilder


@dataclass(frozen=True)
class ChatFormat:
    """The chat markers the prompt is written with; `phi3` is the reference's, `chatml` the demo build's (SmolLM2).

    SmolLM2 has no `<|user|>`, `<|end|>`, `<|assistant|>` or `<image>`: the demo maps them to `<|im_start|>user`,
    `<|im_end|>`, `<|im_start|>assistant` and, unless the build's tokenizer_config.json names an `image_token` that
    is one token, to `<|endoftext|>`. Its tokenizer prepends no BOS, so positions 0-1 are `<|im_start|>`, `user` and
    the splice at offset 2 drops the newline exactly as the reference's does after `<s>`, `<|user|>`.
    """

    name: str
    user: str
    end: str
    assistant: str
    image_token: str
    splice_offset: int = SPLICE_OFFSET

    @property
    def answer_context(self) -> str:
        """The prompt's tail, after which the model writes the action (used to tokenise the grammar in place)."""
        return self.assistant + "\nNext action:\n"

    def markers(self) -> tuple[str, ...]:
        return (self.user, self.end, self.assistant, self.image_token)


PHI3 = ChatFormat("phi3", "<|user|>", "<|end|>", "<|assistant|>", "<image>")
CHATML = ChatFormat("chatml", "<|im_start|>user", "<|im_end|>", "<|im_start|>assistant", "<|endoftext|>")


def _single_id(tokenizer, text: str) -> int | None:
    ids = tokenizer.encode(text, add_special_tokens=False).ids
    return ids[0] if len(ids) == 1 else None


def choose_chat_format(tokenizer, tokenizer_config: dict | None = None) -> ChatFormat:
    """Pick the prompt markers for a tokenizer: Phi-3 markers when it has them, else ChatML; config may override.

    `tokenizer_config` is the build's tokenizer_config.json. A `dynam3d_chat_format` object in it (keys of
    `ChatFormat`) wins; an `image_token` entry names the placeholder (it must be one token).
    """
    cfg = tokenizer_config or {}
    if "dynam3d_chat_format" in cfg:
        try:
            fmt = ChatFormat(**cfg["dynam3d_chat_format"])
        except TypeError as exc:
            raise ConfigError(f"tokenizer_config.json dynam3d_chat_format is invalid ({exc}); keys are name, user, "
                              "end, assistant, image_token, splice_offset") from None
    elif all(tokenizer.token_to_id(t) is not None for t in ("<|user|>", "<|end|>", "<|assistant|>")):
        fmt = PHI3
    elif all(tokenizer.token_to_id(t) is not None for t in ("<|im_start|>", "<|im_end|>")):
        fmt = CHATML
    else:
        raise ConfigError("the build's tokenizer has neither Phi-3 (<|user|>, <|end|>, <|assistant|>) nor ChatML "
                          "(<|im_start|>, <|im_end|>) markers; add a dynam3d_chat_format entry to "
                          "tokenizer_config.json")
    image = cfg.get("image_token")
    if image and _single_id(tokenizer, image) is not None:
        fmt = ChatFormat(fmt.name, fmt.user, fmt.end, fmt.assistant, image, fmt.splice_offset)
    elif _single_id(tokenizer, fmt.image_token) is None:
        if fmt.name == "chatml" or "dynam3d_chat_format" in cfg:
            raise ConfigError(f"the image placeholder {fmt.image_token!r} is not a single token of the build's "
                              "tokenizer; name one in tokenizer_config.json image_token")
        fmt = ChatFormat(fmt.name, fmt.user, fmt.end, fmt.assistant, CHATML.image_token, fmt.splice_offset)
        if _single_id(tokenizer, fmt.image_token) is None:
            raise ConfigError("the build's tokenizer has no single-token image placeholder (<image>); add one")
    if _single_id(tokenizer, fmt.end) is None:
        raise ConfigError(f"the end marker {fmt.end!r} is not a single token of the build's tokenizer")
    return fmt


def load_tokenizer(folder: Path):
    """`tokenizers.Tokenizer` from folder/tokenizer.json and the parsed tokenizer_config.json (or {})."""
    from tokenizers import Tokenizer

    path = Path(folder) / "tokenizer.json"
    if not path.exists():
        raise ConfigError(f"no tokenizer.json in {folder}; re-export the build")
    cfg_path = Path(folder) / "tokenizer_config.json"
    cfg = json.loads(cfg_path.read_text()) if cfg_path.exists() else {}
    return Tokenizer.from_file(str(path)), cfg


class ActionHistory:
    """The last four generated texts, each followed by "\\n"; "none\\n" until filled (POL:466-468, VFF:183)."""

    def __init__(self, length: int = HISTORY_LENGTH) -> None:
        if length < 0:
            raise ConfigError(f"history length must be >= 0, got {length}")
        self.length = length
        self._items: deque[str] = deque([HISTORY_PAD] * length, maxlen=length or None)

    def push(self, text: str) -> None:
        """Add a generated text (already cut at the end marker); the oldest entry drops out."""
        if self.length:
            self._items.append(text + "\n")

    def load(self, entries: list[str]) -> None:
        """Replace the entries (each already ending in "\\n"), e.g. to resume an episode from a run folder."""
        if len(entries) != self.length:
            raise ConfigError(f"history needs {self.length} entries, got {len(entries)}")
        self._items = deque(entries, maxlen=self.length or None)

    def reset(self) -> None:
        self._items = deque([HISTORY_PAD] * self.length, maxlen=self.length or None)

    @property
    def entries(self) -> list[str]:
        return list(self._items)


@dataclass
class Prompt:
    """Token ids of one prompt and where the 3D tokens go: positions [offset, offset + n_3d) of `input_ids`."""

    input_ids: np.ndarray  # int64 [L]
    offset: int
    n_patch: int
    n_instance: int
    n_zone: int
    instruction: str

    @property
    def n_3d(self) -> int:
        return self.n_patch + self.n_instance + self.n_zone

    def __len__(self) -> int:
        return int(self.input_ids.shape[0])


class PromptBuilder:
    """Writes the reference prompt with a tokenizer and a chat format, and splices token embeddings into it.

    The placeholder is a special token, so the tokenizer cuts the text around it and a run of T placeholders encodes
    as T copies of its id between the same pieces: the prompt is tokenised once with a single placeholder and the id
    repeated, a fraction of the cost of encoding ~700 tokens. Whether that holds for the build's tokenizer is checked
    once here against a full encode; if it does not, every prompt is encoded in full.
    """

    def __init__(self, tokenizer, chat_format: ChatFormat) -> None:
        self.tokenizer = tokenizer
        self.format = chat_format
        self.image_id = _single_id(tokenizer, chat_format.image_token)
        self.end_id = _single_id(tokenizer, chat_format.end)
        if self.image_id is None or self.end_id is None:
            raise ConfigError(f"chat format {chat_format.name}: {chat_format.image_token!r} and {chat_format.end!r} "
                              "must each be a single token")
        # (instruction, history) -> (ids with one placeholder, where it is or -1 when there is not exactly one), for
        # the most recent `PROMPT_CACHE_SIZE` keys: the history is the last four actions, and a run repeats them
        # (a corridor is "move 3 steps." again and again), so most steps skip the tokenizer's encode
        self._encoded: OrderedDict[tuple, tuple[np.ndarray, int]] = OrderedDict()
        self._cleaned: dict[str, str] = {}  # history entries repeat step after step: each is cleaned once
        sample = ("go to the kitchen", [HISTORY_PAD, "turn left 2 steps, move 3 steps.\n"])
        self.expands_placeholders = True
        self.expands_placeholders = np.array_equal(self._ids(*sample, 5), self._full_ids(*sample, 5))

    def _clean(self, text: str) -> str:
        for marker in self.format.markers():
            text = text.replace(marker, "")
        return text

    def _clean_inputs(self, instruction: str, history: list[str]) -> tuple[str, list[str]]:
        """The instruction and history as the prompt holds them: markers removed, the instruction capped."""
        return self._clean(instruction)[:MAX_INSTRUCTION_CHARS], self._clean_history(history)

    def _clean_history(self, history: list[str]) -> list[str]:
        out = []
        for h in history:
            c = self._cleaned.get(h)
            if c is None:
                c = self._clean(h)
                if len(self._cleaned) < 1024:
                    self._cleaned[h] = c
            out.append(c)
        return out

    def _one_placeholder(self, instruction: str, history: list[str]) -> tuple[np.ndarray, int]:
        """Ids of the prompt with a single placeholder (one encode per (instruction, history)) and its index, -1
        when the instruction or history tokenised into the placeholder id too (no shortcut then)."""
        key = (instruction, tuple(history))
        made = self._encoded.get(key)
        if made is None:
            one = self._full_ids(instruction, history, 1)
            one.flags.writeable = False
            at = np.flatnonzero(one == self.image_id)
            made = (one, int(at[0]) if at.size == 1 else -1)
            self._encoded[key] = made
            if len(self._encoded) > PROMPT_CACHE_SIZE:
                self._encoded.popitem(last=False)
        else:
            self._encoded.move_to_end(key)
        return made

    def text(self, instruction: str, history: list[str], n_3d: int) -> str:
        """The prompt string of POL:436-446 with this format's markers."""
        f = self.format
        return (f.user + "\n" + f.image_token * n_3d + "\nInstruction:\n" + instruction + "\nHistory actions:\n"
                + "".join(history) + f.end + "\n" + f.assistant + "\nNext action:\n")

    def _full_ids(self, instruction: str, history: list[str], n_3d: int) -> np.ndarray:
        return np.asarray(self.tokenizer.encode(self.text(instruction, history, n_3d)).ids, dtype=np.int64)

    def _ids(self, instruction: str, history: list[str], n_3d: int) -> np.ndarray:
        """Token ids of the prompt: one encode with a single placeholder per (instruction, history), expanded."""
        if n_3d < 1 or not self.expands_placeholders:
            return self._full_ids(instruction, history, n_3d)
        one, i = self._one_placeholder(instruction, history)
        if i < 0:  # the instruction or history tokenised into the placeholder id: no shortcut
            return self._full_ids(instruction, history, n_3d)
        return np.concatenate([one[:i], np.full(n_3d, self.image_id, dtype=np.int64), one[i + 1 :]])

    def build(self, instruction: str, history: list[str], n_patch: int, n_instance: int = 0,
              n_zone: int = 0) -> Prompt:
        """Tokenise the prompt (with the tokenizer's own BOS handling) and check the splice fits."""
        instruction, history = self._clean_inputs(instruction, history)
        n_3d = n_patch + n_instance + n_zone
        ids = self._ids(instruction, history, n_3d)
        off = self.format.splice_offset
        n_img = int(np.count_nonzero(ids == self.image_id))
        if n_img != n_3d or len(ids) < off + n_3d:
            raise ConfigError(f"the prompt has {n_img} image placeholders for {n_3d} 3D tokens (length {len(ids)}, "
                              f"splice offset {off}); the tokenizer splits {self.format.image_token!r}")
        return Prompt(ids, off, n_patch, n_instance, n_zone, instruction)

    def fixed_length(self, instruction: str, history: list[str], n_patch: int) -> int:
        """Prompt length without instance or zone tokens; each of those adds exactly one token. Counted from the
        single-placeholder ids where the shortcut holds (what `build` would return, without making it)."""
        if n_patch >= 1 and self.expands_placeholders:
            one, i = self._one_placeholder(*self._clean_inputs(instruction, history))
            if i >= 0 and len(one) - 1 >= self.format.splice_offset:  # the splice fits, as `build` checks
                return len(one) - 1 + n_patch
        return len(self.build(instruction, history, n_patch))


def _check_splice(length: int, width: int, n: int, tokens_width: tuple, offset: int) -> None:
    if length < offset + n:
        raise ConfigError(f"cannot splice {n} 3D tokens at offset {offset} into a {length}-token prompt")
    if tokens_width != (width,):
        raise ConfigError(f"3D tokens of width {tokens_width} do not match the LLM width ({width},)")


def splice(text_embeds: np.ndarray, tokens_3d: np.ndarray, offset: int = SPLICE_OFFSET) -> np.ndarray:
    """E' = E[0:offset] ++ tokens_3d ++ E[offset+T:], the length unchanged (POL:452-456)."""
    n = tokens_3d.shape[0]
    _check_splice(text_embeds.shape[0], text_embeds.shape[1], n, tokens_3d.shape[1:], offset)
    out = text_embeds.copy()
    out[offset: offset + n] = tokens_3d
    return out


def assemble_embeds(embed_table: np.ndarray, input_ids: np.ndarray,
                    parts: list[np.ndarray | tuple[np.ndarray, np.ndarray]], offset: int = SPLICE_OFFSET) -> np.ndarray:
    """`splice(embed_table[input_ids], concat(parts), offset)` as float32 in one buffer, without looking up the
    rows the 3D tokens overwrite (the loop's hot path: ~600 of ~700 rows). A part given as a pair (a, b) is a + b,
    added straight into its rows (the patch tokens' two terms: no summed copy first)."""
    shapes = []
    for part in parts:
        if isinstance(part, tuple):
            a, b = part
            if a.shape != b.shape:
                raise ConfigError(f"the two terms of a 3D-token part differ in shape: {a.shape} and {b.shape}")
            part = a
        shapes.append(part.shape)
    n = sum(int(sh[0]) for sh in shapes)
    width = embed_table.shape[1]
    for sh in shapes:  # every part must be as wide as the LLM; the total must fit after `offset`
        _check_splice(len(input_ids), width, n, sh[1:], offset)
    out = np.empty((len(input_ids), width), dtype=np.float32)
    out[:offset] = embed_table[input_ids[:offset]]
    at = offset
    for part, sh in zip(parts, shapes):
        rows = out[at : at + sh[0]]
        if isinstance(part, tuple):
            np.add(part[0], part[1], out=rows)
        else:
            rows[...] = part
        at += sh[0]
    out[at:] = embed_table[input_ids[at:]]
    return out


def nearest_first(positions: np.ndarray, k: int) -> np.ndarray:
    """Indices of the k positions nearest the agent (origin of the agent frame), returned in their original order.

    The cap keeps the nearest tokens but not a new order: the reference feeds instances and zones in memory order.
    """
    n = positions.shape[0]
    if k >= n:
        return np.arange(n)
    if k <= 0:
        return np.zeros(0, dtype=np.int64)
    d = row_norms(np.asarray(positions))
    keep = np.argsort(d, kind="stable")[:k]
    return np.sort(keep)


@dataclass(frozen=True)
class TokenCaps:
    """How many instance and zone tokens one prompt takes, after the configured caps and the context window."""

    n_instance: int
    n_zone: int
    instance_cut: int  # tokens dropped by a cap
    zone_cut: int
    instruction: str  # the instruction, shortened when even a prompt with no 3D memory tokens would not fit


def plan_caps(builder: PromptBuilder, instruction: str, history: list[str], n_patch: int, n_instance: int,
              n_zone: int, max_instance: int, max_zone: int, max_context: int, max_new_tokens: int) -> TokenCaps:
    """Cap instance and zone counts so prompt + new tokens never exceed `max_context`; warn when a cap cuts."""
    budget = max_context - max_new_tokens
    fixed = builder.fixed_length(instruction, history, n_patch)
    if fixed > budget:
        lo, hi = 0, len(instruction)  # longest instruction prefix that fits
        while lo < hi:
            mid = (lo + hi + 1) // 2
            if builder.fixed_length(instruction[:mid], history, n_patch) <= budget:
                lo = mid
            else:
                hi = mid - 1
        if builder.fixed_length(instruction[:lo], history, n_patch) > budget:
            raise ConfigError(f"the context window ({max_context} tokens) cannot hold {n_patch} patch tokens and "
                              f"{max_new_tokens} new tokens; lower max_new_tokens or use a longer-context build")
        log.warning("instruction cut from %d to %d characters to fit the %d-token context", len(instruction), lo,
                    max_context)
        instruction = instruction[:lo]
        fixed = builder.fixed_length(instruction, history, n_patch)
    room = budget - fixed
    ni = min(n_instance, max_instance, room)
    nz = min(n_zone, max_zone, room - ni)
    if ni < n_instance or nz < n_zone:
        log.warning("3D tokens capped: instances %d -> %d, zones %d -> %d (caps %d/%d, context %d, prompt %d)",
                    n_instance, ni, n_zone, nz, max_instance, max_zone, max_context, fixed + ni + nz)
    return TokenCaps(ni, nz, n_instance - ni, n_zone - nz, instruction)
