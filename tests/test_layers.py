"""The house reads top to bottom: no import cycle between modules, and no import up the floors.

Every module of the packages is parsed (function-level imports included, ``TYPE_CHECKING`` ones too) and
each import is mapped to its *room*: a subpackage or top-level module of ``gtsam_mamd``, or one of the
standalone packages ``factors`` and ``retrieval``. A room may import rooms on lower floors only. The floors
are declared here once, bottom first, and docs/design.md shows the same table (checked below).
"""

from __future__ import annotations

import ast
import re
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("gtsam_mamd", "factors", "retrieval")
DESIGN = ROOT / "docs" / "design.md"

#: The floors, bottom first; a room imports only rooms on floors below its own.
FLOORS: tuple[tuple[str, ...], ...] = (
    ("factors", "retrieval", "gtsam_mamd", "gtsam_mamd.errors", "gtsam_mamd.kinds", "gtsam_mamd.timing",
     "gtsam_mamd.progress", "gtsam_mamd.threads", "gtsam_mamd._alias"),
    ("gtsam_mamd.kernels", "gtsam_mamd.observe", "gtsam_mamd.palette", "gtsam_mamd.cluster", "gtsam_mamd.factors",
     "gtsam_mamd.retrieval"),
    ("gtsam_mamd.config",),
    ("gtsam_mamd.data",),
    ("gtsam_mamd.prior",),
    ("gtsam_mamd.frontend",),
    ("gtsam_mamd.graph",),
    ("gtsam_mamd.submap",),
    ("gtsam_mamd.agent", "gtsam_mamd.server"),
    ("gtsam_mamd.eval",),
    ("gtsam_mamd.export", "gtsam_mamd.viz"),
    ("gtsam_mamd.pipeline",),
    ("gtsam_mamd.commands",),
    ("gtsam_mamd.cli",),
)


def _modules() -> dict[str, Path]:
    """Dotted module name -> file, for every module of :data:`PACKAGES`."""
    mods = {}
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join(parts)] = path
    return mods


def _imported_names(module: str, path: Path) -> list[str]:
    """The absolute dotted names an (imported module or ``module.name``) of each import in the file."""
    base = module if path.name == "__init__.py" else module.rpartition(".")[0]
    names = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = base.split(".")
                src = ".".join(parts[:len(parts) - node.level + 1] + ([node.module] if node.module else []))
            else:
                src = node.module or ""
            names += [src] + [f"{src}.{a.name}" for a in node.names]
    return names


def import_graph() -> dict[str, set[str]]:
    """Module -> the package modules it imports (an import of its own ancestor package is not counted:
    Python runs that first anyway)."""
    mods = _modules()

    def resolve(name: str):
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {m: set() for m in mods}
    for m, path in mods.items():
        for name in _imported_names(m, path):
            target = resolve(name)
            if target and target != m and not m.startswith(target + "."):
                graph[m].add(target)
    return graph


def room(module: str) -> str:
    """``gtsam_mamd.X`` for anything under it, the package itself for ``factors`` and ``retrieval``."""
    parts = module.split(".")
    return ".".join(parts[:2]) if parts[0] == "gtsam_mamd" else parts[0]


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected sets of more than one module (Tarjan, iteratively)."""
    index, low, on, stack, out = {}, {}, set(), [], []
    counter = 0
    for start in graph:
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on.add(start)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return out


def room_arrows(graph: dict[str, set[str]]) -> dict[tuple[str, str], list[str]]:
    """(room, imported room) -> the module imports behind that arrow, ``a -> b``."""
    arrows = defaultdict(list)
    for m, targets in graph.items():
        for t in sorted(targets):
            if room(m) != room(t):
                arrows[(room(m), room(t))].append(f"{m} -> {t}")
    return arrows


def test_no_import_cycle_between_modules():
    found = cycles(import_graph())
    assert not found, "import cycles: " + "; ".join(" <-> ".join(c) for c in found)


def test_every_room_has_a_floor():
    floor = {r: k for k, rooms in enumerate(FLOORS) for r in rooms}
    missing = sorted({room(m) for m in import_graph()} - set(floor))
    assert not missing, f"rooms without a floor (add them to FLOORS here and in docs/design.md): {missing}"
    assert len(floor) == sum(map(len, FLOORS)), "a room is on two floors"


def test_no_import_goes_up_or_sideways():
    floor = {r: k for k, rooms in enumerate(FLOORS) for r in rooms}
    bad = [f"{a} (floor {floor.get(a)}) imports {b} (floor {floor.get(b)}): {', '.join(why)}"
           for (a, b), why in sorted(room_arrows(import_graph()).items())
           if a in floor and b in floor and floor[b] >= floor[a]]
    assert not bad, "imports that do not go down:\n" + "\n".join(bad)


def test_the_design_notes_show_the_same_floors():
    """docs/design.md's floor table: one row per floor, top first, ``| N | `room` `room` |``."""
    text = DESIGN.read_text()
    section = text[text.index("## Floors"):]
    section = section[:section.find("\n## ", 1)]
    rows = re.findall(r"^\| (\d+) \| (.+?) \|$", section, re.M)
    documented = {int(k): tuple(re.findall(r"`([^`]+)`", rooms)) for k, rooms in rows}
    assert documented == dict(enumerate(FLOORS)), "docs/design.md's floors differ from FLOORS in tests/test_layers.py"
