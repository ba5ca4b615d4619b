"""docs/python-api.md's example runs as written (from the repository root), and asserts what it shows."""

import os
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_the_documented_example_runs(monkeypatch, capsys):
    text = (ROOT / "docs" / "python-api.md").read_text()
    (code,) = re.findall(r"```python\n(.*?)```", text, re.S)
    monkeypatch.chdir(ROOT)
    os.makedirs("runs/api", exist_ok=True)
    exec(compile(code, "docs/python-api.md", "exec"), {})
    out = capsys.readouterr().out
    assert "(256, 3) [(5, 256, 256), (5, 256, 256), (5, 256, 30)]" in out
    assert "paired episodes" in out
