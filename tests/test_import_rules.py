"""The import rules of architecture.md, checked by importing every module of a room in a fresh interpreter."""

from __future__ import annotations

import ast
import json
import subprocess
import sys

import pytest

from tests.conftest import REPO

# room -> modules that must never appear in sys.modules after importing every module of the room
FORBIDDEN = {
    "runtime": ["torch", "transformers", "models", "export", "sim", "pybullet"],
    "firmware_bridge": ["torch", "transformers", "models", "export", "runtime"],
    "models": ["runtime", "firmware_bridge"],
    "export": ["runtime"],
    "sim": ["torch", "transformers", "models", "export", "runtime.memory", "runtime.policy", "runtime.perception"],
    # what export and runtime share: the standard library only, so every room may import it
    "formats": ["numpy", "torch", "transformers", "onnxruntime", "models", "export", "runtime", "firmware_bridge",
                "sim"],
}

PROBE = r"""
import importlib, json, pkgutil, sys
room = sys.argv[1]
pkg = importlib.import_module(room)
failed = {}
for info in pkgutil.walk_packages(pkg.__path__, prefix=room + "."):
    try:
        importlib.import_module(info.name)
    except ImportError as exc:
        failed[info.name] = repr(exc)
print(json.dumps({"modules": sorted(sys.modules), "failed": failed}))
"""


def _import_room(room: str) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", PROBE, room], cwd=REPO, capture_output=True, text=True, timeout=300, check=False
    )
    assert out.returncode == 0, f"importing {room} failed:\n{out.stderr[-3000:]}"
    return json.loads(out.stdout.strip().splitlines()[-1])


# rooms that need an extra to import at all (a robot install has neither)
NEEDS = {"models": "torch", "export": "torch", "sim": "pybullet"}


@pytest.mark.parametrize("room", sorted(FORBIDDEN))
def test_room_never_loads_forbidden_modules(room: str) -> None:
    if room in NEEDS:
        pytest.importorskip(NEEDS[room], reason=f"importing {room} needs {NEEDS[room]}")
    result = _import_room(room)
    assert not result["failed"], f"modules of {room} failed to import: {result['failed']}"
    loaded = set(result["modules"])
    leaks = [m for m in FORBIDDEN[room] if m in loaded or any(x.startswith(m + ".") for x in loaded)]
    assert not leaks, f"{room} loaded {leaks}; see the import rules in architecture.md"


def _imported_names(path) -> set[str]:
    """Every module an `import` statement names anywhere in the file, lazy imports inside functions included."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


@pytest.mark.parametrize("room", sorted(FORBIDDEN))
def test_no_import_statement_names_a_forbidden_module(room: str) -> None:
    """The probe sees what importing a room loads; lazy imports inside functions are checked in the source."""
    offenders = []
    for path in sorted((REPO / room).rglob("*.py")):
        for name in _imported_names(path):
            if any(name == m or name.startswith(m + ".") for m in FORBIDDEN[room]):
                offenders.append(f"{path.relative_to(REPO)}: {name}")
    assert not offenders, f"{room} imports what architecture.md forbids: {offenders}"


def test_source_scan_sees_lazy_imports(tmp_path) -> None:
    """The scan itself must be able to fail: an import inside a function is found."""
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from sim.world import SimWorld\n    import torch.nn\n")
    assert {"sim.world", "torch.nn"} <= _imported_names(f)


def test_probe_detects_a_leak(tmp_path) -> None:
    """The probe itself must be able to fail: a package that imports json shows json in sys.modules."""
    pkg = tmp_path / "leaky"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "child.py").write_text("import json  # noqa\n")
    out = subprocess.run(
        [sys.executable, "-c", PROBE, "leaky"], cwd=tmp_path, capture_output=True, text=True, timeout=60, check=True
    )
    assert "leaky.child" in json.loads(out.stdout)["modules"]
