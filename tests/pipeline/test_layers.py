"""The house rules of ``pipeline/`` (docs/architecture.md): imports only point down the floors,
the root holds only a few ground-floor modules, and nothing imports Blender or ``studio``."""
from __future__ import annotations

import ast
import pathlib

import pipeline

ROOT = pathlib.Path(pipeline.__file__).resolve().parent
MAX_ROOT_MODULES = 6


def floor_of(module: str) -> int:
    """0 for the root modules (and ``pipeline`` itself), else 1 + the index in ``FLOORS``."""
    parts = module.split(".")
    if len(parts) < 2 or parts[1] not in pipeline.FLOORS:
        return 0
    return 1 + pipeline.FLOORS.index(parts[1])


def module_name(path: pathlib.Path) -> str:
    rel = path.relative_to(ROOT.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports_of(path: pathlib.Path) -> list[tuple[int, str]]:
    """(line, imported module) of every import in ``path``, functions' bodies included."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            assert node.level == 0, f"{path}:{node.lineno}: relative import"
            out.append((node.lineno, node.module))
            # `from pipeline import body` names a subpackage
            out += [(node.lineno, f"{node.module}.{a.name}") for a in node.names if node.module == "pipeline"]
    return out


def test_imports_point_down_the_floors():
    bad = []
    for path in sorted(ROOT.rglob("*.py")):
        me = module_name(path)
        for line, target in imports_of(path):
            top = target.split(".")[0]
            if top in ("bpy", "mathutils", "studio"):
                bad.append(f"{path.relative_to(ROOT.parent)}:{line}: imports {target}")
            elif top == "pipeline" and floor_of(target) > floor_of(me):
                bad.append(f"{path.relative_to(ROOT.parent)}:{line}: {me} (floor {floor_of(me)}) imports "
                           f"{target} (floor {floor_of(target)})")
    assert not bad, "imports that point up the floors:\n" + "\n".join(bad)


def test_every_floor_is_a_package_and_the_root_is_small():
    for name in pipeline.FLOORS:
        assert (ROOT / name / "__init__.py").is_file(), name
    root_modules = sorted(p.name for p in ROOT.glob("*.py"))
    assert len(root_modules) <= MAX_ROOT_MODULES, root_modules
    stray = [p.name for p in ROOT.iterdir() if p.is_dir() and p.name not in pipeline.FLOORS + ("__pycache__",)]
    assert not stray, f"folders of pipeline/ that are not floors: {stray}"


def test_floor_of_knows_the_floors():
    assert floor_of("pipeline.camera") == 0 and floor_of("pipeline") == 0
    assert floor_of("pipeline.body.model") < floor_of("pipeline.sensing.world") < floor_of("pipeline.loop.episode")


def test_facades_export_what_they_name():
    import importlib

    for name in pipeline.FLOORS:
        pkg = importlib.import_module(f"pipeline.{name}")
        for public in pkg.__all__:
            assert getattr(pkg, public) is not None, f"pipeline.{name}.{public}"


def test_the_architecture_map_names_only_what_the_facades_export():
    """docs/architecture.md's floor table: every name in its "main public names" column imports from
    that floor's package (the map must not drift from the code)."""
    import importlib
    import re

    doc = (ROOT.parent / "docs" / "architecture.md").read_text()
    rows = [line for line in doc.splitlines() if re.match(r"^\| \d+ \| ", line)]
    assert len(rows) == len(pipeline.FLOORS) + 1, rows  # the root and each floor
    for line in rows:
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        package = cells[1].strip("`/")
        if package == "root":  # the root's names live in its modules, named in the "holds" cell
            named = re.findall(r"`([a-z_]+)`", cells[2])
            modules = [importlib.import_module(f"pipeline.{m}") for m in named if (ROOT / f"{m}.py").is_file()]
        else:
            modules = [importlib.import_module(f"pipeline.{package}")]
        for name in re.findall(r"`([A-Za-z_][A-Za-z0-9_]*)`", cells[3]):
            assert any(getattr(m, name, None) is not None for m in modules), \
                f"docs/architecture.md names {name} for {[m.__name__ for m in modules]}"
