"""The library never names a command-line flag: an error raised outside lisan_deploy/cli/ says what is
wrong in the library's own terms, and the command that called it adds the flag where one is meant."""

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LIBRARY = ("lisan_deploy", "runtime", "exporters", "training")
FLAG = re.compile(r"(?<![\w-])--[a-z][a-z0-9-]*")


def raised_texts(tree: ast.AST):
    """(line, text) of every string constant inside a `raise` statement."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Raise) and node.exc is not None:
            for part in ast.walk(node.exc):
                if isinstance(part, ast.Constant) and isinstance(part.value, str):
                    yield node.lineno, part.value


def library_files():
    for folder in LIBRARY:
        for path in sorted((ROOT / folder).rglob("*.py")):
            if "cli" not in path.relative_to(ROOT).parts[:2] or folder != "lisan_deploy":
                yield path


def test_no_library_error_names_a_flag():
    found = [f"{path.relative_to(ROOT)}:{line}: {text!r}"
             for path in library_files() for line, text in raised_texts(ast.parse(path.read_text()))
             if FLAG.search(text)]
    assert not found, "library errors that name a flag:\n" + "\n".join(found)


def test_the_check_sees_a_flag_in_an_error():
    tree = ast.parse('def f(x):\n    raise ValueError(f"give --steps above {x}")\n')
    assert [FLAG.findall(t) for _, t in raised_texts(tree)] == [["--steps"]]
    assert sum(1 for _ in library_files()) > 50 and not any("cli" in p.parts for p in library_files())
