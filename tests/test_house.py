"""House rules that a change can break without any behaviour changing (issue 15): every function in
``src/`` fits on a screen (80 lines, docstring included), and the doctests of ``src/`` that ``make
test`` runs (``--doctest-modules``) stay at least 15."""

import ast
import doctest
import importlib
import pkgutil
from pathlib import Path

import charm3r

SRC = Path(charm3r.__file__).parent
MAX_LINES = 80


def _functions(path: Path):
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            yield node.name, node.lineno, node.end_lineno - node.lineno + 1


def test_no_function_in_src_is_over_80_lines():
    long = [f"{p.relative_to(SRC.parent)}:{line} {name} ({n} lines)"
            for p in sorted(SRC.rglob("*.py")) for name, line, n in _functions(p) if n > MAX_LINES]
    assert not long, "functions over 80 lines: " + "; ".join(long)


def test_the_function_length_check_sees_a_long_function(tmp_path):
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_LINES))
    (tmp_path / "m.py").write_text(f"def f():\n{body}\n\ndef g():\n    return 1\n")
    assert dict((name, n) for name, _, n in _functions(tmp_path / "m.py")) == {"f": MAX_LINES + 1, "g": 2}


def test_src_has_at_least_15_doctests():
    finder = doctest.DocTestFinder()
    found = 0
    for info in pkgutil.walk_packages([str(SRC)], prefix="charm3r."):
        module = importlib.import_module(info.name)
        found += sum(1 for t in finder.find(module) if t.examples and t.filename == module.__file__)
    assert found >= 15, f"{found} doctests in src/"
