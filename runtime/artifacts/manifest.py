"""Load a build folder (`build/NAME/manifest.json` + artifacts); refuse it unless every file is what the manifest says.

The export stage writes the manifest; the runtime trusts nothing else. `load_build` checks each artifact's sha256 (and
of its external-data files) and, for ONNX files, the input/output signature read from the file itself, so a swapped,
truncated or hand-edited model is refused with an error naming the file. No torch, no onnx: only the standard library.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from formats.files import sha256_file
from formats.manifest import MANIFEST_FORMAT_VERSION as FORMAT_VERSION
from formats.manifest import OLD_MANIFEST_FORMATS as _OLD_FORMATS
from formats.weights import default_compat_for, weights_source_of
from runtime.artifacts.build_facts import BuildFactError, check_build_facts, check_manifest_types
from runtime.artifacts.npy import NpyArtifactError, check_npy
from runtime.artifacts.onnx_header import OnnxHeaderError, read_signature
from runtime.errors import Dynam3DError

MANIFEST_NAME = "manifest.json"
DECODER_KEYS = ("num_layers", "num_kv_heads", "head_dim", "hidden_size", "vocab_size", "max_context", "eos_token_ids",
                "kv_layout")


class BuildError(Dynam3DError):
    """A build folder is missing, incomplete, or its files do not match its manifest."""


def _sig_mismatch(expected: list[dict], actual: list[dict]) -> str | None:
    """Describe the first difference between two signatures, or None if they agree."""
    exp = [(e["name"], e["dtype"], list(e["shape"]) if e.get("shape") is not None else None) for e in expected]
    act = [(a["name"], a["dtype"], list(a["shape"]) if a.get("shape") is not None else None) for a in actual]
    if [e[0] for e in exp] != [a[0] for a in act]:
        return f"names {[e[0] for e in exp]} in the manifest, {[a[0] for a in act]} in the file"
    for e, a in zip(exp, act):
        if e != a:
            return f"{e[0]}: manifest says {e[1]} {e[2]}, file has {a[1]} {a[2]}"
    return None


@dataclass
class Build:
    """A verified build: paths and metadata of its artifacts plus the LLM decoder's shape facts."""

    root: Path
    manifest: dict
    artifacts: dict[str, dict] = field(default_factory=dict)

    @property
    def preset(self) -> str:
        return self.manifest["preset"]

    @property
    def weights_source(self) -> str:
        """Where the memory/VLM weights came from; inferred from `export_args` in manifests older than the key."""
        if "weights_source" in self.manifest:
            return str(self.manifest["weights_source"])
        return weights_source_of(self.manifest.get("export_args") or {})

    @property
    def compat(self) -> str:
        """The build's default compat profile: the one the manifest records, which the export derives from the
        weights unless `--compat` was given. Manifests without `weights_source` recorded `reference` whatever the
        weights were (the old export default), so for them the profile follows the weights."""
        if "weights_source" in self.manifest:
            return self.manifest["profile"]
        return default_compat_for(self.weights_source)

    @property
    def feature_dim(self) -> int:
        return int(self.manifest["feature_dim"])

    @property
    def hidden_size(self) -> int:
        return int(self.manifest["hidden_size"])

    @property
    def quant(self) -> str:
        return self.manifest.get("quant", "fp32")

    @property
    def decoder(self) -> dict:
        return self.manifest["decoder"]

    def has(self, name: str) -> bool:
        """True when the build holds an artifact of that name (fastsam is optional)."""
        return name in self.artifacts

    def artifact(self, name: str) -> dict:
        """The manifest entry of one artifact (path, sha256, inputs, outputs, metadata, parity)."""
        try:
            return self.artifacts[name]
        except KeyError:
            raise BuildError(
                f"build {self.root} has no artifact {name!r} (it has {sorted(self.artifacts)}); "
                f"re-export it with `dynam3d export`"
            ) from None

    def path(self, name: str) -> Path:
        """Absolute path of an artifact's main file."""
        return self.root / self.artifact(name)["path"]


def _check_artifact(root: Path, name: str, entry: dict) -> None:
    for key in ("path", "sha256"):
        if key not in entry:
            raise BuildError(f"{root / MANIFEST_NAME}: artifact {name!r} has no {key!r}; the manifest is damaged")
    files = [(entry["path"], entry["sha256"])] + [(d["path"], d["sha256"]) for d in entry.get("external_data", [])]
    for rel, digest in files:
        p = root / rel
        if not p.is_file():
            raise BuildError(f"{p}: listed in the manifest for {name!r} but missing; re-export the build")
        got = sha256_file(p)
        if got != digest:
            raise BuildError(
                f"{p}: sha256 {got[:16]}... does not match the manifest ({digest[:16]}...); the file was changed "
                f"after export: re-export the build or restore the file"
            )
    if entry["path"].endswith(".npy"):
        try:
            check_npy(root / entry["path"])
        except NpyArtifactError as exc:
            raise BuildError(str(exc)) from None
    if entry["path"].endswith(".onnx"):
        try:
            sig = read_signature(root / entry["path"])
        except OnnxHeaderError as exc:
            raise BuildError(f"{root / entry['path']}: not a readable ONNX model ({exc})") from exc
        for side in ("inputs", "outputs"):
            why = _sig_mismatch(entry.get(side, []), sig[side])
            if why:
                raise BuildError(f"{root / entry['path']}: {side} do not match the manifest: {why}")


def _reexport_command(manifest: object, root: Path) -> str:
    """The `dynam3d export` line that rebuilds `root` with the preset and quantization its manifest names."""
    m = manifest if isinstance(manifest, dict) else {}
    preset, quant = m.get("preset"), m.get("quant", "fp32")
    preset = preset if isinstance(preset, str) and preset.isidentifier() else "PRESET"
    quant = quant if isinstance(quant, str) and quant.isidentifier() else "fp32"
    return f"dynam3d export --preset {preset} --quant {quant} --out {root} --force"


def _check_last_position_logits(root: Path, entry: dict, manifest: dict) -> None:
    """The decoder's `logits` must be [1,1,V] (format 2); the file's own signature is checked against this entry."""
    logits = next((o for o in entry.get("outputs", []) if isinstance(o, dict) and o.get("name") == "logits"), None)
    shape = list(logits.get("shape") or []) if logits else None
    if shape is None or len(shape) != 3 or shape[:2] != [1, 1]:
        raise BuildError(f"{root / str(entry.get('path', 'decoder.onnx'))}: decoder logits {shape}, this runtime needs "
                         f"[1, 1, V] (the last position only); re-export: `{_reexport_command(manifest, root)}`")


def load_build(root: Path, verify: bool = True) -> Build:
    """Read `root/manifest.json`; with `verify`, check every artifact's hashes and ONNX signatures (else BuildError)."""
    root = Path(root)
    mpath = root / MANIFEST_NAME
    if not root.is_dir():
        raise BuildError(f"build folder {root} does not exist; create it with `dynam3d export --out {root}`")
    if not mpath.is_file():
        raise BuildError(f"{root} has no {MANIFEST_NAME}: not a build, or an export that did not finish; re-export it")
    try:
        manifest = json.loads(mpath.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise BuildError(f"{mpath}: not valid JSON ({exc}); re-export the build") from exc
    if not isinstance(manifest, dict):
        raise BuildError(f"{mpath}: must be a JSON object; re-export the build")
    version = manifest.get("format_version")
    if version != FORMAT_VERSION:
        old = isinstance(version, int) and version in _OLD_FORMATS
        why = f" ({_OLD_FORMATS[version]})" if old else ""
        now = " (the decoder returns the last position's logits only)" if old else ""
        raise BuildError(
            f"{mpath}: format_version {version!r}{why}, this runtime reads {FORMAT_VERSION}{now}; re-export the "
            f"build with this version: `{_reexport_command(manifest, root)}`"
        )
    for key in ("preset", "profile", "feature_dim", "hidden_size", "decoder", "artifacts"):
        if key not in manifest:
            raise BuildError(f"{mpath}: missing {key!r}; the manifest is incomplete, re-export the build")
    missing = [k for k in DECODER_KEYS if k not in manifest["decoder"]] if isinstance(manifest["decoder"], dict) \
        else []
    if missing:
        raise BuildError(f"{mpath}: decoder section lacks {missing}; re-export the build")
    try:
        check_manifest_types(mpath, manifest)
    except BuildFactError as exc:
        raise BuildError(str(exc)) from None
    artifacts = manifest["artifacts"]
    if isinstance(artifacts.get("decoder"), dict):
        _check_last_position_logits(root, artifacts["decoder"], manifest)
    if verify:
        for name, entry in artifacts.items():
            _check_artifact(root, name, entry)
        check_facts(root, manifest)
    return Build(root=root.resolve(), manifest=manifest, artifacts=dict(artifacts))


def check_facts(root: Path, manifest: dict) -> None:
    """Build facts (widths, decoder shape, preset/profile/quant) against the ONNX files; BuildError naming the key."""
    try:
        check_build_facts(root, manifest)
    except BuildFactError as exc:
        raise BuildError(str(exc)) from None


def verify_build(root: Path) -> list[tuple[str, str]]:
    """Check every artifact and return (name, "ok" | reason) per artifact instead of stopping at the first fault."""
    root = Path(root)
    build = load_build(root, verify=False)
    results = []
    for name, entry in build.artifacts.items():
        try:
            _check_artifact(root, name, entry)
            results.append((name, "ok"))
        except BuildError as exc:
            results.append((name, str(exc)))
    try:
        check_facts(root, build.manifest)
        results.append(("build facts", "ok"))
    except BuildError as exc:
        results.append(("build facts", str(exc)))
    return results
