"""The LLM decoder over plain onnxruntime: one prefill on `inputs_embeds`, then decode calls with the KV cache.

Contract (contracts.md, `decoder` artifact): `inputs_embeds [1,S,H]`, `attention_mask [1,P+S] int64`,
`position_ids [1,S] int64`, `past_key_values.{i}.key/.value [1,kvh,P,hd]` -> `logits [1,1,V]` (the last input
position only: greedy and constrained decoding read nothing else), `present.{i}.key/.value [1,kvh,P+S,hd]` (concat
layout). The presents of one call are fed back as the next call's
pasts through IOBinding as ORT-owned values, so the KV cache never round-trips through numpy.
"""

from __future__ import annotations

import time

import numpy as np
import onnxruntime as ort

from runtime.errors import ConfigError

_FLOAT = {"tensor(float)": np.float32, "tensor(float16)": np.float16}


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
        self._io = session.io_binding()
        self._past: list | None = None  # OrtValues of the last call's presents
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

    def reset(self) -> None:
        """Forget the KV cache (a new prompt)."""
        self._past = None
        self.past_len = 0
        self.calls = 0
        self.call_ms = []

    def _run(self, embeds: np.ndarray) -> np.ndarray:
        if embeds.ndim == 2:
            embeds = embeds[None]
        s = embeds.shape[1]
        if self.past_len + s > self.max_context:
            raise ConfigError(f"{self.past_len + s} tokens exceed the decoder's context of {self.max_context}")
        io = self._io
        io.clear_binding_inputs()
        io.clear_binding_outputs()
        io.bind_cpu_input("inputs_embeds", np.ascontiguousarray(embeds, dtype=self.embed_dtype))
        io.bind_cpu_input("attention_mask", np.ones((1, self.past_len + s), dtype=np.int64))
        io.bind_cpu_input("position_ids", np.arange(self.past_len, self.past_len + s, dtype=np.int64)[None])
        if self._past is None:
            empty = np.zeros((1, self.num_kv_heads, 0, self.head_dim), dtype=self.kv_dtype)
            for name in self.past_names:
                io.bind_cpu_input(name, empty)
        else:
            for name, value in zip(self.past_names, self._past):
                io.bind_ortvalue_input(name, value)
        io.bind_output("logits", "cpu")
        for name in self.present_names:
            io.bind_output(name, "cpu")
        t0 = time.perf_counter()
        self.session.run_with_iobinding(io)
        self.call_ms.append((time.perf_counter() - t0) * 1e3)
        outs = io.get_outputs()
        self._past = list(outs[1:])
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

    def step(self, embeds: np.ndarray) -> np.ndarray:
        """Feed one or more new tokens' embeddings `[S,H]` after the cached ones; returns the last one's logits
        `[1,V]` (a multi-token fast-forward needs no more)."""
        if self._past is None:
            raise ConfigError("decoder.step() before prefill()")
        return self._run(embeds)
