"""One place that turns a build's ONNX artifacts into warmed-up onnxruntime sessions (onnx-export.md §8.1, §8.4).

Every session is created once, with `ORT_ENABLE_ALL`, intra-op threads = physical cores and one sequential inter-op
thread, and is run once on zeros at start so the slow first call never counts as a navigation step. Only the
decoder's intra-op workers spin-wait between calls (`spinning`): it runs back to back, while every other session's
spinning workers would steal the CPU from the one that is running (on a 2-core machine spinning in every session
made the networks about twice as slow, and turning it off for the decoder too made the demo slower; see
docs/performance.md and `make bench-loop`). Providers come
from config as short names: "cpu", "cuda", "tensorrt" (engine cache in `trt_cache_dir`, fp16 engines for fp16 graphs
only). Each artifact gets the requested providers its row of the formats table allows (an int8-dynamic CLIP never
goes to cuda; the decoder never to tensorrt). A requested provider this onnxruntime build does not have, or one whose
libraries fail to load so that ORT would quietly run the session on the CPU, is an error with the fix, unless cpu is
listed too (then a warning); `provider(name)` reports the provider a session really got.
"""

from __future__ import annotations

import ast
import logging
import os
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort

from runtime.artifacts.formats import allowed_providers, build_format
from runtime.errors import ConfigError, Dynam3DError

log = logging.getLogger(__name__)

PROVIDER_NAMES = {
    "cpu": "CPUExecutionProvider",
    "cuda": "CUDAExecutionProvider",
    "tensorrt": "TensorrtExecutionProvider",
}

_ORT_DTYPES = {
    "tensor(float)": np.float32,
    "tensor(float16)": np.float16,
    "tensor(double)": np.float64,
    "tensor(int64)": np.int64,
    "tensor(int32)": np.int32,
    "tensor(int8)": np.int8,
    "tensor(uint8)": np.uint8,
    "tensor(bool)": np.bool_,
}


# Graphs whose input shapes change from call to call (point sets of any size, instance and zone counts, the decoder's
# growing KV cache). ORT's memory-pattern planner keeps one plan per input shape seen: over a long run it grows without
# bound (`make bench-soak`), so these sessions plan per call. They keep the CPU arena: it holds the largest call's
# scratch, which the memory bounds (`instances.MAX_PAIRS_PER_CALL`, `max_points_per_encoding`); without it every call
# mallocs its attention scratch afresh, and above glibc's 32 MB mmap threshold the kernel zero-faults it in each time
# (a [1,2048] instance encoding: 180 ms, 124 ms of it system time, against 75 ms with the arena, 2-core VM).
_SHAPE_VARYING = frozenset({"instance_encoder", "zone_encoder", "merge_discriminator", "patch_position_head",
                            "instance_head", "zone_head", "decoder"})
_NO_ARENA: frozenset[str] = frozenset()


class SessionError(Dynam3DError):
    """An artifact could not be opened or run by onnxruntime; the message names the file."""


def physical_cores() -> int:
    """Number of physical cores this process may run on (hyper-threads counted once); 1 thread is ~1.9x slower."""
    try:
        allowed = os.sched_getaffinity(0)
    except AttributeError:  # not Linux
        return max(1, (os.cpu_count() or 2) // 2)
    cores: set[str] = set()
    for cpu in allowed:
        sib = Path(f"/sys/devices/system/cpu/cpu{cpu}/topology/thread_siblings_list")
        try:
            cores.add(sib.read_text().strip())
        except OSError:
            cores.add(str(cpu))
    return max(1, len(cores))


GPU_FIX = ("pip uninstall -y onnxruntime onnxruntime-gpu && pip install 'dynam3d-edge[gpu]' (onnxruntime-gpu; it needs "
           "CUDA 12.x and cuDNN 9, from the driver's CUDA install or the nvidia-*-cu12 wheels its [cuda,cudnn] extras "
           "bring); or list cpu in --providers to allow the CPU")


def available_providers(providers: Sequence[str], allow_fallback: bool = False) -> list[str]:
    """The short provider names of `providers` that this onnxruntime build has, in order. A missing one is a
    ConfigError with the fix, unless cpu is listed too (or `allow_fallback`): then it is dropped with a warning."""
    if isinstance(providers, str):
        providers = (providers,)
    if not providers:
        raise ConfigError("providers is empty; set it to e.g. ('cpu',) or ('tensorrt', 'cuda')")
    available = set(ort.get_available_providers())
    out: list[str] = []
    for short in providers:
        if short not in PROVIDER_NAMES:
            raise ConfigError(f"unknown execution provider {short!r}; choose from {sorted(PROVIDER_NAMES)}")
        full = PROVIDER_NAMES[short]
        if full in available:
            out.append(short)
            continue
        msg = (f"execution provider {short!r} ({full}) is not in this onnxruntime build "
               f"(available: {sorted(available)}); fix: {GPU_FIX}")
        if not (allow_fallback or "cpu" in providers):
            raise ConfigError(msg)
        log.warning("%s; falling back to the next listed provider", msg)
    return out


def resolve_providers(
    providers: Sequence[str], trt_cache_dir: Path | None = None, allow_fallback: bool = False, fp16: bool = False
) -> list[str | tuple[str, dict]]:
    """Map short provider names to ORT provider entries (with options), CPU appended last for the nodes a GPU
    provider has no kernel for (shape arithmetic). TensorRT builds fp16 engines only for fp16 graphs (`fp16`)."""
    out: list[str | tuple[str, dict]] = []
    for short in available_providers(providers, allow_fallback):
        full = PROVIDER_NAMES[short]
        if short == "tensorrt":
            cache = Path(trt_cache_dir) if trt_cache_dir is not None else Path("build") / "trt-cache"
            cache.mkdir(parents=True, exist_ok=True)
            opts = {"trt_engine_cache_enable": True, "trt_engine_cache_path": str(cache), "trt_fp16_enable": fp16}
            out.append((full, opts))
        elif short == "cuda":
            out.append((full, {"device_id": 0}))
        else:
            out.append(full)
    if "CPUExecutionProvider" not in [p if isinstance(p, str) else p[0] for p in out]:
        out.append("CPUExecutionProvider")
    return out


def _eval_dim(expr: str, values: dict[str, int]) -> int:
    """Evaluate a symbolic ONNX dim such as 'past_len + seq' with every free symbol looked up in `values`."""

    def ev(node: ast.AST) -> int:
        if isinstance(node, ast.Expression):
            return ev(node.body)
        if isinstance(node, ast.Constant) and isinstance(node.value, int):
            return node.value
        if isinstance(node, ast.Name):
            return values.setdefault(node.id, _default_dim(node.id))
        if isinstance(node, ast.BinOp):
            a, b = ev(node.left), ev(node.right)
            ops = {ast.Add: a + b, ast.Sub: a - b, ast.Mult: a * b}
            if type(node.op) in ops:
                return ops[type(node.op)]
            if isinstance(node.op, ast.FloorDiv | ast.Div):
                return a // b if b else 0
        raise ValueError(expr)

    try:
        return ev(ast.parse(expr, mode="eval"))
    except (SyntaxError, ValueError):
        return values.setdefault(expr, _default_dim(expr))


def _default_dim(symbol: str) -> int:
    """Value for a free dimension during warm-up: past lengths 0 (prefill), everything else 1."""
    return 0 if "past" in symbol.lower() else 1


def _manifest_shapes(artifact: dict) -> dict[str, list]:
    """Input shapes the manifest records for an artifact (dict or list form), keyed by input name."""
    spec = artifact.get("inputs") or {}
    shapes: dict[str, list] = {}
    if isinstance(spec, dict):
        for name, v in spec.items():
            shapes[name] = list(v.get("shape", [])) if isinstance(v, dict) else list(v)
    elif isinstance(spec, list):
        for v in spec:
            if isinstance(v, dict) and "name" in v:
                shapes[v["name"]] = list(v.get("shape", []))
    return shapes


def warmup_feeds(session: ort.InferenceSession, artifact: dict | None = None, decoder: dict | None = None) -> dict:
    """Zero inputs at the manifest's shapes (free dims: batch 1, past 0, others 1; bool masks and attention masks 1).

    For the decoder contract (past_key_values.* and attention_mask [1, P+S]) the lengths are set explicitly from the
    build's decoder description (P = 0, S = 1) so the feeds are consistent whatever the exporter named its dims.
    """
    manifest = _manifest_shapes(artifact or {})
    symbols: dict[str, int] = {}
    names = [i.name for i in session.get_inputs()]
    is_decoder = decoder is not None and any(n.startswith("past_key_values") for n in names)
    feeds: dict[str, np.ndarray] = {}
    for inp in session.get_inputs():
        dtype = _ORT_DTYPES.get(inp.type)
        if dtype is None:
            raise SessionError(f"input {inp.name!r} has unsupported type {inp.type} for warm-up")
        shape_src = manifest.get(inp.name) or inp.shape
        shape: list[int] = []
        for d in shape_src:
            if isinstance(d, int) and d >= 0:
                shape.append(d)
            elif isinstance(d, str):
                shape.append(_eval_dim(d, symbols))
            else:
                shape.append(1)
        if is_decoder:
            if inp.name.startswith("past_key_values"):
                shape = [1, int(decoder["num_kv_heads"]), 0, int(decoder["head_dim"])]
            elif inp.name in ("inputs_embeds",):
                shape = [1, 1, int(decoder["hidden_size"])]
            elif inp.name in ("attention_mask", "position_ids"):
                shape = [1, 1]
        fill = 1 if (dtype is np.bool_ or inp.name == "attention_mask") else 0
        feeds[inp.name] = np.full(shape, fill, dtype=dtype)
    return feeds


class SessionFactory:
    """Creates, warms up and caches one onnxruntime session per build artifact.

    `build` is a `runtime.artifacts.manifest.Build` (anything with `.path(name)`, `.artifact(name)`, `.has(name)` and
    optionally `.decoder`), or a build folder path, which is loaded with `load_build`.
    """

    def __init__(
        self,
        build: Any,
        providers: Sequence[str] = ("cpu",),
        threads: int | None = None,
        trt_cache_dir: Path | None = None,
        allow_fallback: bool = False,
        spinning: Sequence[str] = ("decoder",),
    ) -> None:
        if isinstance(build, str | Path):
            from runtime.artifacts.manifest import load_build

            build = load_build(Path(build))
        if threads is not None and threads < 1:
            raise ConfigError(f"threads must be >= 1 or None (= physical cores), got {threads}")
        self.build = build
        self.threads = threads or physical_cores()
        self.trt_cache_dir = trt_cache_dir
        self.requested = available_providers(providers, allow_fallback)
        self.providers = resolve_providers(self.requested, trt_cache_dir)
        self.spinning = frozenset(spinning)
        self._sessions: dict[str, ort.InferenceSession] = {}
        self._timings: dict[str, dict[str, float]] = {}
        self._lock = threading.Lock()

    def providers_for(self, name: str) -> list[str]:
        """The requested providers artifact `name` may run on (the build's formats table row), in order."""
        return allowed_providers(self.build, name, self.requested)

    def _fp16(self, name: str | None) -> bool:
        fmt = build_format(self.build, name) if name else None
        return bool(fmt and fmt["recipe"].startswith("fp16"))

    def options(self, name: str | None = None) -> ort.SessionOptions:
        """The session options of artifact `name` (onnx-export.md §8.1); workers spin only for `self.spinning`.
        An fp16 graph on the CPU gets ORT_ENABLE_EXTENDED: ORT 1.32's CPU layout transforms (level ALL) crash
        creating the fp16 memory CLIP."""
        so = ort.SessionOptions()
        cpu_first = name is None or self.providers_for(name)[0] == "cpu"
        so.graph_optimization_level = (ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED
                                       if cpu_first and self._fp16(name) else ort.GraphOptimizationLevel.ORT_ENABLE_ALL)
        so.intra_op_num_threads = self.threads
        so.inter_op_num_threads = 1
        so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        so.log_severity_level = 3
        so.add_session_config_entry("session.intra_op.allow_spinning", "1" if name in self.spinning else "0")
        if name in _SHAPE_VARYING:
            so.enable_mem_pattern = False
        if name in _NO_ARENA:
            so.enable_cpu_mem_arena = False
        return so

    def session(self, name: str) -> ort.InferenceSession:
        """The warmed-up session of artifact `name`, created on first use and cached (thread-safe)."""
        with self._lock:
            if name not in self._sessions:
                self._sessions[name] = self._create(name)
            return self._sessions[name]

    def _create(self, name: str) -> ort.InferenceSession:
        if hasattr(self.build, "has") and not self.build.has(name):
            raise SessionError(f"build {getattr(self.build, 'root', '?')} has no artifact {name!r}; re-export it")
        path = Path(self.build.path(name))
        if not path.is_file():
            raise SessionError(f"artifact {name!r}: {path} does not exist; re-export the build")
        short = self.providers_for(name)
        entries = resolve_providers(short, self.trt_cache_dir, fp16=self._fp16(name))
        t0 = time.perf_counter()
        try:
            sess = ort.InferenceSession(str(path), self.options(name), providers=entries)
        except Exception as exc:  # ORT raises its own exception types (Fail, InvalidGraph, ...)
            raise SessionError(f"onnxruntime cannot open {path} ({name}): {exc}") from exc
        got, want = sess.get_providers()[0], PROVIDER_NAMES[short[0]]
        if got != want:  # e.g. onnxruntime-gpu without loadable CUDA libraries: ORT itself falls back to the CPU
            msg = f"{name}: asked for {want}, onnxruntime gave {got} (its libraries did not load); fix: {GPU_FIX}"
            if "cpu" not in short:
                raise SessionError(msg)
            log.warning("%s; running on %s because --providers lists cpu", msg, got)
        t1 = time.perf_counter()
        artifact = self.build.artifact(name) if hasattr(self.build, "artifact") else {}
        decoder = getattr(self.build, "decoder", None) if name == "decoder" else None
        feeds = warmup_feeds(sess, artifact, decoder)
        try:
            sess.run(None, feeds)
        except Exception as exc:
            shapes = {k: v.shape for k, v in feeds.items()}
            raise SessionError(f"warm-up of {path} ({name}) with zeros {shapes} failed: {exc}") from exc
        t2 = time.perf_counter()
        self._timings[name] = {"create_s": t1 - t0, "warmup_s": t2 - t1}
        log.info(
            "session %s: %s, %d threads, created %.2f s, warm-up %.2f s",
            name,
            sess.get_providers()[0],
            self.threads,
            t1 - t0,
            t2 - t1,
        )
        return sess

    def provider(self, name: str) -> str:
        """The execution provider the session of `name` actually runs on (its first registered provider)."""
        return self.session(name).get_providers()[0]

    def timings(self, name: str) -> dict[str, float]:
        """Creation and warm-up seconds of the session of `name` (creates it if needed)."""
        self.session(name)
        return dict(self._timings[name])

    def close(self) -> None:
        """Drop every cached session (ORT frees them when the last reference goes)."""
        with self._lock:
            self._sessions.clear()
