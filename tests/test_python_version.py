"""The robot install runs on Python 3.10 (Ubuntu 22.04 / ROS 2 Humble, JetPack 6): checked statically with vermin
over what the robot installs (runtime/, firmware_bridge/, formats/), and the package metadata allows 3.10."""

from __future__ import annotations

import re
import subprocess
import sys

from tests.conftest import REPO

ROBOT_PACKAGES = ("runtime", "firmware_bridge", "formats")
VERMIN = [sys.executable, "-c", "import sys; from vermin import main; sys.exit(main())"]


def test_robot_code_needs_no_more_than_python_3_10() -> None:
    out = subprocess.run([*VERMIN, "-t=3.10-", "--no-tips", "--violations",
                          "--eval-annotations", *ROBOT_PACKAGES], cwd=REPO, capture_output=True, text=True,
                         timeout=300)
    assert "No module named 'vermin'" not in out.stderr, "vermin is missing: pip install 'dynam3d-edge[dev]'"
    assert out.returncode == 0, f"code that needs a Python newer than 3.10:\n{out.stdout[-3000:]}"


def test_vermin_finds_a_3_11_only_module(tmp_path) -> None:
    # the check can fail: a bare `import tomllib` (3.11+) is reported
    (tmp_path / "bad.py").write_text("import tomllib\n")
    out = subprocess.run([*VERMIN, "-t=3.10-", "--no-tips", "--violations", str(tmp_path)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode != 0 and "tomllib" in out.stdout


def test_package_metadata_allows_3_10_with_the_tomli_backport() -> None:
    text = (REPO / "pyproject.toml").read_text()
    assert 'requires-python = ">=3.10"' in text
    assert re.search(r'"tomli>=2[^"]*; python_version\s*<\s*\'3\.11\'"', text)
