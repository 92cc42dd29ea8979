"""The package's layers: every import between nnsph's units (subpackages and top-level modules),
lazy imports inside functions included, goes from a higher layer to a lower one, so there is
no cycle and no upward import. The root package (`import nnsph` for ``__version__``) is exempt:
its ``__init__`` imports nothing eagerly."""

from __future__ import annotations

import ast
from pathlib import Path

import nnsph

ROOT = Path(nnsph.__file__).parent
# lowest first; a unit may import only units listed before it
LAYERS = ["util", "io", "solver", "scene", "sph", "grid", "models", "pressure", "simulation", "gridsim", "apic",
          "run", "render", "render_fields", "factory", "data", "train", "eval", "reproduce", "demo", "api", "cli"]


def _unit(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[0] == "nnsph" else None


def import_edges() -> set[tuple[str, str, str]]:
    """(importer unit, imported unit, file) for every nnsph-internal import between units."""
    edges = set()
    for f in ROOT.rglob("*.py"):
        rel = f.relative_to(ROOT.parent).with_suffix("")
        unit = _unit(".".join(rel.parts))
        if unit is None or unit == "__init__":
            continue
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module] + ([f"nnsph.{a.name}" for a in node.names] if node.module == "nnsph" else [])
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            for name in names:
                other = _unit(name)
                if other is not None and other != unit and other != "__version__":
                    edges.add((unit, other, str(f.relative_to(ROOT.parent))))
    return edges


def test_every_unit_has_a_layer():
    units = {p.stem if p.suffix == ".py" else p.name for p in ROOT.iterdir()
             if (p.suffix == ".py" and p.stem != "__init__") or (p.is_dir() and (p / "__init__.py").exists())}
    assert units <= set(LAYERS), f"give these a layer in LAYERS: {sorted(units - set(LAYERS))}"


def test_no_upward_import_and_so_no_cycle():
    rank = {u: k for k, u in enumerate(LAYERS)}
    upward = sorted(f"{f}: {u} imports {v}" for u, v, f in import_edges() if rank[v] >= rank[u])
    assert not upward, "imports from a layer above (or beside) its own:\n" + "\n".join(upward)


def test_the_check_sees_lazy_imports():
    """Imports inside functions count: the CLI imports the frame loop only inside its commands."""
    main = (ROOT / "cli" / "main.py").read_text(encoding="utf-8")
    assert "\nfrom nnsph.run import" not in main and "    from nnsph.run import simulate" in main
    assert ("cli", "run", "nnsph/cli/main.py") in import_edges()
