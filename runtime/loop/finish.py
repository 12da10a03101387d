"""The end of a run: every artifact of the run folder saved on its own (summary, profile, trace, chart, then the
memory), the profile table printed, and the exit code; a save that fails is reported and the others still land."""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from runtime.errors import StorageError
from runtime.loop.navigator import EpisodeResult
from runtime.loop.run_folder import RunFolder, atomic_write_json
from runtime.profiling import StageTimer
from runtime.user_errors import user_message

log = logging.getLogger(__name__)


def finish_run(result: EpisodeResult, run: RunFolder, timer: StageTimer, memory: Any, args: argparse.Namespace,
            mode: str, extra: dict | None = None, status: str = "complete", provider: Any = None,
            viz: Any = None) -> int:
    """Save memory, profile, trace, chart and summary; print the profile table; return the exit code.

    `status` is "complete" for an episode that ended (by any `ended_by`), "incomplete" when a step raised. A remote
    run has no memory here (the server keeps it): its profile gains the network time and bytes per step."""
    skip = 1 if len(result.steps) > 1 else 0  # the first step pays session and cache warm-up
    summary = timer.summary(skip_steps=skip)
    profile = {"skip_steps": skip, "stages": summary}
    network = getattr(provider, "stats", None)
    if network is not None:
        profile["network"] = network.summary(skip_steps=skip)
    summary_doc = {
        "status": status, "mode": mode, "instruction": args.instruction, "ended_by": result.ended_by,
        "steps": len(result.steps), "frame_timeouts": result.frame_timeouts, "stalls": result.stalls,
        "stale_frames": result.stale_frames, "gate_interventions": result.gate_interventions,
        "monitor_interventions": result.monitor_interventions,
        "actions": [s.action for s in result.steps],
        "memory": memory.summary() if memory is not None else getattr(provider, "memory_summary", {}),
        **({"viz": viz.stats()} if viz is not None else {}),  # steps drawn, and dropped (replaced by a newer one)
        **(extra or {}),
    }
    # each artifact on its own, the small ones first: one that cannot be written (disk full, a size limit) is
    # reported and the others still land
    saves: list[tuple[Path, Callable[[], None]]] = [
        (run.summary_json, lambda: atomic_write_json(run.summary_json, summary_doc)),
        (run.profile_json, lambda: atomic_write_json(run.profile_json, profile)),
        (run.trace_json, lambda: timer.write_chrome_trace(run.trace_json)),
        (run.chart_png, lambda: timer.write_png(run.chart_png)),
    ]
    if memory is not None:
        saves.append((run.memory, lambda: memory.save(run.memory)))
        if args.keep_memory and args.memory:
            saves.append((Path(args.memory), lambda: memory.save(args.memory)))
    failed = save_each(saves)
    if memory is not None and args.keep_memory and args.memory and Path(args.memory) not in failed:
        log.info("memory kept in %s", args.memory)
    print(f"\nepisode ended by {result.ended_by} after {len(result.steps)} steps; run folder {run.path}")
    if extra and "contacts" in extra:
        print(f"safety: {extra['contacts']} contacts of the robot's body, min clearance {extra['min_clearance_m']} m, "
              f"{result.gate_interventions} gate and {result.monitor_interventions} monitor interventions")
    print(f"per-stage latency (ms, first {skip} step excluded):")
    print(timer.format_table(skip_steps=skip))
    sys.stdout.flush()
    if failed:
        raise StorageError(
            f"could not save {'; '.join(f'{p}: {why}' for p, why in failed.items())}; the rest of the run folder "
            f"{run.path} was saved. Free space or lift the file size limit (`ulimit -f`), or write the runs "
            f"elsewhere (--runs-dir)"
        )
    return result.exit_code


def save_each(saves: list[tuple[Path, Callable[[], None]]]) -> dict[Path, str]:
    """Run every save even when some fail; the failures as {path: one-line reason}, each logged as it happens."""
    failed: dict[Path, str] = {}
    for path, save in saves:
        try:
            save()
        except Exception as exc:  # noqa: BLE001 (each artifact on its own: a failure must not skip the others)
            why = user_message(exc) or f"{type(exc).__name__}: {exc}"
            log.error("could not save %s: %s", path, why)
            failed[path] = why
    return failed
