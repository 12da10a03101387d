"""The dynamic layered 3D memory in numpy (paper §3.1, dynam3d-reference.md §2-§5): patch points, instances, zones."""

from runtime.memory.config import MemoryConfig
from runtime.memory.memory import Memory, Readout, UpdateStats
from runtime.memory.networks import MemoryNetworks
from runtime.memory.persist import MemoryFileError

__all__ = ["Memory", "MemoryConfig", "MemoryFileError", "MemoryNetworks", "Readout", "UpdateStats"]
