"""The LLM decoder over plain onnxruntime: one prefill on `inputs_embeds`, then decode calls with the KV cache.

Contract (the build manifest's `decoder` artifact, checked by runtime/artifacts/manifest.py): `inputs_embeds
[1,S,H]`, `attention_mask [1,P+S] int64`, `position_ids [1,S] int64`, `past_key_values.{i}.key/.value [1,kvh,P,hd]`
-> `logits [1,1,V]` (the last input position only: greedy and constrained decoding read nothing else),
`present.{i}.key/.value [1,kvh,P+S,hd]` (concat layout). The presents of one call are fed back as the next call's
pasts as ORT-owned values (`run_with_ort_values`), so the KV cache never round-trips through numpy; that call also
costs less Python time per call than rebinding the ~60 IOBinding slots did (`make bench-loop` shows the split).
"""

from __future__ import annotations

import time

import numpy as np
import onnxruntime as ort

from runtime.errors import ConfigError

_FLOAT = {"tensor(float)": np.float32, "tensor(float16)": np.float16}


def _ort_value(a: np.ndarray, dtype: type | None = None) -> ort.OrtValue:
    """A CPU OrtValue over a C-contiguous copy of `a` in `dtype` (no copy when it already is one)."""
    return ort.OrtValue.ortvalue_from_numpy(np.ascontiguousarray(a, dtype=dtype))


class OrtDecoder:
    """Stateful driver of the decoder graph for one generation: `prefill(embeds)`, then `step(embeds)`."""

    def __init__(self, session: ort.InferenceSession, decoder: dict) -> None:
        self.session = session
        self.num_layers = int(decoder["num_layers"])
        self.num_kv_heads = int(decoder["num_kv_heads"])
        self.head_dim = int(decoder["head_dim"])
        self.hidden_size = int(decoder["hidden_size"])
        self.max_context = int(decoder["max_context"])
        layout = decoder.get("kv_layout", "concat")
        if layout != "concat":
            raise ConfigError(f"decoder kv_layout {layout!r} is not supported by this runtime; export with 'concat'")
        inputs = {i.name: i for i in session.get_inputs()}
        self.past_names = [f"past_key_values.{i}.{kv}" for i in range(self.num_layers) for kv in ("key", "value")]
        self.present_names = [n.replace("past_key_values", "present") for n in self.past_names]
        missing = [n for n in ["inputs_embeds", "attention_mask", "position_ids", *self.past_names] if n not in inputs]
        if missing:
            raise ConfigError(f"the decoder graph lacks inputs {missing}; the build does not follow the contract")
        self._check_logits(session)
        self.embed_dtype = _FLOAT.get(inputs["inputs_embeds"].type, np.float32)
        self.kv_dtype = _FLOAT.get(inputs[self.past_names[0]].type, np.float32)
        self._output_names = ["logits", *self.present_names]
        # every call's attention mask and position ids are views of these: no new arrays right after a decoder run,
        # where each numpy call meets cold caches
        self._ones = np.ones((1, self.max_context), dtype=np.int64)
        self._positions = np.arange(self.max_context, dtype=np.int64)[None]
        self._past: list | None = None  # OrtValues of the last call's presents
        self._empty: list | None = None
        self.past_len = 0
        self.calls = 0
        self.call_ms: list[float] = []

    @staticmethod
    def _check_logits(session: ort.InferenceSession) -> None:
        """Refuse a graph whose `logits` are not [1,1,V] (a format-1 export returned every position)."""
        logits = next((o for o in session.get_outputs() if o.name == "logits"), None)
        if logits is None or len(logits.shape) != 3 or list(logits.shape[:2]) != [1, 1]:
            raise ConfigError(f"the decoder graph's logits are {None if logits is None else logits.shape}, this "
                              "runtime needs [1, 1, V] (last position only); re-export the build with `dynam3d export`")

    def _empty_past(self) -> list:
        """The zero-length pasts of a prefill, made once (an input value is never written to by ORT)."""
        if self._empty is None:
            empty = _ort_value(np.zeros((1, self.num_kv_heads, 0, self.head_dim), dtype=self.kv_dtype))
            self._empty = [empty] * len(self.past_names)
        return self._empty

    def reset(self) -> None:
        """Forget the KV cache (a new prompt)."""
        self._past = None
        self.past_len = 0
        self.calls = 0
        self.call_ms = []

    def _run(self, embeds: np.ndarray | ort.OrtValue) -> np.ndarray:
        if isinstance(embeds, ort.OrtValue):  # made once by the caller (`embeds_value`): [1,S,H] in embed_dtype
            value, s = embeds, int(embeds.shape()[1])
        else:
            if embeds.ndim == 2:
                embeds = embeds[None]
            value, s = None, embeds.shape[1]
        if self.past_len + s > self.max_context:
            raise ConfigError(f"{self.past_len + s} tokens exceed the decoder's context of {self.max_context}")
        feeds = dict(zip(self.past_names, self._past if self._past is not None else self._empty_past()))
        feeds["inputs_embeds"] = value if value is not None else _ort_value(embeds, self.embed_dtype)
        feeds["attention_mask"] = ort.OrtValue.ortvalue_from_numpy(self._ones[:, : self.past_len + s])
        feeds["position_ids"] = ort.OrtValue.ortvalue_from_numpy(self._positions[:, self.past_len : self.past_len + s])
        t0 = time.perf_counter()
        outs = self.session.run_with_ort_values(self._output_names, feeds)
        self.call_ms.append((time.perf_counter() - t0) * 1e3)
        self._past = outs[1:]  # a new list (ORT returns one): never aliased by a snapshot
        self.past_len += s
        self.calls += 1
        return outs[0].numpy()[0]  # [1, V]: the last input position

    def snapshot(self) -> tuple[list | None, int]:
        """The cache state after the last call (ORT values are never written to again, so this is cheap and safe)."""
        return (None if self._past is None else list(self._past), self.past_len)

    def restore(self, state: tuple[list | None, int]) -> None:
        """Continue from a `snapshot()`: e.g. several prompts that share a prefix are prefilled once."""
        past, self.past_len = state
        self._past = None if past is None else list(past)
        self.calls = 0
        self.call_ms = []

    def prefill(self, embeds: np.ndarray) -> np.ndarray:
        """Run the whole prompt `[L,H]` from an empty cache; returns the last position's logits `[1,V]`."""
        self.reset()
        return self._run(embeds)

    def embeds_value(self, embeds: np.ndarray) -> ort.OrtValue:
        """`embeds` [S,H] as the OrtValue `step` takes, made once: a caller that feeds the same rows again (the
        grammar's token runs) keeps it and skips the conversion right after each decoder call. The value reads
        `embeds`' memory (when already contiguous in embed_dtype), so the rows must not be written to later."""
        return _ort_value(np.asarray(embeds)[None], self.embed_dtype)

    def step(self, embeds: np.ndarray | ort.OrtValue) -> np.ndarray:
        """Feed one or more new tokens' embeddings `[S,H]` (or an `embeds_value`) after the cached ones; returns the
        last one's logits `[1,V]` (a multi-token fast-forward needs no more)."""
        if self._past is None:
            raise ConfigError("decoder.step() before prefill()")
        return self._run(embeds)
