"""The manifest's facts checked against its own types and against the ONNX files themselves.

`check_manifest_types` refuses a hand-edited manifest whose fields have the wrong type (artifacts as a list, a string
for `eos_token_ids`, a parity row without `min_cosine`), naming the key. `check_build_facts` compares the facts the
runtime relies on (feature width, LLM width, decoder shape, preset/profile/quant) with the signatures and metadata
read from the ONNX files, so editing `feature_dim` or the preset in manifest.json is refused by `dynam3d verify` and
at load instead of failing later inside the memory.
"""

from __future__ import annotations

from pathlib import Path

from runtime.artifacts.onnx_header import OnnxHeaderError, read_signature
from runtime.errors import Dynam3DError


class BuildFactError(Dynam3DError):
    """Raised through `BuildError` by the manifest loader (kept separate to avoid an import cycle)."""


_INT_KEYS = ("feature_dim", "hidden_size")
_STR_KEYS = ("preset", "profile")
_DECODER_INTS = ("num_layers", "num_kv_heads", "head_dim", "hidden_size", "vocab_size", "max_context")
# (artifact, side, tensor name, fact): the last dimension of that tensor must equal the manifest's fact
_WIDTHS = (
    ("memory_clip", "outputs", "patch_features_ln_post", "feature_dim"),
    ("instance_encoder", "inputs", "features", "feature_dim"),
    ("instance_encoder", "outputs", "embedding", "feature_dim"),
    ("zone_encoder", "inputs", "features", "feature_dim"),
    ("zone_encoder", "outputs", "embedding", "feature_dim"),
    ("merge_discriminator", "inputs", "old_features", "feature_dim"),
    ("instance_head", "inputs", "features", "feature_dim"),
    ("zone_head", "inputs", "features", "feature_dim"),
    ("instance_head", "outputs", "tokens", "hidden_size"),
    ("zone_head", "outputs", "tokens", "hidden_size"),
    ("patch_position_head", "outputs", "embeds", "hidden_size"),
    ("vlm_vision", "outputs", "patch_embeds", "hidden_size"),
    ("decoder", "inputs", "inputs_embeds", "hidden_size"),
)


def _is_int(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_tensor_entry(t: object) -> bool:
    """One tensor of an artifact's signature: a string name and dtype, a shape of null or [int | symbol, ...]."""
    if not (isinstance(t, dict) and isinstance(t.get("name"), str) and isinstance(t.get("dtype"), str)):
        return False
    shape = t.get("shape")
    return shape is None or (isinstance(shape, list) and all(_is_int(d) or isinstance(d, str) for d in shape))


def check_manifest_types(mpath: Path, m: dict) -> None:
    """Every field the runtime reads has the right type; `BuildFactError` names the key."""
    def bad(key: str, want: str, got: object) -> BuildFactError:
        return BuildFactError(f"{mpath}: {key} must be {want}, got {type(got).__name__} {got!r:.60}; the manifest "
                              "was edited or damaged: re-export the build")

    for key in _INT_KEYS:
        if not _is_int(m[key]) or m[key] <= 0:
            raise bad(key, "a whole number > 0", m[key])
    for key in _STR_KEYS:
        if not isinstance(m[key], str):
            raise bad(key, "a string", m[key])
    if "quant" in m and not isinstance(m["quant"], str):
        raise bad("quant", "a string", m["quant"])
    dec = m["decoder"]
    if not isinstance(dec, dict):
        raise bad("decoder", "an object", dec)
    for key in _DECODER_INTS:
        if not _is_int(dec.get(key)) or dec[key] <= 0:
            raise bad(f"decoder.{key}", "a whole number > 0", dec.get(key))
    eos = dec.get("eos_token_ids")
    if not isinstance(eos, list) or not eos or not all(_is_int(t) and t >= 0 for t in eos):
        raise bad("decoder.eos_token_ids", "a non-empty list of token ids", eos)
    if not isinstance(dec.get("kv_layout"), str):
        raise bad("decoder.kv_layout", "a string", dec.get("kv_layout"))
    arts = m["artifacts"]
    if not isinstance(arts, dict):
        raise bad("artifacts", "an object of name -> entry", arts)
    for name, entry in arts.items():
        where = f"artifacts.{name}"
        if not isinstance(entry, dict):
            raise bad(where, "an object", entry)
        for key in ("path", "sha256"):
            if key in entry and not isinstance(entry[key], str):
                raise bad(f"{where}.{key}", "a string", entry[key])
        for side in ("inputs", "outputs"):
            tensors = entry.get(side, [])
            if not isinstance(tensors, list) or not all(_is_tensor_entry(t) for t in tensors):
                raise bad(f"{where}.{side}", "a list of {name, dtype, shape} (shape: null or a list of sizes and "
                          "symbols)", tensors)
        size = entry.get("size_bytes", 0)
        if not _is_int(size) or size < 0:
            raise bad(f"{where}.size_bytes", "a whole number >= 0", size)
        for ext in entry.get("external_data", []) if isinstance(entry.get("external_data", []), list) else [None]:
            if not (isinstance(ext, dict) and isinstance(ext.get("path"), str) and isinstance(ext.get("sha256"), str)):
                raise bad(f"{where}.external_data", "a list of {path, sha256}", entry.get("external_data"))
        check_parity_row(mpath, f"{where}.parity", entry.get("parity", {}))


def check_parity_row(mpath: Path, where: str, p: object) -> None:
    """A parity entry has the numbers `dynam3d verify` prints, of the right type."""
    if not isinstance(p, dict):
        raise BuildFactError(f"{mpath}: {where} must be an object, got {p!r:.60}; re-export the build")
    if "fp32_vs_torch" in p:
        check_parity_row(mpath, f"{where}.fp32_vs_torch", p["fp32_vs_torch"])
        for k, v in p.items():
            if k != "fp32_vs_torch":
                need = ("mean_rel_logit_err", "greedy_token_agreement") if isinstance(v, dict) and (
                    "greedy_token_agreement" in v or "mean_rel_logit_err" in v) else ("max_abs_err", "min_cosine")
                _numbers(mpath, f"{where}.{k}", v, need)
        return
    if "max_abs_logit_err" in p:
        _numbers(mpath, where, p, ("max_abs_logit_err", "greedy_sequences_equal", "prompts"))
    elif "max_abs_err" in p or "min_cosine" in p:
        _numbers(mpath, where, p, ("max_abs_err", "min_cosine"))


def _numbers(mpath: Path, where: str, p: object, keys: tuple[str, ...]) -> None:
    if not isinstance(p, dict):
        raise BuildFactError(f"{mpath}: {where} must be an object, got {p!r:.60}; re-export the build")
    for key in keys:
        v = p.get(key)
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise BuildFactError(f"{mpath}: {where} lacks a number {key!r} (got {v!r:.40}); re-export the build")


def check_build_facts(root: Path, m: dict) -> None:
    """The manifest's widths, decoder shape and preset/profile/quant agree with the ONNX files' own signatures."""
    mpath = root / "manifest.json"
    sigs: dict[str, dict] = {}
    for name, entry in m["artifacts"].items():
        path = entry.get("path", "")
        if path.endswith(".onnx") and (root / path).is_file():
            try:
                sigs[name] = read_signature(root / path)
            except OnnxHeaderError:
                continue  # reported per artifact by the signature check
    for name, side, tensor, fact in _WIDTHS:
        t = next((x for x in sigs.get(name, {}).get(side, []) if x["name"] == tensor), None)
        shape = (t or {}).get("shape") or []
        if shape and _is_int(shape[-1]) and shape[-1] != m[fact]:
            raise BuildFactError(f"{mpath}: {fact} is {m[fact]} but {m['artifacts'][name]['path']} {tensor} has "
                                 f"width {shape[-1]}; the manifest was edited: re-export the build or restore it")
    if "decoder" in sigs:
        _check_decoder(mpath, m, sigs["decoder"])
    for name, sig in sigs.items():
        meta = sig.get("metadata", {})
        for key, fact in (("dynam3d.preset", "preset"), ("dynam3d.profile", "profile"), ("dynam3d.quant", "quant")):
            if key in meta and fact in m and meta[key] != m[fact]:
                raise BuildFactError(f"{mpath}: {fact} is {m[fact]!r} but {m['artifacts'][name]['path']} was "
                                     f"exported as {meta[key]!r}; re-export the build or restore its manifest")


def _check_decoder(mpath: Path, m: dict, sig: dict) -> None:
    dec = m["decoder"]
    keys = [t for t in sig["inputs"] if t["name"].startswith("past_key_values.") and t["name"].endswith(".key")]
    logits = next((t for t in sig["outputs"] if t["name"] == "logits"), None)
    found = {"num_layers": len(keys)}
    if keys and len(keys[0].get("shape") or []) == 4:
        found["num_kv_heads"], found["head_dim"] = keys[0]["shape"][1], keys[0]["shape"][3]
    if logits and logits.get("shape"):
        found["vocab_size"] = logits["shape"][-1]
    for key, value in found.items():
        if _is_int(value) and value != dec[key]:
            raise BuildFactError(f"{mpath}: decoder.{key} is {dec[key]} but the decoder file has {value}; the "
                                 "manifest was edited: re-export the build or restore it")
