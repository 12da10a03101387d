"""The ONNX decoder (one graph, concat KV, last-position logits) matches PyTorch: prefill + 5 decode steps (tiny),
greedy tokens (SmolLM2)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest

pytest.importorskip("torch", reason="needs the [export] extra")
import torch
from tokenizers import Tokenizer

from export.decoder import export_decoder
from models.llm import load_llm_gguf, random_llama, smollm2_gguf_path
from runtime.artifacts.manifest import load_build


def _ort_step(sess, embeds: np.ndarray, past: list[np.ndarray], layers: int) -> tuple[np.ndarray, list[np.ndarray]]:
    p, s = past[0].shape[2], embeds.shape[1]
    feed = {"inputs_embeds": embeds.astype(np.float32), "attention_mask": np.ones((1, p + s), np.int64),
            "position_ids": np.arange(p, p + s, dtype=np.int64)[None]}
    for i in range(layers):
        feed[f"past_key_values.{i}.key"], feed[f"past_key_values.{i}.value"] = past[2 * i], past[2 * i + 1]
    out = sess.run(None, feed)
    return out[0], out[1:]


def test_tiny_prefill_and_five_decode_steps_match_torch(tmp_path: Path) -> None:
    model = random_llama(hidden=64, layers=2, heads=4, kv_heads=2, intermediate=128, vocab=300, seed=3)
    path = export_decoder(model, tmp_path / "decoder.onnx", external_data=False)
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    table = model.get_input_embeddings().weight.detach().numpy()
    rng = np.random.default_rng(0)
    seq = table[rng.integers(0, 300, size=11)]  # a prompt of 11 tokens
    past = [np.zeros((1, 2, 0, 16), np.float32) for _ in range(4)]
    logits, past = _ort_step(sess, seq[None], past, 2)
    assert logits.shape == (1, 1, 300) and past[0].shape == (1, 2, 11, 16)  # the last position's logits only
    for step in range(6):
        # reference: the whole sequence recomputed by torch without any cache (all positions, HF's own lm_head)
        with torch.no_grad():
            ref_out = model(inputs_embeds=torch.from_numpy(seq[None].astype(np.float32)), use_cache=True)
        ref = ref_out.logits.numpy()
        np.testing.assert_allclose(logits[0, 0], ref[0, -1], atol=1e-4, rtol=1e-4)
        if step == 0:
            # the whole prefill, not only its last row, is checked through the cache it leaves behind: every
            # position's keys and values against torch's (a graph that sliced too early would get these wrong)
            for i, layer in enumerate(ref_out.cache.layers):
                np.testing.assert_allclose(past[2 * i], layer.keys.numpy(), atol=1e-4, rtol=1e-4)
                np.testing.assert_allclose(past[2 * i + 1], layer.values.numpy(), atol=1e-4, rtol=1e-4)
            # and a 3-token fast-forward call returns the logits of its last token
            ff, _ = _ort_step(sess, table[[5, 7, 9]][None], past, 2)
            with torch.no_grad():
                ff_ref = model(inputs_embeds=torch.from_numpy(np.concatenate([seq, table[[5, 7, 9]]])[None])).logits
            assert ff.shape == (1, 1, 300)
            np.testing.assert_allclose(ff[0, 0], ff_ref[0, -1].numpy(), atol=1e-4, rtol=1e-4)
        if step == 5:
            break
        nxt = int(np.argmax(logits[0, 0]))
        seq = np.concatenate([seq, table[nxt][None]])
        logits, past = _ort_step(sess, table[nxt][None, None], past, 2)
        assert logits.shape == (1, 1, 300) and past[0].shape[2] == seq.shape[0]


PROMPTS = ["Where is the kitchen?", "Say hello.", "What is two plus two?", "Name a colour.", "Turn left or right?",
           "Describe a chair.", "What is a robot?", "Count to three.", "Is the door open?", "Which way to the exit?"]


def test_demo_greedy_tokens_match_smollm2_for_five_prompts(demo_build: Path) -> None:
    b = load_build(demo_build)
    assert b.preset == "demo" and b.hidden_size == 576
    d = b.decoder
    tok = Tokenizer.from_file(str(b.path("tokenizer")))
    table = np.load(b.path("embed_tokens")).astype(np.float32)
    sess = ort.InferenceSession(str(b.path("decoder")), providers=["CPUExecutionProvider"])
    model = load_llm_gguf(smollm2_gguf_path())
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # eager torch with 2 threads crawls when the 2 cores are shared; results are identical
    try:
        mismatches = _greedy_mismatches(tok, table, sess, model, d)
    finally:
        torch.set_num_threads(threads)
    assert mismatches == []
    par = b.artifact("decoder")["parity"]
    assert par["greedy_sequences_equal"] == par["prompts"] == 10


def _greedy_mismatches(tok, table, sess, model, d) -> list:
    mismatches = []
    for text in PROMPTS[::2]:  # an independent check of five of the export's own ten
        ids = tok.encode(f"<|im_start|>user\n{text}<|im_end|>\n<|im_start|>assistant\n").ids
        past = [np.zeros((1, d["num_kv_heads"], 0, d["head_dim"]), np.float32) for _ in range(2 * d["num_layers"])]
        logits, past = _ort_step(sess, table[ids][None], past, d["num_layers"])
        got = []
        for _ in range(8):
            assert logits.shape == (1, 1, d["vocab_size"])
            got.append(int(np.argmax(logits[0, 0])))
            logits, past = _ort_step(sess, table[got[-1]][None, None], past, d["num_layers"])
        with torch.no_grad():
            ref = model.generate(torch.tensor([ids]), attention_mask=torch.ones(1, len(ids), dtype=torch.long),
                                 max_new_tokens=8, do_sample=False, eos_token_id=None)[0, len(ids):].tolist()
        if got != ref:
            mismatches.append((text, got, ref))
    return mismatches


def test_gguf_that_is_not_llama_is_refused(tmp_path: Path) -> None:
    import gguf

    from models.errors import ModelError

    path = tmp_path / "gpt2.gguf"
    w = gguf.GGUFWriter(str(path), "gpt2")
    w.add_block_count(1)
    w.add_tensor("token_embd.weight", np.zeros((4, 4), np.float32))
    w.write_header_to_file()
    w.write_kv_data_to_file()
    w.write_tensors_to_file()
    w.close()
    with pytest.raises(ModelError, match="architecture is 'gpt2'"):
        load_llm_gguf(path)
    (tmp_path / "junk.gguf").write_bytes(b"not a gguf at all")
    with pytest.raises(ModelError, match="not a readable GGUF"):
        load_llm_gguf(tmp_path / "junk.gguf")
