"""CLIP loads from an OpenAI-layout archive and from a Hugging Face folder; VLN checkpoints fill the heads by name."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("torch", reason="needs the [export] extra")
import torch
from transformers import CLIPVisionConfig, CLIPVisionModelWithProjection

from models.clip_visual import ClipVisual, ClipVisualConfig
from models.errors import ModelError
from models.loaders import load_clip_visual, load_vln_checkpoint
from models.vlm import TokenHeads, VlmVision, vision_config

CFG = ClipVisualConfig(width=64, layers=2, heads=2, output_dim=32)


def test_hf_clip_folder_gives_the_same_patch_features_as_transformers(tmp_path: Path) -> None:
    torch.manual_seed(0)
    hf = CLIPVisionModelWithProjection(CLIPVisionConfig(
        hidden_size=64, intermediate_size=256, num_hidden_layers=2, num_attention_heads=2, image_size=336,
        patch_size=14, projection_dim=32, hidden_act="quick_gelu")).eval()
    hf.save_pretrained(tmp_path / "clip-hf")
    ours = ClipVisual(CFG).eval()
    report = load_clip_visual(ours, tmp_path / "clip-hf")
    assert report.missing == []
    x = torch.randn(2, 3, 336, 336)
    with torch.no_grad():
        out = hf.vision_model(pixel_values=x)
        ref_ln = hf.visual_projection(hf.vision_model.post_layernorm(out.last_hidden_state[:, 1:]))
        ref_no_ln = hf.visual_projection(out.last_hidden_state[:, 1:])
        got_ln, got_no_ln = ours(x)
    assert got_ln.shape == (2, 576, 32)
    torch.testing.assert_close(got_ln, ref_ln, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(got_no_ln, ref_no_ln, atol=1e-4, rtol=1e-4)
    assert not torch.allclose(got_ln, got_no_ln)  # the two outputs really differ (ln_post)


def test_openai_archive_layout_loads_and_refuses_wrong_width(tmp_path: Path) -> None:
    src = ClipVisual(CFG)
    archive = {f"visual.{k}": v.clone() for k, v in src.state_dict().items()}
    archive["transformer.resblocks.0.attn.in_proj_weight"] = torch.zeros(1)  # the text tower, not ours
    archive["logit_scale"] = torch.tensor(4.6)
    torch.save(archive, tmp_path / "ViT-tiny.pt")
    dst = ClipVisual(CFG)
    load_clip_visual(dst, tmp_path / "ViT-tiny.pt")
    for k, v in src.state_dict().items():
        assert torch.equal(dst.state_dict()[k], v), k
    with pytest.raises(ModelError, match="wrong shape"):
        load_clip_visual(ClipVisual(ClipVisualConfig(width=128, layers=2, heads=2, output_dim=32)),
                         tmp_path / "ViT-tiny.pt")


def test_vln_checkpoint_fills_heads_and_vision_by_reference_names(tmp_path: Path) -> None:
    d, h = 64, 96
    g = torch.Generator().manual_seed(1)
    sd = {}
    for mlp, shapes in (("patch_position_embedding", ((h, 6), (h,), (h, h))),
                        ("instance_position_embedding", ((d, 3), (d,), (d, d))),
                        ("zone_position_embedding", ((d, 3), (d,), (d, d))),
                        ("instance_projector", ((h, 2 * d), (h,), (h, h))),
                        ("zone_projector", ((h, 2 * d), (h,), (h, h)))):
        for idx, shape in zip((0, 1, 3), shapes):
            sd[f"net.module.{mlp}.{idx}.weight"] = torch.randn(shape, generator=g)
            sd[f"net.module.{mlp}.{idx}.bias"] = torch.randn(shape[0], generator=g)
    vision = VlmVision(vision_config(32, 1, 2), h)
    for k, v in vision.state_dict().items():  # as transformers 4.46 names them: vision_tower.vision_model.*
        k = k if k.startswith(("vision_tower.vision_model.", "multi_modal_projector")) else k.replace(
            "vision_tower.", "vision_tower.vision_model.", 1)
        sd[f"net.module.llava.{k}"] = torch.randn(v.shape, generator=g)
    sd["net.module.depth_encoder.visual_encoder.weight"] = torch.zeros(2)
    torch.save({"state_dict": sd, "iteration": 3}, tmp_path / "ckpt.iter3.pth")
    heads = TokenHeads(d, h)
    reports = load_vln_checkpoint(heads, vision, None, tmp_path / "ckpt.iter3.pth")
    assert all(r.missing == [] for r in reports)
    assert torch.equal(heads.instance_projector[0].weight, sd["net.module.instance_projector.0.weight"])
    assert torch.equal(vision.multi_modal_projector.linear_1.weight,
                       sd["net.module.llava.multi_modal_projector.linear_1.weight"])


def test_llava_folder_gives_the_same_llm_logits_and_image_features(tmp_path: Path) -> None:
    from transformers import LlamaConfig, LlavaConfig, LlavaForConditionalGeneration

    from models.llava import is_llava_folder, load_llava_folder

    torch.manual_seed(0)
    cfg = LlavaConfig(
        text_config=LlamaConfig(hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=2,
                                vocab_size=120).to_dict(),
        vision_config=CLIPVisionConfig(hidden_size=32, intermediate_size=64, num_hidden_layers=3,
                                       num_attention_heads=2, image_size=336, patch_size=14,
                                       hidden_act="quick_gelu").to_dict())
    hf = LlavaForConditionalGeneration(cfg).eval()
    hf.save_pretrained(tmp_path / "llava")
    assert is_llava_folder(tmp_path / "llava") and not is_llava_folder(tmp_path)
    llm, vision, reports = load_llava_folder(tmp_path / "llava")
    assert all(r.missing == [] for r in reports)
    ids = torch.tensor([[1, 5, 9, 77]])
    x = torch.randn(1, 3, 336, 336)
    with torch.no_grad():
        ref_logits = hf.model.language_model(input_ids=ids).last_hidden_state
        got_logits = llm.model(input_ids=ids).last_hidden_state
        ref_img = hf.model.get_image_features(pixel_values=x)
        ref_img = getattr(ref_img, "pooler_output", ref_img)  # transformers 5: an output object holding a list
        ref_img = torch.stack(list(ref_img)) if isinstance(ref_img, (list, tuple)) else ref_img
        got_img = vision(x)
    torch.testing.assert_close(got_logits, ref_logits, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(got_img.reshape(ref_img.shape), ref_img, atol=1e-5, rtol=1e-5)
    assert got_img.shape == (1, 576, 32)
