"""docs/python-api.md's examples run as written (from the repository root, in order, in one namespace),
and print what their comments say."""

import re
import shutil
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_the_documented_examples_run(monkeypatch, capsys):
    text = (ROOT / "docs" / "python-api.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert len(blocks) == 3
    monkeypatch.chdir(ROOT)
    shutil.rmtree("runs/api", ignore_errors=True)  # the examples' folder, made fresh
    namespace = {}
    for code in blocks:
        exec(compile(code, "docs/python-api.md", "exec"), namespace)
    out = capsys.readouterr().out
    for shown in ("0.0001 10000 pop-det", "[300, 600]", "('hopper/lisan/s1', 300000)",
                  "['actor.int8.netlist.json', 'actor.int8.onnx']", "2 True", "[1.0, 1.0, 1.0]", "True True",
                  "(256, 3) [(5, 256, 256), (5, 256, 256), (5, 256, 30)]", "paired episodes"):
        assert shown in out, (shown, out)
