"""`export_build`: PyTorch models -> a complete, verified build folder (ONNX files, tokenizer, manifest.json).

Everything is written into a hidden temporary folder next to `out` and renamed at the very end, so an export that fails
halfway never leaves a folder that looks like a build. Each fp32 graph is checked against PyTorch at several dynamic
sizes; quantized graphs are checked against their fp32 graph; all figures go into the manifest.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from export.errors import ExportError
from export.formats import parse_providers, plan, table
from export.presets import Preset, get_preset
from export.specs import artifact_specs as _artifact_specs
from export.stages import add_fastsam_stage, export_decoder_stage, export_graph, write_embed_table, write_tokenizer
from export.torch_models import Models as _Models
from export.writer import ArtifactWriter, Progress, git_revision
from formats import MANIFEST_FORMAT_VERSION as FORMAT_VERSION
from formats import project_version
from formats.weights import default_compat_for, weights_source_of
from models.errors import ModelError

log = logging.getLogger(__name__)

QUANTS = tuple(table()["precisions"])
__all__ = ["export_build", "QUANTS", "FORMAT_VERSION", "_Models", "_artifact_specs"]


def export_build(preset: str, out: Path, quant: str = "fp32", force: bool = False, profile: str | None = None,
                 random_init: bool = False, llm_layers: int | None = None, progress: Progress | None = None,
                 providers: str | list[str] = "cpu", **sources) -> Path:
    """Export every artifact of `preset` into `out` (refused if it exists unless `force`) and return `out`.

    `quant` and `providers` (the execution providers the build is for, in order of preference) choose each
    artifact's recipe from the artifact x precision x provider table (export/formats.py); a refused combination
    fails here, before anything is written.

    `sources`: dynam3d_ckpt, clip, vln_ckpt, llm (a .gguf or HF folder), fastsam_onnx; each a path or None.
    `profile` None: `reference` for a VLN checkpoint, else `paper` (`formats.weights.default_compat_for`).
    """
    t_start = time.time()
    pr = get_preset(preset)
    profile = profile or default_compat_for(weights_source_of(sources))  # the profile follows the weights
    if quant not in QUANTS:
        raise ExportError(f"unknown --quant {quant!r}; choose one of {list(QUANTS)}")
    providers = parse_providers(providers)
    formats = plan(quant, providers)
    if profile not in ("reference", "paper"):
        raise ExportError(f"unknown compat profile {profile!r}; choose reference or paper")
    unknown = set(sources) - {"dynam3d_ckpt", "clip", "vln_ckpt", "llm", "fastsam_onnx"}
    if unknown:
        raise ExportError(f"unknown export sources {sorted(unknown)}")
    sources = {k: (Path(v) if v else None) for k, v in sources.items()}
    for k, v in sources.items():
        if v is not None and not v.exists():
            raise ExportError(f"--{k.replace('_', '-')} {v} does not exist; check the path, or leave the flag out "
                              f"(--random-init for random weights)")
    if sources.get("llm"):
        from models.llm import check_llm_source

        try:
            check_llm_source(sources["llm"])  # before the tokenizer loader reads it (it fails on junk unclearly)
        except ModelError as exc:
            raise ExportError(str(exc)) from None
    if sources.get("fastsam_onnx"):
        from export.fastsam import check_fastsam

        check_fastsam(sources["fastsam_onnx"])  # fail before the long part of the export
    out = Path(out)
    if out.exists() and not force:
        raise ExportError(f"{out} already exists; pass --force to replace it, or choose another --out")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.partial-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        manifest = _export_into(tmp, pr, quant, providers, formats, profile, random_init, llm_layers,
                                progress or (lambda n, i: None), sources)
        manifest["export_seconds"] = round(time.time() - t_start, 1)
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=2))
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except ModelError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise ExportError(str(exc)) from exc
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    log.info("build %s written in %.1f s", out, time.time() - t_start)
    return out


def _export_into(root: Path, pr: Preset, quant: str, providers: list[str], formats: dict[str, dict], profile: str,
                 random_init: bool, llm_layers: int | None, progress: Progress, sources: dict) -> dict:
    """Run every stage into `root` and return the manifest (written by the caller)."""
    rng = np.random.default_rng(0)
    m = _Models(pr, sources, random_init, llm_layers)
    args = {"preset": pr.name, "quant": quant, "providers": ",".join(providers), "profile": profile,
            "random_init": random_init,
            "llm_layers": llm_layers, **{k: str(v) if v else None for k, v in sources.items()}}
    base_meta = {"dynam3d.preset": pr.name, "dynam3d.profile": profile, "dynam3d.quant": quant,
                 "dynam3d.export_args": json.dumps(args, sort_keys=True), "dynam3d.version": project_version(),
                 "dynam3d.git_revision": git_revision()}
    w = ArtifactWriter(m, base_meta, progress)
    for spec in _artifact_specs(m, pr, rng):
        export_graph(w, root, spec, formats[spec["name"]]["recipe"], big=pr.name == "paper")
    table = write_embed_table(w, root, formats["embed_tokens"]["recipe"])
    write_tokenizer(w, root)
    facts, eos = export_decoder_stage(w, root, pr, quant, formats["decoder"]["recipe"], table)
    if sources.get("fastsam_onnx"):
        add_fastsam_stage(w, root, sources["fastsam_onnx"])
    return _manifest(pr, profile, quant, m, facts, eos, args, w.artifacts, providers, formats, sources)


def _manifest(pr: Preset, profile: str, quant: str, m: _Models, facts: dict, eos: list[int], args: dict,
              artifacts: dict[str, dict], providers: list[str], formats: dict[str, dict], sources: dict) -> dict:
    """The build's manifest.json (the one place its keys are written; `export_seconds` is added at the end)."""
    return {
        "format_version": FORMAT_VERSION, "preset": pr.name, "profile": profile, "quant": quant,
        "feature_dim": pr.feature_dim, "hidden_size": facts["hidden_size"],
        "decoder": {**facts, "eos_token_ids": sorted(set(int(i) for i in eos)), "kv_layout": "concat"},
        "preset_config": json.loads(json.dumps(asdict(pr), default=str)),
        "sources": m.source, "sources_sha256": m.source_sha,
        "weights_source": weights_source_of(sources),  # runtime Build.weights_source / .compat
        "load_reports": [{"source": r.source, "loaded": len(r.loaded), "missing": r.missing,
                          "unexpected": r.unexpected} for r in m.reports],
        "version": project_version(), "git_revision": git_revision(), "export_args": args,
        "artifacts": artifacts,
        # the table's row for each artifact: recipe, the provider it was made for, the providers it may run on
        "providers": providers, "formats": formats,
    }
