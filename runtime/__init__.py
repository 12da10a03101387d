"""dynam3d-edge runtime: frames, perception, memory, policy, loop and profiler (numpy + onnxruntime, never torch)."""

__version__ = "0.1.0"
