"""The import layers of docs/architecture.md, kept by an AST scan of muqi_graph/ and cli/.

Every ``import`` and ``from ... import`` counts, at module level, inside functions and under
``TYPE_CHECKING`` alike. A layer may import itself and the layers its entry in ``MAY_IMPORT``
names; ``config`` (the assembled settings) is open to everyone, and in return it and every
subsystem's ``settings`` module import only the floor.
"""

from __future__ import annotations

import ast
import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

FLOOR = {"floor"}
MAY_IMPORT: dict[str, set[str]] = {
    "floor": set(),
    "settings": set(),
    "config": {"settings"},
    "solver": set(),
    "sim": set(),
    "drivers": set(),
    "frontend": {"solver"},
    "mission": {"solver", "sim", "drivers", "frontend"},
    "backend": {"solver"},
    "recon": {"solver", "backend"},
    "survey": {"solver", "backend", "recon"},
    "eval": {"solver", "sim", "frontend", "backend", "recon"},
    "report": {"solver", "sim", "frontend", "backend", "recon", "eval", "survey"},
    "cli": {
        "solver",
        "sim",
        "drivers",
        "frontend",
        "mission",
        "backend",
        "recon",
        "survey",
        "eval",
        "report",
        "settings",
    },
}
OPEN_TO_ALL = {"floor", "config"}  # config: the assembled settings, data only
FLOOR_MODULES = {"errors", "geometry", "libm", "voxel_keys", "_numba_cache", "io", "hardware"}


def layer_of(module: str) -> str:
    """Layer of a dotted module name of muqi_graph or cli (``settings`` for a settings module)."""
    parts = module.split(".")
    if parts[0] == "cli":
        return "cli"
    if (
        len(parts) == 1 or parts[1] in FLOOR_MODULES or parts[1].startswith("__")
    ):  # muqi_graph.__version__
        return "floor"
    if parts[1] == "config":
        return "config"
    if parts[-1] == "settings":
        return "settings"
    return parts[1]


def _module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(root: Path, path: Path) -> list[tuple[int, str]]:
    """(line, dotted module) of every muqi_graph/cli import in one file, relative ones resolved."""
    name = _module_name(root, path)
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            # `from muqi_graph import config` imports the module muqi_graph.config
            found += [
                (
                    node.lineno,
                    f"{target}.{alias.name}" if target in ("muqi_graph", "cli") else target,
                )
                for alias in node.names
            ]
    return [(line, m) for line, m in found if m.split(".")[0] in ("muqi_graph", "cli")]


def violations(root: Path) -> list[str]:
    """Every import against the layers under ``root`` (which holds muqi_graph/ and cli/)."""
    out = []
    for path in sorted([*root.glob("muqi_graph/**/*.py"), *root.glob("cli/**/*.py")]):
        here = _module_name(root, path)
        src = layer_of(here)
        for line, target in _imports(root, path):
            dst = layer_of(target)
            if target.split(".")[0] == "cli" and src != "cli":
                out.append(
                    f"{path.relative_to(root)}:{line}: {here} imports {target}: nothing below cli/ imports it"
                )
                continue
            if src in ("settings", "config"):
                allowed = FLOOR | MAY_IMPORT[src]
            else:
                allowed = {src} | MAY_IMPORT[src] | OPEN_TO_ALL
                if dst == "settings" and target.split(".")[1] == here.split(".")[1]:
                    allowed.add("settings")  # a subsystem reads its own settings
            if dst not in allowed:
                out.append(
                    f"{path.relative_to(root)}:{line}: {here} ({src}) imports {target} ({dst})"
                )
    return out


def test_the_package_follows_its_layers() -> None:
    assert violations(ROOT) == []


def _copy(tmp_path: Path) -> Path:
    for name in ("muqi_graph", "cli"):
        shutil.copytree(ROOT / name, tmp_path / name, ignore=shutil.ignore_patterns("__pycache__"))
    return tmp_path


@pytest.mark.parametrize(
    ("file", "line", "expect"),
    [
        (
            "muqi_graph/sim/world.py",
            "from muqi_graph.frontend.polar import RouteFollower",
            "(sim) imports",
        ),
        ("muqi_graph/drivers/stepper.py", "import muqi_graph.sim.lidar", "(drivers) imports"),
        (
            "muqi_graph/frontend/polar.py",
            "from muqi_graph.backend import loops",
            "(frontend) imports",
        ),
        (
            "muqi_graph/backend/loops.py",
            "from muqi_graph.recon.fusion import fuse_points",
            "(backend) imports",
        ),
        (
            "muqi_graph/backend/sweeps.py",
            "from muqi_graph.sim.worlds import build_world",
            "(backend) imports",
        ),
        (
            "muqi_graph/recon/mesh.py",
            "from muqi_graph.eval.map_metrics import MeshScene",
            "(recon) imports",
        ),
        (
            "muqi_graph/io/bag.py",
            "from muqi_graph.backend.ingest import read_mission",
            "(floor) imports",
        ),
        (
            "muqi_graph/sim/settings.py",
            "from muqi_graph.config import MuqiConfig",
            "(settings) imports",
        ),
        (
            "muqi_graph/sim/world.py",
            "from muqi_graph.backend.settings import KissConfig",
            "(sim) imports",
        ),
        ("muqi_graph/report/html.py", "from cli.main import main", "nothing below cli/ imports it"),
    ],
)
def test_a_forbidden_import_is_caught(tmp_path: Path, file: str, line: str, expect: str) -> None:
    root = _copy(tmp_path)
    target = root / file
    # inside a function too: a deferred import is still an import
    target.write_text(
        target.read_text(encoding="utf-8") + f"\n\ndef _probe():\n    {line}\n", encoding="utf-8"
    )
    found = violations(root)
    assert len(found) == 1 and expect in found[0] and file in found[0], found


def test_allowed_imports_pass(tmp_path: Path) -> None:
    root = _copy(tmp_path)
    target = root / "muqi_graph/eval/online.py"
    target.write_text(
        target.read_text(encoding="utf-8")
        + "\n\ndef _probe():\n    from muqi_graph.backend.ingest import read_mission\n"
        "    from muqi_graph.config import MuqiConfig\n",
        encoding="utf-8",
    )
    assert violations(root) == []
