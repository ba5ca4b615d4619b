"""No test module imports another test module: fixtures live in tests/conftest.py and shared helpers in
modules whose names pytest does not collect (tests/_*.py). A test module imported by another runs its
module-level code twice under two names, and a fixture imported by name reads as unused to a linter."""

import ast
from pathlib import Path

TESTS = Path(__file__).resolve().parent


def imported_modules(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
    return {name.split(".")[0] for name in names}


def test_no_test_module_imports_another():
    tests = {p.stem for p in TESTS.glob("test_*.py")}
    bad = [f"{path.name} imports {name}" for path in sorted(TESTS.glob("*.py"))
           for name in sorted(imported_modules(path) & tests)]
    assert not bad, "; ".join(bad)


def test_the_check_sees_an_import(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("import os\nfrom test_train import weights\n\ndef f():\n    import test_nir.x\n")
    assert imported_modules(probe) == {"os", "test_train", "test_nir"}
