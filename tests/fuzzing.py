"""A seeded generator of damaged inputs for the fuzz suite (tests/test_fuzz_*.py): truncations, byte flips, token
swaps to non-finite or junk values, and type changes inside JSON/TOML trees.

`DYNAM3D_FUZZ_CASES` sets the cases per target: the normal test run uses a few dozen, `make fuzz` thousands.
Every case is reproducible from its seed (printed in the failure message).
"""

from __future__ import annotations

import hashlib
import math
import os
import random
from pathlib import Path

CASES = int(os.environ.get("DYNAM3D_FUZZ_CASES", "30"))
SEED = int(os.environ.get("DYNAM3D_FUZZ_SEED", "16"))

ODD_TOKENS = ["nan", "NaN", "inf", "-inf", "Infinity", "1e309", "-1e309", "0", "-0", "-1", "1e-320", "", "x",
              "0x10", "1_000", "١", "\x00", "9" * 40]
ODD_VALUES: list = [None, True, False, 0, -1, 2.5, math.nan, math.inf, -math.inf, 1e308, -1e308, "x", "", "nan",
                    [], {}, [1, 2], [[1]], {"a": 1}, 10**20]


def rngs(name: str, cases: int = CASES):
    """(seed text, Random) per case of one target."""
    for i in range(cases):
        seed = f"{name}:{SEED}:{i}"
        yield seed, random.Random(seed)


def truncate(data: bytes, rng: random.Random) -> bytes:
    return data[: rng.randrange(0, max(1, len(data)))]


def flip(data: bytes, rng: random.Random, max_flips: int = 8) -> bytes:
    if not data:
        return data
    d = bytearray(data)
    for _ in range(rng.randint(1, max_flips)):
        i = rng.randrange(len(d))
        d[i] ^= 1 << rng.randrange(8)
    return bytes(d)


def swap_tokens(text: str, rng: random.Random, max_swaps: int = 3) -> str:
    """Replace whitespace-separated tokens of a text file by odd ones (non-finite numbers, junk, empty)."""
    lines = text.splitlines()
    if not lines:
        return rng.choice(ODD_TOKENS)
    for _ in range(rng.randint(1, max_swaps)):
        k = rng.randrange(len(lines))
        parts = lines[k].split(" ")
        parts[rng.randrange(len(parts))] = rng.choice(ODD_TOKENS)
        lines[k] = " ".join(parts)
    return "\n".join(lines) + "\n"


def mutate_text(text: str, rng: random.Random) -> str:
    """One of: token swap, line drop/duplicate, truncation, byte flip (decoded leniently)."""
    kind = rng.randrange(4)
    if kind == 0:
        return swap_tokens(text, rng)
    if kind == 1:
        lines = text.splitlines()
        if lines:
            k = rng.randrange(len(lines))
            if rng.random() < 0.5:
                del lines[k]
            else:
                lines.insert(k, lines[k])
        return "\n".join(lines) + "\n"
    if kind == 2:
        return text[: rng.randrange(0, max(1, len(text)))]
    return flip(text.encode(), rng, 3).decode("utf-8", errors="replace")


def _paths(tree, prefix=()):
    yield prefix
    if isinstance(tree, dict):
        for k, v in tree.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(tree, list):
        for i, v in enumerate(tree):
            yield from _paths(v, (*prefix, i))


def change_types(tree, rng: random.Random, changes: int = 2):
    """A copy of a JSON-like tree with `changes` values (anywhere, nested) replaced by odd values or deleted."""
    import copy

    tree = copy.deepcopy(tree)
    for _ in range(rng.randint(1, changes)):
        paths = [p for p in _paths(tree) if p]
        if not paths:
            return rng.choice(ODD_VALUES)
        path = rng.choice(paths)
        parent = tree
        for k in path[:-1]:
            parent = parent[k]
        if isinstance(parent, dict) and rng.random() < 0.2:
            del parent[path[-1]]
        else:
            parent[path[-1]] = copy.deepcopy(rng.choice(ODD_VALUES))
    return tree


def snapshot(root: Path) -> dict[str, str]:
    """sha256 of every file under `root` (or of the file itself), to check that nothing was changed."""
    root = Path(root)
    files = [root] if root.is_file() else sorted(p for p in root.rglob("*") if p.is_file() or p.is_symlink())
    return {str(p): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "link" for p in files}
