"""dynam3d-edge runtime: frames, perception, memory, policy, loop and profiler (numpy + onnxruntime, never torch)."""

from formats.version import project_version

__version__ = project_version()
