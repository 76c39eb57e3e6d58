"""Files a newcomer can hold in their head: no package file over 400 lines, no function over 60.

An exception is allowed only with its reason, as a comment line at the top of the file
(before the docstring): ``# length: file - <why>`` or ``# length: <function name> - <why>``.
Tests, benchmarks and ``setup.py`` files are not counted.
"""

import ast
import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parents[1]
FOLDERS = ('highway_common', 'highway_ros', 'sim_node', 'planner_node', 'controller_node',
           'highway_gym', 'decision_node', 'bringup')
MAX_FILE_LINES = 400
MAX_FUNCTION_LINES = 60


def package_files():
    for folder in FOLDERS:
        for path in sorted((ROOT / folder).rglob('*.py')):
            if path.name != 'setup.py':
                yield path


def exceptions_of(text):
    """{name: reason} of the ``# length:`` lines that open a file."""
    found = {}
    for line in text.splitlines():
        if not line.startswith('#'):
            break
        match = re.match(r'#\s*length:\s*(\w+)\s+-\s+(\S.*)', line)
        if match:
            found[match.group(1)] = match.group(2)
    return found


def too_long():
    """Every file and function over its limit without a stated reason, as 'path: what'."""
    found = []
    for path in package_files():
        text = path.read_text()
        allowed = exceptions_of(text)
        rel = path.relative_to(ROOT)
        lines = text.count('\n')
        if lines > MAX_FILE_LINES and 'file' not in allowed:
            found.append(f'{rel}: {lines} lines')
        for node in ast.walk(ast.parse(text, filename=str(path))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                if length > MAX_FUNCTION_LINES and node.name not in allowed:
                    found.append(f'{rel}:{node.lineno}: {node.name}() {length} lines')
    return found


def test_no_long_file_or_function_without_a_reason():
    assert not too_long(), '\n'.join(too_long())


def test_the_exception_syntax_is_read():
    text = '# length: file - generated tables\n# length: main - one argparse table\n"""Doc."""\n'
    assert exceptions_of(text) == {'file': 'generated tables', 'main': 'one argparse table'}
    assert exceptions_of('"""Doc."""\n# length: file - too late\n') == {}
