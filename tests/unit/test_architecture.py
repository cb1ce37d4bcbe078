"""The house's floors, read from the code: import arrows only run down, no module imports
itself round a circle, and every DVC stage depends on exactly the code it runs.

Run as a script for the facts (floors, circles, arrows that run back up, files over
400 lines), or with ``--deps`` for the code deps each dvc.yaml stage should list::

    python tests/unit/test_architecture.py [--deps]
"""

from __future__ import annotations

import ast
import sys
from functools import lru_cache
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
SRC = ROOT / "src"
PACKAGE = SRC / "rwip"

#: Bottom to top. A module may import its own floor or any floor below, never above.
FLOORS: list[tuple[str, set[str]]] = [
    ("foundation", {"errors", "paths", "interrupts", "casadi_build", "staging", "locking", "benchmarking", "workspace",
                    "thesis"}),
    ("physics and criteria", {"plant", "criteria"}),
    ("configuration", {"config"}),
    ("data, policies, services", {"data", "policies", "parallel", "tracking", "sysid"}),
    ("optimal control", {"ocp"}),
    ("evaluation", {"evaluation"}),
    ("training", {"training"}),
    ("rig", {"rig"}),
    ("report", {"report"}),
    ("stages", {"stages"}),
]


def floor_of(module: str) -> int:
    """The floor index of ``rwip.<room>[.…]``."""
    room = module.split(".")[1] if "." in module else ""
    for i, (_, rooms) in enumerate(FLOORS):
        if room in rooms:
            return i
    raise KeyError(f"{module}: its room {room!r} is on no floor; add it to FLOORS")


@lru_cache(maxsize=1)
def modules() -> dict[str, Path]:
    """``rwip.…`` module name -> file, packages by their ``__init__.py``."""
    out = {}
    for p in PACKAGE.rglob("*.py"):
        parts = p.relative_to(SRC).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = p
    return out


def _resolve(name: str) -> str | None:
    mods = modules()
    while name and name not in mods:
        name = name.rpartition(".")[0]
    return name or None


@lru_cache(maxsize=1)
def imports() -> dict[str, set[str]]:
    """Each module's rwip imports, lazy (function-level) ones included: they run too."""
    mods = modules()
    out: dict[str, set[str]] = {}
    for name, path in mods.items():
        found: set[str] = set()
        pkg = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = pkg.rsplit(".", node.level - 1)[0] if node.level > 1 else pkg
                    base = f"{anchor}.{base}" if base else anchor
                # ``from pkg import sub`` imports the module pkg.sub; ``from mod import x``, mod
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]
            else:
                continue
            for t in targets:
                if t == "rwip" or t.startswith("rwip."):
                    r = _resolve(t)
                    # A module's parent packages always run first: not an arrow of the design.
                    if r and r != name and not name.startswith(r + "."):
                        found.add(r)
        out[name] = found
    return out


def closure(start: str) -> set[str]:
    """Every module that runs when ``start`` is imported, with the packages above each."""
    graph, seen, todo = imports(), set(), [start]
    while todo:
        m = todo.pop()
        if m in seen:
            continue
        seen.add(m)
        todo.extend(graph.get(m, ()))
        parts = m.split(".")
        todo.extend(".".join(parts[:i]) for i in range(1, len(parts)))  # parent packages run first
    return seen


def cycles() -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    graph = imports()
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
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

    sys.setrecursionlimit(10000)
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def upward_arrows() -> list[tuple[str, str]]:
    """(importer, imported) pairs where the imported module is on a higher floor."""
    return sorted((a, b) for a, bs in imports().items() for b in bs
                  if a != "rwip" and b != "rwip" and floor_of(b) > floor_of(a))


def large_files(limit: int = 400) -> list[tuple[str, int]]:
    sizes = ((str(p.relative_to(ROOT)), len(p.read_text().splitlines())) for p in PACKAGE.rglob("*.py"))
    return sorted(((p, n) for p, n in sizes if n > limit), key=lambda t: -t[1])


#: Modules that decide where and whether a stage runs, not what it computes: errors, paths
#: and work folders, interrupt deferral, MLflow, the Dask client, the stage wrapper, the
#: scheduler that trains sibling jobs ahead on the other core (it runs the same code), and the
#: configuration's validation (it holds no default and changes no value: conf/ does,
#: through params.yaml, which every stage's ``params`` track; tests/unit/test_config.py).
#: Listing them would re-run the whole pipeline for an edit that cannot change a number.
INFRASTRUCTURE = ("rwip.errors", "rwip.paths", "rwip.staging", "rwip.interrupts", "rwip.tracking",
                  "rwip.parallel", "rwip.workspace", "rwip.benchmarking", "rwip.stages._app", "rwip.config",
                  "rwip.training.concurrent")


def _infrastructure(module: str) -> bool:
    return any(module == m or module.startswith(m + ".") for m in INFRASTRUCTURE)


def _has_code(path: Path) -> bool:
    body = ast.parse(path.read_text()).body
    return any(not (isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant)) for n in body)


def stage_code() -> dict[str, tuple[set[str], list[str]]]:
    """Per dvc.yaml stage: the code files its module runs, and its ``src/`` deps."""
    spec = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    mods = modules()
    out = {}
    for name, stage in spec.items():
        body = stage.get("do", stage)
        module = body["cmd"].split("-m", 1)[1].split()[0]
        # check_config's job is the configuration's validation: there it is not infrastructure.
        files = {str(mods[m].relative_to(ROOT)) for m in closure(module)
                 if (name == "check_config" or not _infrastructure(m))
                 and (mods[m].name != "__init__.py" or _has_code(mods[m]))}
        deps = [d for d in body.get("deps", []) if str(d).startswith("src/")]
        out[name] = (files, deps)
    return out


def wanted_deps(files: set[str]) -> list[str]:
    """The shortest dvc.yaml list for a stage's code files: a folder wherever the stage
    runs every module in it, single files elsewhere."""
    dirs = sorted({str(Path(f).parent) for f in files}, key=len)
    folders: list[str] = []
    for d in dirs:
        if any(d == u or d.startswith(u + "/") for u in folders):
            continue
        under = {str(f.relative_to(ROOT)) for f in (ROOT / d).rglob("*.py") if f.name != "__init__.py" or _has_code(f)}
        if d != "src/rwip" and under and under <= files:
            folders.append(d)
    inside = {f for f in files if any(f.startswith(d + "/") for d in folders)}
    return sorted(folders) + sorted(files - inside)


# ---------------------------------------------------------------------- the tests
def test_every_room_is_on_a_floor():
    for m in modules():
        if m != "rwip":
            floor_of(m)


def test_no_import_runs_back_up_a_floor():
    assert upward_arrows() == []


def test_no_module_imports_itself_round_a_circle():
    assert cycles() == []


def test_the_identify_stage_and_the_criteria_do_not_import_the_rig_layer():
    for start in ("rwip.stages.identify", "rwip.criteria", "rwip.data.filtering"):
        assert not [m for m in closure(start) if m.startswith("rwip.rig")], start


@pytest.mark.parametrize("stage", sorted(stage_code()))
def test_a_stage_depends_on_exactly_the_code_it_runs(stage):
    files, deps = stage_code()[stage]
    covered = set()
    for d in deps:
        p = ROOT / d
        assert p.exists(), f"{stage}: dep {d} does not exist"
        if p.is_dir():
            under = {str(f.relative_to(ROOT)) for f in p.rglob("*.py")
                     if f.name != "__init__.py" or _has_code(f)}
            assert under <= files, f"{stage}: dep {d} holds modules the stage never imports: {sorted(under - files)}"
            covered |= under
        elif p.suffix == ".py":
            assert d in files, f"{stage}: dep {d} is never imported by the stage"
            covered.add(d)
    missing = sorted(files - covered)
    assert not missing, f"{stage}: runs code dvc.yaml does not list: {missing}"


if __name__ == "__main__":
    if "--deps" in sys.argv:
        for stage, (files, _) in sorted(stage_code().items()):
            print(f"{stage}:")
            for d in wanted_deps(files):
                print(f"  - {d}")
        sys.exit(0)
    graph = imports()
    print("floors (bottom first):")
    for i, (label, rooms) in enumerate(FLOORS):
        n = sum(1 for m in graph if m != "rwip" and floor_of(m) == i)
        print(f"  {i} {label}: {', '.join(sorted(rooms))} ({n} modules)")
    print(f"circles: {cycles() or 'none'}")
    ups = upward_arrows()
    print(f"arrows that run back up: {len(ups)}")
    for a, b in ups:
        print(f"  {a} -> {b}")
    big = large_files()
    print(f"files over 400 lines: {len(big)}")
    for p, n in big:
        print(f"  {n:4d} {p}")
