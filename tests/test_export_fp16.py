"""fp16 builds and the GPU int4 decoder (fp16 graph + MatMulNBits), exported from scratch and run on the CPU provider
with parity figures in the manifest (issue 20). ORT's CPU provider runs these graphs (it inserts casts around the
fp16 nodes it has no fp16 kernel for), so the checks here are of correctness, not speed."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from runtime.artifacts.manifest import load_build
from runtime.artifacts.sessions import SessionFactory
from runtime.policy.actions import is_grammatical
from runtime.policy.policy import Policy, PolicyConfig
from tests.test_policy_tiny import random_input


@pytest.fixture(scope="module")
def fp16_build(tiny_fp16_build: Path) -> Path:
    return tiny_fp16_build


def test_fp16_build_records_recipes_and_parity(fp16_build: Path) -> None:
    b = load_build(fp16_build)
    recipes = {k: v["recipe"] for k, v in b.manifest["formats"].items()}
    assert recipes["decoder"] == recipes["memory_clip"] == recipes["vlm_vision"] == recipes["embed_tokens"] == "fp16"
    assert recipes["instance_encoder"] == "fp32", "the small networks stay fp32"
    assert b.manifest["providers"] == ["cpu"]
    types = {i["name"]: i["dtype"] for i in b.artifact("decoder")["inputs"]}
    assert "16" in types["inputs_embeds"] and "16" in types["past_key_values.0.key"]
    clip = b.artifact("memory_clip")
    assert "32" in clip["inputs"][0]["dtype"], "the towers keep fp32 inputs and outputs"
    assert clip["parity"]["fp16_vs_fp32"]["min_cosine"] > 0.999
    dec = b.artifact("decoder")["parity"]["fp16_vs_fp32"]
    assert dec["recipe"] == "fp16" and dec["mean_rel_logit_err"] < 0.01 and dec["greedy_token_agreement"] > 0.9
    assert np.load(b.path("embed_tokens"), mmap_mode="r").dtype == np.float16


def test_fp16_build_runs_the_policy_on_cpu(fp16_build: Path) -> None:
    b = load_build(fp16_build)
    sessions = SessionFactory(b)
    policy = Policy(b, sessions, PolicyConfig())
    assert policy.decoder.embed_dtype == np.float16 and policy.decoder.kv_dtype == np.float16
    step = policy.step(random_input(np.random.default_rng(0), b.feature_dim, 5, 1))
    assert is_grammatical(step.text)
    assert sessions.options("memory_clip").graph_optimization_level.name == "ORT_ENABLE_EXTENDED"
    assert sessions.options("instance_encoder").graph_optimization_level.name == "ORT_ENABLE_ALL"


def test_gpu_int4_decoder_is_fp16_matmulnbits_and_runs_on_cpu(tmp_path: Path) -> None:
    import onnx

    from export.pipeline import export_build

    out = export_build("tiny", tmp_path / "int4-cuda", quant="int4", providers="cuda")
    b = load_build(out)
    fmt = b.manifest["formats"]
    assert (fmt["decoder"]["recipe"], fmt["decoder"]["target"]) == ("fp16+nbits4", "cuda")
    assert fmt["memory_clip"]["recipe"] == "fp16" and "cpu" in fmt["decoder"]["runs_on"]
    ops = {n.op_type for n in onnx.load(str(b.path("decoder")), load_external_data=False).graph.node}
    assert "MatMulNBits" in ops
    par = b.artifact("decoder")["parity"]["int4_vs_fp32"]
    assert par["recipe"] == "fp16+nbits4" and 0 < par["mean_rel_logit_err"] < 1
    policy = Policy(b, SessionFactory(b, providers=("cuda", "cpu")), PolicyConfig())  # no GPU here: cpu is listed
    assert is_grammatical(policy.step(random_input(np.random.default_rng(1), b.feature_dim, 3, 1)).text)
