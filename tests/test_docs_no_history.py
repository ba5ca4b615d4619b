"""The documentation describes the project as it is: README.md, docs/ and examples' Markdown, and the
docstrings, comments and other strings of every Python file, name no working session and no commit
of this repository (how the project was built is git's history, not its documentation).

A citation of someone else's code at a commit is provenance, not history: ALLOWED lists each such
line with its reason. Results files (benchmarks/results/) keep their provenance lines and are not read.
"""

from __future__ import annotations

import ast
import io
import re
import subprocess
import tokenize
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SESSION = re.compile(r"\bsessions?\b", re.IGNORECASE)
HEX = re.compile(r"\b(?=[0-9a-f]*[0-9])(?=[0-9a-f]*[a-f])[0-9a-f]{7,40}\b")
COMMIT = re.compile(r"\bcommit", re.IGNORECASE)

# (file, text on the line): why it may stay.
ALLOWED = {
    ("training/recipe.py", "commit 5e5b904"): "PopSAN's public code (combra-lab/pop-spiking-deep-rl) at the commit "
                                              "its recipe is taken from: a citation of another project's code",
}


def tracked(pattern: str) -> list[Path]:
    try:
        out = subprocess.run(["git", "-C", str(ROOT), "ls-files", "-z", "--cached", "--others", "--exclude-standard",
                              pattern], check=True, capture_output=True).stdout.decode()
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("needs the git checkout")
    return [ROOT / n for n in filter(None, out.split("\0")) if (ROOT / n).is_file()]


def markdown_files() -> list[Path]:
    return [p for p in tracked("*.md") if p.relative_to(ROOT).parts[0] in ("README.md", "docs", "examples")]


def python_text(path: Path) -> list[tuple[int, str]]:
    """(line, text) of the comments and string literals (docstrings included) of a Python file."""
    source = path.read_text()
    found = []
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            found.append((tok.start[0], tok.string))
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            for i, line in enumerate(node.value.splitlines() or [""]):
                found.append((node.lineno + i, line))
    return found


def history_words(text: str) -> list[str]:
    hits = [m.group(0) for m in SESSION.finditer(text)]
    for m in HEX.finditer(text):
        near = text[max(0, m.start() - 40):m.end() + 40]
        if COMMIT.search(near):
            hits.append(m.group(0))
    return hits


def problems() -> list[str]:
    out = []
    lines: list[tuple[Path, int, str]] = []
    for path in markdown_files():
        text = path.read_text()
        # Join the lines of a paragraph two at a time, so that "commit" and a hash on the next line meet.
        split = text.splitlines()
        lines += [(path, i + 1, line + " " + (split[i + 1] if i + 1 < len(split) else ""))
                  for i, line in enumerate(split)]
    for path in tracked("*.py"):
        if path == Path(__file__).resolve():
            continue  # its own examples and exceptions
        lines += [(path, n, t) for n, t in python_text(path)]
    for path, n, text in lines:
        rel = path.relative_to(ROOT).as_posix()
        if history_words(text) and not any(f == rel and s in text for f, s in ALLOWED):
            out.append(f"{rel}:{n}: {text.strip()[:160]}")
    return out


def test_the_checker_sees_what_it_looks_for():
    assert history_words("measured in session 3") == ["session"]
    assert history_words("trained before (commit bcea169: the runs)") == ["bcea169"]
    assert history_words("at the record's commit, e7bf4c8") == ["e7bf4c8"]
    assert history_words("ort.InferenceSession(path); start_new_session=True") == []
    assert history_words("netlist sha256:74178c598903, 100 seeds, 2021-10-05") == []


def test_no_working_history_in_docs_docstrings_or_comments():
    found = sorted(set(problems()))
    assert not found, "history of how the project was built (say what is, or cite it in ALLOWED):\n" + "\n".join(found)


def test_every_allowed_line_still_exists():
    """An exception whose line has gone is removed from the list, so that the list stays short and true."""
    for (rel, text), why in ALLOWED.items():
        assert text in (ROOT / rel).read_text(), f"{rel} no longer says {text!r} ({why}): remove it from ALLOWED"
