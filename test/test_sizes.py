"""Issue 10's limits on the code that runs: no function over 100 lines, no file over 600 lines,
in projective_servo/ and sim_bridge/ (split along concerns instead)."""
import ast
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
MAX_FUNCTION_LINES = 100
MAX_FILE_LINES = 600


def _sources():
    for package in ('projective_servo', 'sim_bridge'):
        yield from sorted((REPO / package).rglob('*.py'))


def test_no_file_over_600_lines():
    long = {str(p.relative_to(REPO)): n for p in _sources() if (n := len(p.read_text().splitlines())) > MAX_FILE_LINES}
    assert not long, f'files over {MAX_FILE_LINES} lines: {long}'


def test_no_function_over_100_lines():
    long = {}
    for path in _sources():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    long[f'{path.relative_to(REPO)}:{node.lineno} {node.name}'] = n
    assert not long, f'functions over {MAX_FUNCTION_LINES} lines: {long}'
