"""The LLM decoder over plain onnxruntime: one prefill on `inputs_embeds`, then decode calls with the KV cache.

Two drivers of the same graph, chosen by the session's first provider in one place (`open_decoder`, what the
policy calls):

* `ValuesDecoder` where the provider keeps tensors in host memory (the CPU): the presents of one call are fed back
  as the next call's pasts as ORT-owned values (`run_with_ort_values`), so the KV cache never round-trips through
  numpy and each call hands ORT one dict. Rebinding every past/present slot of the graph (2 x 2 x layers IOBinding
  calls, their shapes change every call) costs more host time per call than that, and on host memory the buffers
  it saves copying are the same ones (docs/gpu.md has the figures).
* `OrtDecoder` where the provider has device memory (CUDA): IOBinding with the KV cache and the embeddings on the
  device, only the last position's logits copied to the host; `run_with_ort_values` would copy the whole cache to
  the host and back every call.

Both give the same logits on the CPU (tests/test_policy_device_decoder.py).

Contract (the build manifest's `decoder` artifact, checked by runtime/artifacts/manifest.py): `inputs_embeds
[1,S,H]`, `attention_mask [1,P+S] int64`, `position_ids [1,S] int64`, `past_key_values.{i}.key/.value [1,kvh,P,hd]`
-> `logits [1,1,V]` (the last input position only: greedy and constrained decoding read nothing else),
`present.{i}.key/.value [1,kvh,P+S,hd]` (concat layout).
"""

from __future__ import annotations

import time
import weakref

import numpy as np
import onnxruntime as ort

from runtime.errors import ConfigError

_FLOAT = {"tensor(float)": np.float32, "tensor(float16)": np.float16}
_DEVICES = {"CUDAExecutionProvider": "cuda"}  # every other provider the decoder may run on keeps tensors in host memory


def _ort_value(a: np.ndarray, dtype: type | None = None) -> ort.OrtValue:
    """A CPU OrtValue over a C-contiguous copy of `a` in `dtype` (no copy when it already is one)."""
    return ort.OrtValue.ortvalue_from_numpy(np.ascontiguousarray(a, dtype=dtype))


class ValuesDecoder:
    """Stateful driver of the decoder graph for one generation: `prefill(embeds)`, then `step(embeds)`; the presents
    come back as CPU values (`run_with_ort_values`) and are fed back as the next call's pasts. The driver for host
    memory providers (`open_decoder`); on a GPU provider the whole cache would cross to the host and back every
    call. Also drives bench/policy.py's format-1 comparison and bench/gpu.py's host baseline."""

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




class KvSnapshot:
    """The cache after some call: which buffer set holds it and its length. While a snapshot lives its set is
    pinned (never written to), so restoring it any number of times is exact and copies nothing."""

    def __init__(self, kv_set: _KvSet | None, past_len: int) -> None:
        self.kv_set, self.past_len = kv_set, past_len
        if kv_set is not None:
            kv_set.pins += 1
            weakref.finalize(self, kv_set.unpin)


class _KvSet:
    """One buffer per past/present name on the decoder's device, `capacity` tokens long ([1,kvh,capacity,hd])."""

    def __init__(self, n: int, kvh: int, hd: int, capacity: int, dtype: type, device: str) -> None:
        self.capacity, self.pins = capacity, 0
        self.values = [ort.OrtValue.ortvalue_from_shape_and_type([kvh * capacity * hd], dtype, device, 0)
                       for _ in range(n)]
        self.ptrs = [v.data_ptr() for v in self.values]

    def unpin(self) -> None:
        self.pins -= 1


class OrtDecoder(ValuesDecoder):
    """The decoder with its state on the provider's device (IOBinding): the driver for CUDA (`open_decoder`); it
    runs on the CPU too (host memory as the "device"), where the parity tests check it against `ValuesDecoder`.

    The concat-layout graph reads `past [1,kvh,P,hd]` and writes `present [1,kvh,P+S,hd]`, so the cache lives in
    buffer sets bound by pointer: each call reads one set and writes another (ping-pong), neither ever crossing to
    the host. Sets are pre-allocated for `reserve_tokens` (default the context window up to 1024 tokens) and a set
    that is too short for a call is replaced before that call writes it (the set it reads is never touched, so
    nothing is copied). Embeddings are bound as device values (`embeds_value`: the trie's token runs are uploaded
    once and kept); only `logits [1,1,V]` is bound to host memory, the one copy out per call.
    """

    def __init__(self, session: ort.InferenceSession, decoder: dict, reserve_tokens: int | None = None) -> None:
        super().__init__(session, decoder)
        self.device = _DEVICES.get(session.get_providers()[0], "cpu")
        self.reserve = min(self.max_context, reserve_tokens or 1024)
        self._io = session.io_binding()
        self._sets: list[_KvSet] = []
        self._read: _KvSet | None = None
        self._empty_kv = ort.OrtValue.ortvalue_from_shape_and_type([1], self.kv_dtype, self.device, 0)
        out = next(o for o in session.get_outputs() if o.name == "logits")
        vocab = out.shape[2] if isinstance(out.shape[2], int) else int(decoder["vocab_size"])
        self._logits_dtype = _FLOAT.get(out.type, np.float32)
        self._logits = np.zeros((1, 1, vocab), dtype=self._logits_dtype)
        self._kv_shape = [1, self.num_kv_heads, 0, self.head_dim]
        for _ in range(2):
            self._new_set(self.reserve)

    def _new_set(self, tokens: int) -> _KvSet:
        kv = _KvSet(len(self.past_names), self.num_kv_heads, self.head_dim, tokens, self.kv_dtype, self.device)
        self._sets.append(kv)
        return kv

    def _write_set(self, needed: int) -> _KvSet:
        """A set that is neither read by this call nor pinned by a snapshot, at least `needed` tokens long."""
        for i, kv in enumerate(self._sets):
            if kv is not self._read and kv.pins == 0:
                if kv.capacity >= needed:
                    return kv
                self._sets.pop(i)  # too short: replaced (its old contents are not needed by anyone)
                return self._new_set(max(needed, min(self.max_context, 2 * kv.capacity)))
        return self._new_set(max(needed, self.reserve))

    def reset(self) -> None:
        """Forget the KV cache (a new prompt); the buffers are kept."""
        self._read = None
        self.past_len = 0
        self.calls = 0
        self.call_ms = []

    def embeds_value(self, embeds: np.ndarray) -> ort.OrtValue:
        """`embeds` [S,H] uploaded once as the device value `step` takes (kept by `TokenEmbeds` for the trie's runs)."""
        return ort.OrtValue.ortvalue_from_numpy(np.ascontiguousarray(np.asarray(embeds)[None], self.embed_dtype),
                                                self.device, 0)

    def _run(self, embeds: np.ndarray | ort.OrtValue) -> np.ndarray:
        value = embeds if isinstance(embeds, ort.OrtValue) else self.embeds_value(embeds)
        p, s = self.past_len, int(value.shape()[1])
        if p + s > self.max_context:
            raise ConfigError(f"{p + s} tokens exceed the decoder's context of {self.max_context}")
        io, read, write = self._io, self._read, self._write_set(p + s)
        past_shape, present_shape = [1, self.num_kv_heads, p, self.head_dim], [1, self.num_kv_heads, p + s,
                                                                               self.head_dim]
        empty = self._empty_kv.data_ptr()
        for k, (past, present) in enumerate(zip(self.past_names, self.present_names)):
            io.bind_input(past, self.device, 0, self.kv_dtype, past_shape, read.ptrs[k] if read else empty)
            io.bind_output(present, self.device, 0, self.kv_dtype, present_shape, write.ptrs[k])
        io.bind_ortvalue_input("inputs_embeds", value)
        io.bind_cpu_input("attention_mask", self._ones[:, : p + s])
        io.bind_cpu_input("position_ids", self._positions[:, p : p + s])
        io.bind_output("logits", "cpu", 0, self._logits_dtype, [1, 1, self._logits.shape[2]],
                       self._logits.ctypes.data)
        t0 = time.perf_counter()
        self.session.run_with_iobinding(io)
        self.call_ms.append((time.perf_counter() - t0) * 1e3)
        self._read = write
        self.past_len += s
        self.calls += 1
        return self._logits[0].copy()  # [1, V]: the buffer is written again by the next call

    def snapshot(self) -> KvSnapshot:
        """The cache after the last call; its buffers stay untouched while the snapshot is referenced."""
        return KvSnapshot(self._read, self.past_len)

    def restore(self, state: KvSnapshot) -> None:
        """Continue from a `snapshot()` (several prompts that share a prefix are prefilled once)."""
        self._read, self.past_len = state.kv_set, state.past_len
        self.calls = 0
        self.call_ms = []

    def step(self, embeds: np.ndarray | ort.OrtValue) -> np.ndarray:
        """Feed one or more new tokens' embeddings `[S,H]` (or an `embeds_value`) after the cached ones; returns the
        last one's logits `[1,V]`."""
        if self._read is None:
            raise ConfigError("decoder.step() before prefill()")
        return self._run(embeds)


def driver_for(provider: str) -> type[ValuesDecoder]:
    """The decoder driver for a session whose first provider is `provider`: `OrtDecoder` (IOBinding, the KV cache
    kept in device memory) for a provider with device memory, `ValuesDecoder` (presents fed back as host values,
    less host time per call) for one that keeps tensors in host memory."""
    return OrtDecoder if provider in _DEVICES else ValuesDecoder


def open_decoder(session: ort.InferenceSession, decoder: dict, reserve_tokens: int | None = None) -> ValuesDecoder:
    """The driver `driver_for` picks for `session`, over the manifest's `decoder` facts; `reserve_tokens` sizes
    `OrtDecoder`'s pre-allocated buffers (a host values driver allocates nothing ahead)."""
    cls = driver_for(session.get_providers()[0])
    return OrtDecoder(session, decoder, reserve_tokens) if cls is OrtDecoder else cls(session, decoder)
