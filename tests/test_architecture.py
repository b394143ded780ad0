"""The house by role: no import circle between modules, none between rooms (a subpackage such
as ``sagmcs.replay`` or ``services.actors``, or a top-level module such as ``sagmcs.rollout``), so
nothing imports back up; ``services`` keeps its modules in role folders. Every import counts,
those inside functions too."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("sagmcs", "services")
#: What a package's own ``__init__``/``__main__`` re-export is not a room of its own.
FACADES = {"sagmcs", "sagmcs.__main__", "services"}


def modules() -> dict[str, Path]:
    found = {}
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            found[".".join(parts)] = path
    return found


def imports(path: Path, name: str, known: dict[str, Path]) -> set[str]:
    """The project modules ``name`` imports (``from a import b`` is ``a.b`` when that is a module)."""
    out = set()
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[:len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base
                       for a in node.names]
        else:
            continue
        for target in targets:
            while target and target not in known:       # a name inside a module: the module
                target = target.rpartition(".")[0]
            if target and target != name:
                out.add(target)
    return out


def graph() -> dict[str, set[str]]:
    known = modules()
    return {name: imports(path, name, known) for name, path in known.items()}


def room(module: str) -> str:
    """``sagmcs.env.batched`` → ``sagmcs.env``; ``sagmcs.rollout`` → itself."""
    parts = module.split(".")
    if len(parts) >= 3 or (ROOT.joinpath(*parts) / "__init__.py").is_file():
        return ".".join(parts[:2])
    return module


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one node (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in list(edges):
        if v not in index:
            visit(v)
    return out


def room_graph(edges: dict[str, set[str]]) -> dict[str, set[str]]:
    rooms: dict[str, set[str]] = {}
    for source, targets in edges.items():
        if source in FACADES:
            continue
        mine = rooms.setdefault(room(source), set())
        mine.update(room(t) for t in targets if t not in FACADES and room(t) != room(source))
    return rooms


def test_no_module_imports_itself_round_a_circle():
    assert cycles(graph()) == []


def test_no_room_imports_back_up():
    found = cycles(room_graph(graph()))
    assert found == [], f"rooms importing each other: {found}"


def test_the_checks_see_a_planted_circle():
    edges = {"sagmcs.rollout": {"sagmcs.replay.storage"}, "sagmcs.replay.bench": {"sagmcs.rollout"},
             "sagmcs.replay.storage": set()}
    assert cycles(edges) == []                                  # no module circle here …
    assert cycles(room_graph(edges)) == [["sagmcs.replay", "sagmcs.rollout"]]   # … a room one


def test_services_is_by_role_with_at_most_three_top_modules():
    top = sorted(p.name for p in (ROOT / "services").glob("*.py"))
    assert len(top) <= 3, top
    rooms = {room(m) for m in modules() if m.startswith("services.")}
    assert {"services.actors", "services.api", "services.run", "services.commands",
            "services.bench"} <= rooms
    for package in (ROOT / "services").iterdir():
        if package.is_dir() and (package / "__init__.py").is_file():
            assert ast.get_docstring(ast.parse((package / "__init__.py").read_text())), package
