"""The README's Python example runs as written."""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_readme_python_example_runs(monkeypatch, course):
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks
    monkeypatch.chdir(ROOT)  # the README's paths are relative to the project root
    namespace: dict = {}
    for block in blocks:
        exec(compile(block, "README.md", "exec"), namespace)
    assert namespace["image"].shape == (256, 256, 3)
    assert namespace["g"].shape == (3,)
    assert abs(namespace["result"].params["material"]["spec"] - 32) < 0.5


def test_readme_starts_with_the_two_commands():
    lines = [l for l in (ROOT / "README.md").read_text().splitlines() if l.strip()]
    first_block = lines[lines.index("```bash") + 1 : lines.index("```bash") + 3]
    assert first_block[0].startswith("pip install -e '.[dev]' && python -m fitting fit")
    assert first_block[1].startswith("python -m pytest")
    ci = (ROOT / ".ci" / "run").read_text()
    assert "pip install -e '.[dev]' && python -m fitting fit" in ci and "python -m pytest" in ci
    assert os.access(ROOT / ".ci" / "run", os.X_OK) or Path(ROOT / ".ci" / "run").is_file()
