"""The build manifest's format version: written by `export.pipeline`, checked by `runtime.artifacts.manifest`."""

from __future__ import annotations

# 2: the decoder's `logits` are [1,1,V], the last input position only; 1 returned every position [1,S,V]
MANIFEST_FORMAT_VERSION = 2
# older versions a runtime recognises, with what changed, so its error can say why a re-export is needed
OLD_MANIFEST_FORMATS = {1: "its decoder returns logits for every prompt position"}
