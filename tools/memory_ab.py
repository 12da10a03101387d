"""Paired A/B of the memory update in one process: a base commit's code against the working tree's, on the same maps.

On a shared VM whose speed drifts between minutes, two runs minutes apart compare the drift, not the code. Here both
versions live in one process: every function of the named modules has its base-commit code object kept beside its
own, and `use(base)` swaps them in place (the module globals stay the working tree's; names only the base code knows
are added to them). Each pair builds two `bench.memory` maps (one per version, the same prefill and frames) and steps
them frame by frame alternately, the version that goes first alternating. After each pair the two memories' states
are compared array by array. Stage times can be taken as the thread's CPU time (`--stage-cpu`), which preemption by
other jobs does not inflate.

    .venv/bin/python -m tools.memory_ab BASE_REV --profile paper --pairs 12 \\
        --modules runtime.memory.instances,runtime.memory.store --stage-cpu

A development tool: it relies on the changed functions keeping their names (a function only the working tree has runs
in both arms).
"""

from __future__ import annotations

import argparse
import gc
import importlib
import subprocess
import sys
import time
import types
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def _functions(module: types.ModuleType) -> dict[str, types.FunctionType]:
    """The functions and methods defined in `module` (not imported into it), by qualified name."""
    out: dict[str, types.FunctionType] = {}
    for name, value in vars(module).items():
        if getattr(value, "__module__", None) != module.__name__:
            continue
        if isinstance(value, types.FunctionType):
            out[name] = value
        elif isinstance(value, type):
            for attr, method in vars(value).items():
                if isinstance(method, types.FunctionType):
                    out[f"{name}.{attr}"] = method
    return out


class CodeSwitch:
    """The base commit's code of the named modules, switchable in place (`use(True)`: base, `use(False)`: tree)."""

    def __init__(self, base_rev: str, module_names: list[str]) -> None:
        self.swaps: list[tuple[types.FunctionType, tuple, tuple]] = []
        self.changed: list[str] = []
        for name in module_names:
            tree = importlib.import_module(name)
            path = name.replace(".", "/") + ".py"
            src = subprocess.check_output(["git", "show", f"{base_rev}:{path}"], text=True, cwd=REPO)
            base = types.ModuleType(name)
            base.__file__ = tree.__file__
            exec(compile(src, f"{tree.__file__}@{base_rev}", "exec"), base.__dict__)
            base_f, tree_f = _functions(base), _functions(tree)
            for key, value in vars(base).items():  # names only the base code knows
                if key not in vars(tree):
                    setattr(tree, key, value)
            for key, f in base_f.items():
                if key in tree_f:
                    g = tree_f[key]
                    self.swaps.append((g, (g.__code__, g.__defaults__, g.__kwdefaults__),
                                       (f.__code__, f.__defaults__, f.__kwdefaults__)))
                    if g.__code__.co_code != f.__code__.co_code or g.__code__.co_consts != f.__code__.co_consts:
                        self.changed.append(f"{name}:{key}")
                elif "." in key:  # a method only the base has: installed, bound to the tree's globals
                    cls = getattr(tree, key.split(".")[0])
                    setattr(cls, key.split(".")[1], types.FunctionType(f.__code__, tree.__dict__, f.__name__,
                                                                       f.__defaults__, f.__closure__))
                else:
                    setattr(tree, key, types.FunctionType(f.__code__, tree.__dict__, f.__name__, f.__defaults__,
                                                          f.__closure__))

    def use(self, base: bool) -> None:
        for f, tree_code, base_code in self.swaps:
            f.__code__, f.__defaults__, f.__kwdefaults__ = base_code if base else tree_code


def _states_equal(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> bool:
    return a.keys() == b.keys() and all(a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k]) for k in a)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("base_rev")
    ap.add_argument("--profile", default="paper", choices=("paper", "reference"))
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--pairs", type=int, default=8)
    ap.add_argument("--modules", required=True, help="comma-separated modules whose base code is swapped in")
    ap.add_argument("--stage-cpu", action="store_true", help="stage times as the thread's CPU time")
    args = ap.parse_args(argv)

    switch = CodeSwitch(args.base_rev, args.modules.split(","))
    print("functions whose code differs (a moved line counts):", ", ".join(switch.changed) or "none")
    if args.stage_cpu:
        import runtime.memory.memory as memory_module
        import runtime.memory.upkeep as upkeep_module

        clock = types.SimpleNamespace(perf_counter=time.thread_time)
        memory_module.time = upkeep_module.time = clock  # type: ignore[attr-defined]
    from bench.memory import STAGES, MapRun, sequence

    frames = sequence(50)
    res: dict[str, list[dict[str, np.ndarray]]] = {"base": [], "tree": []}
    same = True
    for p in range(args.pairs):
        runs = {}
        for which in ("base", "tree") if p % 2 == 0 else ("tree", "base"):
            switch.use(which == "base")
            runs[which] = MapRun(args.profile, args.points, 0, frames, area=args.points / 100_000)
        for i, (frame, feats, labels) in enumerate(frames):
            for which in ("base", "tree") if (i + p) % 2 == 0 else ("tree", "base"):
                switch.use(which == "base")
                runs[which].step(frame, feats, labels)
        switch.use(False)
        ok = _states_equal(runs["base"].mem.state(), runs["tree"].mem.state())
        same &= ok
        for which, run in runs.items():  # the first 3 updates left out, as bench.memory does
            res[which].append({"wall": np.array(run.per[3:]), "cpu": np.array(run.cpu[3:]),
                               **{k: np.array(v[3:]) for k, v in run.stages.items()}})
        del runs
        gc.collect()
        print(f"pair {p}: same state {ok}; update wall p50 base {np.median(res['base'][-1]['wall']):.2f} "
              f"tree {np.median(res['tree'][-1]['wall']):.2f} ms", flush=True)
    print("states identical in every pair:", same)
    print("medians over the pairs of each map's p50 / p95 (ms); ratio: median of tree/base p50 per pair")
    print(f"{'':10s} {'base p50':>8s} {'tree p50':>8s} {'base p95':>8s} {'tree p95':>8s} {'ratio':>6s} {'lower':>6s}")
    for k in ["wall", "cpu"] + [s for s in STAGES if s != "evict"]:
        b50, t50 = ([np.percentile(d[k], 50) for d in res[w]] for w in ("base", "tree"))
        b95, t95 = ([np.percentile(d[k], 95) for d in res[w]] for w in ("base", "tree"))
        ratios = [t / b for b, t in zip(b50, t50, strict=True) if b]
        ratio = float(np.median(ratios)) if ratios else float("nan")  # nan: the stage never ran
        lower = sum(t < b for b, t in zip(b50, t50, strict=True))
        print(f"{k:10s} {np.median(b50):8.3f} {np.median(t50):8.3f} {np.median(b95):8.3f} {np.median(t95):8.3f} "
              f"{ratio:6.3f} {lower:3d}/{args.pairs}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
