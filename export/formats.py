"""The export side of the artifact x precision x provider table (runtime/artifacts/formats.json, read here as data
because export may not import runtime): which recipe each artifact group gets for `--quant` and `--providers`, the
refusals, and the `--help` text."""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path

from export.errors import ExportError

TABLE_PATH = Path(__file__).resolve().parents[1] / "runtime" / "artifacts" / "formats.json"


@cache
def table() -> dict:
    """The parsed table (read once)."""
    return json.loads(TABLE_PATH.read_text())


def _refusal(group: str, recipe: str, provider: str) -> str | None:
    t = table()
    key = t["group_refused"].get(group, {}).get(provider) or t["recipes"][recipe]["refused_on"].get(provider)
    return t["reasons"][key] if key else None


def parse_providers(text: str | list[str] | tuple[str, ...]) -> list[str]:
    """`"cuda,cpu"` -> ["cuda", "cpu"], each checked against the table's providers."""
    names = [p.strip() for p in (text.split(",") if isinstance(text, str) else text) if p.strip()]
    known = table()["providers"]
    bad = [p for p in names if p not in known]
    if bad or not names:
        raise ExportError(f"--providers {','.join(names) or '(empty)'}: unknown {bad or 'empty list'}; "
                          f"choose from {known}, comma separated in order of preference (e.g. cuda,cpu)")
    return names


def group_row(group: str, quant: str, providers: list[str]) -> dict:
    """{group, recipe, target, produces, runs_on} of one group: the recipe of the first listed provider that may run
    it; ExportError when none may, with every provider's reason and the fix."""
    t = table()
    g = t["groups"][group]
    cells = {p: t["formats"][group][quant][p] for p in providers}
    ok = [p for p in providers if _refusal(group, cells[p]["recipe"], p) is None]
    if not ok:
        why = "; ".join(f"{p}: {_refusal(group, cells[p]['recipe'], p)}" for p in providers)
        takers = [p for p in t["providers"] if p not in providers
                  and _refusal(group, t["formats"][group][quant][p]["recipe"], p) is None]
        fix = f"add {takers[0]} (--providers {','.join([*providers, takers[0]])})" if takers else "use fp32"
        raise ExportError(f"--quant {quant} --providers {','.join(providers)}: the {g['title']} "
                          f"({', '.join(g['artifacts'])}) is refused ({why}); choose another --quant or {fix}")
    recipe = cells[ok[0]]["recipe"]
    return {"group": group, "recipe": recipe, "target": ok[0], "produces": cells[ok[0]]["produces"],
            "runs_on": [p for p in t["providers"] if _refusal(group, recipe, p) is None]}


def plan(quant: str, providers: list[str]) -> dict[str, dict]:
    """Per artifact: its group's `group_row` (every group must be runnable on one of `providers`)."""
    t = table()
    if quant not in t["precisions"]:
        raise ExportError(f"unknown --quant {quant!r}; choose one of {t['precisions']}")
    providers = parse_providers(providers)
    out: dict[str, dict] = {}
    for group, g in t["groups"].items():
        row = group_row(group, quant, providers)
        out.update({name: dict(row) for name in g["artifacts"]})
    return out


def help_text() -> str:
    """`dynam3d export --help` epilog: the table, one line per group and precision."""
    t = table()
    lines = ["precision x provider (what --quant Q writes for each artifact group; '-' = refused):"]
    for group, g in t["groups"].items():
        lines.append(f"  {g['title']} ({', '.join(g['artifacts'])}):")
        for quant in t["precisions"]:
            cells = []
            for p in t["providers"]:
                c = t["formats"][group][quant][p]
                cells.append(f"{p}={'-' if _refusal(group, c['recipe'], p) else c['recipe']}")
            lines.append(f"    {quant:<5} " + "  ".join(cells))
    lines.append("refusals: " + "; ".join(f"{k}: {v}" for k, v in t["reasons"].items()))
    return "\n".join(lines)
