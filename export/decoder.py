"""Decoder export and its parity: prefill + decode through onnxruntime vs PyTorch, greedy agreement on fixed prompts.

The ONNX decoder takes `inputs_embeds [1,S,H]`, `attention_mask [1,P+S]`, `position_ids [1,S]` and the concat KV cache
`past_key_values.{i}.key/value [1,kvh,P,hd]`, and returns `logits [1,1,V]` (the last input position only: the lm_head
runs once per call) and `present.{i}.*` (one graph, P = 0 for prefill).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch
from transformers import DynamicCache, LlamaForCausalLM

from export.errors import ExportError
from export.onnx_io import export_module, signature
from export.parity import worse
from models.llm import DecoderWrapper, decoder_facts

FIXED_PROMPTS = [
    "Walk past the sofa and stop at the kitchen door.",
    "Turn left at the hallway and go up the stairs.",
    "Go straight to the red chair, then turn right.",
    "Exit the bedroom and wait next to the plant.",
    "Move forward until you reach the white table.",
    "Turn around and leave the bathroom.",
    "Go through the doorway on your right and stop.",
    "Walk down the corridor and enter the second room.",
    "Stop in front of the television.",
    "Turn right, pass the bookshelf and stop by the window.",
]


def io_names(num_layers: int) -> tuple[list[str], list[str], dict[str, dict[int, str]]]:
    """Input names, output names and dynamic axes of the decoder graph."""
    past = [f"past_key_values.{i}.{kv}" for i in range(num_layers) for kv in ("key", "value")]
    present = [f"present.{i}.{kv}" for i in range(num_layers) for kv in ("key", "value")]
    dyn = {"inputs_embeds": {1: "sequence_length"}, "attention_mask": {1: "total_sequence_length"},
           "position_ids": {1: "sequence_length"}, **{n: {2: "past_sequence_length"} for n in past}}
    return ["inputs_embeds", "attention_mask", "position_ids", *past], ["logits", *present], dyn


def export_decoder(model: LlamaForCausalLM, path: Path, external_data: bool) -> Path:
    """Export the decoder with a sample of S = 5 new tokens over P = 3 past tokens (both axes dynamic)."""
    f = decoder_facts(model)
    s, p = 5, 3
    emb = torch.randn(1, s, f["hidden_size"]) * 0.02
    am = torch.ones(1, p + s, dtype=torch.long)
    pid = torch.arange(p, p + s)[None]
    past = [torch.randn(1, f["num_kv_heads"], p, f["head_dim"]) for _ in range(2 * f["num_layers"])]
    ins, outs, dyn = io_names(f["num_layers"])
    export_module(DecoderWrapper(model), (emb, am, pid, past), path, ins, outs, dyn, external_data)
    logits = signature(path)["outputs"][0]
    if logits["name"] != "logits" or logits["shape"] != [1, 1, f["vocab_size"]]:
        raise ExportError(f"{path}: decoder output {logits['name']} {logits['shape']}, the contract is logits "
                          f"[1, 1, {f['vocab_size']}] (last position only)")
    return path


class OrtDecoder:
    """Minimal concat-KV loop over the ONNX decoder (export-time parity only; the runtime has its own). Embeddings
    and the cache take the graph's float type (fp16 builds); logits come back as fp32."""

    def __init__(self, sess: ort.InferenceSession, facts: dict) -> None:
        self.sess, self.f = sess, facts
        types = {i.name: i.type for i in sess.get_inputs()}
        self.dtype = np.float16 if types["inputs_embeds"] == "tensor(float16)" else np.float32
        self.kv_dtype = np.float16 if types["past_key_values.0.key"] == "tensor(float16)" else np.float32
        self.reset()

    def reset(self) -> None:
        f = self.f
        self.past = [np.zeros((1, f["num_kv_heads"], 0, f["head_dim"]), self.kv_dtype)
                     for _ in range(2 * f["num_layers"])]

    def step(self, embeds: np.ndarray) -> np.ndarray:
        """Feed `[1,S,H]` after the cache; the last position's logits `[1,1,V]`."""
        p, s = self.past[0].shape[2], embeds.shape[1]
        feed = {"inputs_embeds": embeds.astype(self.dtype), "attention_mask": np.ones((1, p + s), np.int64),
                "position_ids": np.arange(p, p + s, dtype=np.int64)[None]}
        for i in range(self.f["num_layers"]):
            feed[f"past_key_values.{i}.key"] = self.past[2 * i]
            feed[f"past_key_values.{i}.value"] = self.past[2 * i + 1]
        out = self.sess.run(None, feed)
        self.past = out[1:]
        return out[0].astype(np.float32)


class TorchDecoder:
    """The same loop in PyTorch with a DynamicCache (the reference for parity)."""

    def __init__(self, model: LlamaForCausalLM) -> None:
        self.model = model
        self.reset()

    def reset(self) -> None:
        self.cache, self.p = DynamicCache(config=self.model.config), 0

    @torch.no_grad()
    def step(self, embeds: np.ndarray) -> np.ndarray:
        """Feed `[1,S,H]` after the cache; the last position's logits `[1,1,V]` (HF's own `logits_to_keep=1`)."""
        s = embeds.shape[1]
        out = self.model(inputs_embeds=torch.from_numpy(embeds.astype(np.float32)),
                         attention_mask=torch.ones(1, self.p + s, dtype=torch.long),
                         position_ids=torch.arange(self.p, self.p + s)[None], cache=self.cache, use_cache=True,
                         logits_to_keep=1)
        self.cache, self.p = out.cache, self.p + s
        return out.logits.numpy()


def greedy(dec, table: np.ndarray, prompt: np.ndarray, steps: int, forced: list[int] | None = None
           ) -> tuple[list[int], list[np.ndarray]]:
    """Prefill `prompt` embeds then `steps` greedy tokens (or the `forced` tokens); returns tokens and the logits
    that chose each of them (prefill's and every decode step's, each `[V]` of a 1-long position axis)."""
    dec.reset()
    logits = _last(dec.step(prompt[None]))
    tokens, all_logits = [], [logits]
    for k in range(steps):
        tok = int(np.argmax(logits)) if forced is None else forced[k]
        tokens.append(tok)
        if k == steps - 1:
            break
        logits = _last(dec.step(table[tok][None, None]))
        all_logits.append(logits)
    return tokens, all_logits


def _last(logits: np.ndarray) -> np.ndarray:
    """`[V]` of a `[1,1,V]` output; any other shape is a graph that does not follow the last-position contract."""
    if logits.ndim != 3 or logits.shape[:2] != (1, 1):
        raise ExportError(f"decoder returned logits {list(logits.shape)}, the contract is [1, 1, V]")
    return logits[0, 0]


def prompt_embeds(tokenizer, table: np.ndarray, n_prompts: int = 10, n_3d: int = 0, seed: int = 0
                  ) -> list[np.ndarray]:
    """The fixed prompts through the chat template -> embeddings; `n_3d` random 3D-token vectors spliced at index 2."""
    rng = np.random.default_rng(seed)
    scale = float(table.std())
    out = []
    for text in FIXED_PROMPTS[:n_prompts]:
        # no tokenizer (a random-weight model with its own vocabulary): random token ids of a typical length
        ids = _chat_ids(tokenizer, text) if tokenizer is not None else rng.integers(0, table.shape[0], 40).tolist()
        e = table[np.asarray(ids)].astype(np.float32)
        if n_3d:
            e = np.concatenate([e[:2], rng.standard_normal((n_3d, table.shape[1])).astype(np.float32) * scale, e[2:]])
        out.append(e)
    return out


def _chat_ids(tokenizer, text: str) -> list[int]:
    if getattr(tokenizer, "chat_template", None):
        ids = tokenizer.apply_chat_template([{"role": "user", "content": text}], add_generation_prompt=True,
                                            tokenize=True)
        if isinstance(ids, dict) or hasattr(ids, "input_ids"):
            ids = ids["input_ids"]
        return list(ids)
    return tokenizer(text)["input_ids"]


def decoder_parity_vs_torch(model: LlamaForCausalLM, sess: ort.InferenceSession, table: np.ndarray, prompts,
                            decode_steps: int = 5, greedy_steps: int = 8) -> dict:
    """Max |Δlogit| of the last position at prefill and at each of `decode_steps` steps (teacher-forced on torch's
    tokens), and greedy agreement."""
    facts = decoder_facts(model)
    td, od = TorchDecoder(model), OrtDecoder(sess, facts)
    worst, same_seq, steps = 0.0, 0, max(decode_steps + 1, greedy_steps)
    for e in prompts:
        t_tok, t_log = greedy(td, table, e, steps)
        _, o_log = greedy(od, table, e, decode_steps + 1, forced=t_tok)
        for a, b in zip(t_log[: decode_steps + 1], o_log):
            worst = worse(worst, float(np.abs(a - b).max()))
        o_tok, _ = greedy(od, table, e, greedy_steps)
        same_seq += int(o_tok == t_tok[:greedy_steps])
    return {"vs": "torch", "max_abs_logit_err": worst, "decode_steps": decode_steps, "prompts": len(prompts),
            "greedy_tokens": greedy_steps, "greedy_sequences_equal": same_seq,
            "greedy_agreement": same_seq / max(1, len(prompts))}


def decoder_parity_vs_fp32(fp32: ort.InferenceSession, quant: ort.InferenceSession, facts: dict, table: np.ndarray,
                           prompts, steps: int = 8) -> dict:
    """Quantized vs fp32 ONNX, teacher-forced on fp32's greedy tokens: relative logit error, token agreement."""
    a, b = OrtDecoder(fp32, facts), OrtDecoder(quant, facts)
    rel, agree, total, worst = [], 0, 0, 0.0
    for e in prompts:
        toks, la = greedy(a, table, e, steps)
        _, lb = greedy(b, table, e, steps, forced=toks)
        for x, y in zip(la, lb):
            rel.append(float(np.abs(x - y).mean() / max(float(x.std()), 1e-12)))
            worst = worse(worst, float(np.abs(x - y).max()))
            agree += int(np.argmax(x) == np.argmax(y))
            total += 1
    return {"vs": "fp32", "max_abs_logit_err": worst, "mean_rel_logit_err": float(np.mean(rel)),
            "greedy_token_agreement": agree / max(1, total), "prompts": len(prompts), "positions": total}
