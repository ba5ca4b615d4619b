"""No function in the package's code (lisan_deploy/, runtime/, exporters/, training/) is longer than
MAX_LINES lines, counted from its `def` line to its last line (docstring and comments included,
decorators not); a method counts as Class.method and a nested function as outer.inner, each alone
(an outer function's count includes the functions nested in it).
"""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE_DIRS = ("lisan_deploy", "runtime", "exporters", "training")
MAX_LINES = 80

# Functions allowed to be longer than MAX_LINES, as (file, function): none. An entry would have to stay
# long to stay listed (test_every_known_long_function_is_still_long), so the list cannot rot.
KNOWN_LONG_FUNCTIONS: tuple[tuple[str, str], ...] = ()


def _functions(node: ast.AST, path: str, prefix: str = ""):
    for child in ast.iter_child_nodes(node):
        if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
            name = prefix + child.name
            yield path, name, child.end_lineno - child.lineno + 1
            yield from _functions(child, path, name + ".")
        elif isinstance(child, ast.ClassDef):
            yield from _functions(child, path, prefix + child.name + ".")
        else:  # a function under if/try/with keeps its enclosing name
            yield from _functions(child, path, prefix)


def function_lengths() -> dict[tuple[str, str], int]:
    """(file relative to the repository, qualified name) -> length in lines, for every function; a name
    defined twice in one file (under if/else, say) gets its longer definition."""
    lengths: dict[tuple[str, str], int] = {}
    for folder in PACKAGE_DIRS:
        for file in sorted((ROOT / folder).rglob("*.py")):
            path = file.relative_to(ROOT).as_posix()
            tree = ast.parse(file.read_text(encoding="utf-8"), filename=path)
            for _, name, n_lines in _functions(tree, path):
                lengths[(path, name)] = max(n_lines, lengths.get((path, name), 0))
    return lengths


def test_the_walk_sees_the_package():
    lengths = function_lengths()
    files = {path for path, _ in lengths}
    assert {"runtime/c_codegen.py", "exporters/onnx_int.py", "lisan_deploy/netlist.py"} <= files
    assert ("runtime/c_codegen.py", "generate_c") in lengths
    assert len(files) > 40 and all(n > 0 for n in lengths.values())


def test_no_function_is_longer_than_the_limit():
    known = set(KNOWN_LONG_FUNCTIONS)
    too_long = sorted((path, name, n) for (path, name), n in function_lengths().items()
                      if n > MAX_LINES and (path, name) not in known)
    assert not too_long, (f"functions longer than {MAX_LINES} lines (split them into smaller ones):\n"
                          + "\n".join(f"  {path}: {name} is {n} lines" for path, name, n in too_long))


def test_every_known_long_function_is_still_long():
    lengths = function_lengths()
    assert len(set(KNOWN_LONG_FUNCTIONS)) == len(KNOWN_LONG_FUNCTIONS), "an entry is listed twice"
    stale = []
    for path, name in KNOWN_LONG_FUNCTIONS:
        n = lengths.get((path, name))
        if n is None:
            stale.append(f"  {path}: {name} is not there (if it moved and is still long, name its new place)")
        elif n <= MAX_LINES:
            stale.append(f"  {path}: {name} is {n} lines, within the limit")
    assert not stale, ("stale entries of KNOWN_LONG_FUNCTIONS in tests/test_function_length.py (remove each, "
                       "or name where its function is now):\n" + "\n".join(stale))
