"""The packages depend on each other as ``docs/architecture.md`` draws it, and on nothing else.

Every import between two of the project's packages (at any depth of a module, lazy imports
included) must be an edge of the drawing, and the drawing has no cycle. The shared ground
(``highway_common``, ``highway_ros``) depends on no other package, and only the environment
(which composes the planner) and the report (which plots the planner's paths) use
``planner_node``.
"""

import ast
import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = {'highway_common': 'highway_common', 'highway_ros': 'highway_ros',
            'sim_node': 'sim_node', 'planner_node': 'planner_node',
            'controller_node': 'controller_node', 'highway_gym': 'highway_gym',
            'decision_node': 'decision_node', 'highway_bringup': 'bringup'}
"""Import name -> folder of every package."""


def drawn_edges():
    """The edges ``a --> b`` (a imports b) of the mermaid graph in docs/architecture.md."""
    text = (ROOT / 'docs' / 'architecture.md').read_text()
    block = re.search(r'```mermaid\n(.*?)```', text, re.S).group(1)
    return set(re.findall(r'^\s*(\w+)\s*-->\s*(\w+)', block, re.M))


def imported_edges(first_only=True):
    """{(a, b): 'file:line'} of the imports of package b in the sources of package a.

    ``first_only=False`` gives a list of every such place instead of the first.
    """
    edges = {}
    for name, folder in PACKAGES.items():
        for path in sorted((ROOT / folder / name).rglob('*.py')):
            for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
                if isinstance(node, ast.Import):
                    targets = [alias.name for alias in node.names]
                elif isinstance(node, ast.ImportFrom) and not node.level:
                    targets = [node.module]
                else:
                    continue
                for target in targets:
                    top = target.split('.')[0]
                    if top in PACKAGES and top != name:
                        where = f'{path.relative_to(ROOT)}:{node.lineno}'
                        edges.setdefault((name, top), []).append(where)
    if first_only:
        return {edge: places[0] for edge, places in edges.items()}
    return edges


def test_every_import_between_packages_is_drawn():
    drawn = drawn_edges()
    undrawn = {edge: where for edge, where in imported_edges().items() if edge not in drawn}
    assert not undrawn, f'imports that docs/architecture.md does not draw: {undrawn}'


def test_every_drawn_edge_is_an_import():
    unused = drawn_edges() - set(imported_edges())
    assert not unused, f'edges drawn but not imported: {sorted(unused)}'


def test_the_drawing_has_no_cycle_and_the_ground_depends_on_nothing():
    edges = drawn_edges()
    assert {a for a, _ in edges} | {b for _, b in edges} <= set(PACKAGES)
    graph = {name: {b for a, b in edges if a == name} for name in PACKAGES}
    state = {}

    def visit(node, trail):
        assert state.get(node) != 'open', f'cycle: {" -> ".join(trail + [node])}'
        if state.get(node) == 'done':
            return
        state[node] = 'open'
        for nxt in graph[node]:
            visit(nxt, trail + [node])
        state[node] = 'done'

    for name in PACKAGES:
        visit(name, [])
    assert not graph['highway_common']
    assert graph['highway_ros'] == {'highway_common'}
    users_of_planner = {a for a, b in edges if b == 'planner_node'}
    assert users_of_planner <= {'highway_gym', 'decision_node'}, users_of_planner
    places = imported_edges(first_only=False).get(('decision_node', 'planner_node'), [])
    assert all(p.startswith('decision_node/decision_node/report.py:') for p in places), places
