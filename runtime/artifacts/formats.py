"""The one table of artifact x precision x provider (`formats.json` beside this file), in the style of ultralytics'
`export_formats()`: for each artifact group and `--quant`, what the export writes when the group is to run on each
provider (cpu, cuda, tensorrt), and which combinations are refused and why.

The same JSON drives `dynam3d export` (its `--help`, the check of `--quant` / `--providers`, the manifest's `formats`;
export reads the file itself because export may not import runtime), the runtime's choice of providers per artifact
(`allowed_providers`) and the README table (`markdown_table`, checked by a test).
"""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path

from runtime.errors import ConfigError

TABLE_PATH = Path(__file__).with_name("formats.json")


@cache
def table() -> dict:
    """The parsed table (read once)."""
    return json.loads(TABLE_PATH.read_text())


def group_of(artifact: str) -> str | None:
    """The table group an artifact belongs to (None for files outside the table: tokenizer, fastsam)."""
    for name, g in table()["groups"].items():
        if artifact in g["artifacts"]:
            return name
    return None


def refusal(group: str, recipe: str, provider: str) -> str | None:
    """Why an artifact of `group` written with `recipe` must not run on `provider`, or None when it may."""
    t = table()
    key = t["group_refused"].get(group, {}).get(provider) or t["recipes"][recipe]["refused_on"].get(provider)
    return t["reasons"][key] if key else None


def cell(group: str, quant: str, provider: str) -> dict:
    """{recipe, produces, refused}: what `--quant quant` writes for `group` aimed at `provider`."""
    t = table()
    if quant not in t["precisions"]:
        raise ConfigError(f"unknown precision {quant!r}; choose one of {t['precisions']}")
    if provider not in t["providers"]:
        raise ConfigError(f"unknown execution provider {provider!r}; choose from {t['providers']}")
    c = dict(t["formats"][group][quant][provider])
    c["refused"] = refusal(group, c["recipe"], provider)
    return c


def build_format(build: object, artifact: str) -> dict | None:
    """The manifest's `formats` entry of `artifact` ({group, recipe, runs_on, ...}); a build written before the table
    existed was made for the CPU, so its entry is the table's cpu cell for its `quant`. None outside the table."""
    manifest = getattr(build, "manifest", None) or {}
    entry = (manifest.get("formats") or {}).get(artifact)
    if entry is not None:
        return entry
    group = group_of(artifact)
    if group is None or not manifest:
        return None
    c = cell(group, manifest.get("quant", "fp32"), "cpu")
    runs_on = [p for p in table()["providers"] if refusal(group, c["recipe"], p) is None]
    return {"group": group, "recipe": c["recipe"], "runs_on": runs_on}


def allowed_providers(build: object, artifact: str, requested: list[str]) -> list[str]:
    """The requested providers (in order) this artifact may run on; ConfigError naming the fix when none is left."""
    fmt = build_format(build, artifact)
    if fmt is None:
        return list(requested)
    allowed = [p for p in requested if p in fmt["runs_on"]]
    if not allowed:
        why = "; ".join(f"{p}: {refusal(fmt['group'], fmt['recipe'], p) or 'not built for it'}" for p in requested)
        raise ConfigError(f"artifact {artifact!r} ({fmt['recipe']}) cannot run on --providers {','.join(requested)} "
                          f"({why}); add one of {fmt['runs_on']} to --providers, or re-export for the GPU "
                          f"(`dynam3d export --quant fp16 --providers cuda`)")
    return allowed


def markdown_table() -> str:
    """The README table: one row per group and precision, one column per provider (refused cells say why)."""
    t = table()
    head = "| artifacts | --quant | " + " | ".join(t["providers"]) + " |"
    rows = [head, "|" + "---|" * (2 + len(t["providers"]))]
    for group, g in t["groups"].items():
        for quant in t["precisions"]:
            cells = []
            for p in t["providers"]:
                c = cell(group, quant, p)
                key = t["group_refused"].get(group, {}).get(p) or t["recipes"][c["recipe"]]["refused_on"].get(p)
                cells.append(f"refused ({key})" if key else c["produces"])
            rows.append(f"| {g['title']} | {quant} | " + " | ".join(cells) + " |")
    rows.append("")
    rows += [f"- `{key}`: {why}" for key, why in t["reasons"].items()]
    return "\n".join(rows)


if __name__ == "__main__":  # `python -m runtime.artifacts.formats` prints the README table
    print(markdown_table())
