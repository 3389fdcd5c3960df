"""The package's shape: one import package, layers that point one way, no bare layer imports."""

import ast
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: Each layer's folder and the layers above it, which it must never import.
LAYERS = {
    "flexarm_gym": ("flexarm_gym.wrappers", "flexarm_gym.agents", "flexarm_gym.scripts"),
    "wrappers": ("flexarm_gym.agents", "flexarm_gym.scripts"),
    "agents": ("flexarm_gym.scripts",),
    "scripts": (),
}


def imported_modules(path: Path) -> list[tuple[int, str]]:
    """Every module a file imports, anywhere in it (functions included), with its line."""
    tree = ast.parse(path.read_text(), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.lineno, node.module))
            # ``from flexarm_gym import agents`` imports the layer too.
            found += [(node.lineno, f"{node.module}.{alias.name}") for alias in node.names]
    return found


@pytest.mark.parametrize("folder", sorted(LAYERS))
def test_layers_point_one_way(folder):
    bad = []
    for path in sorted((ROOT / folder).rglob("*.py")):
        for line, module in imported_modules(path):
            for above in LAYERS[folder]:
                if module == above or module.startswith(above + "."):
                    bad.append(f"{path.relative_to(ROOT)}:{line} imports {module}")
    assert not bad, "a layer imports one above it:\n" + "\n".join(bad)


def test_no_bare_layer_imports():
    """``agents`` and ``wrappers`` are not import names of this project (only flexarm_gym.*)."""
    bad = []
    for folder in ("flexarm_gym", "wrappers", "agents", "scripts", "tests"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            for line, module in imported_modules(path):
                if module.split(".")[0] in ("agents", "wrappers", "scripts"):
                    bad.append(f"{path.relative_to(ROOT)}:{line} imports {module}")
    assert not bad, "\n".join(bad)


def test_one_top_level_package_with_its_data():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    packages = config["packages"]
    assert {p.split(".")[0] for p in packages} == {"flexarm_gym"}
    for package, folder in config["package-dir"].items():
        assert package in packages
        assert (ROOT / folder / "__init__.py").is_file()
    data = config["package-data"]["flexarm_gym.agents"]
    shipped = [p for p in (ROOT / "agents" / "policies").iterdir() if p.is_dir()]
    assert shipped
    for policy in shipped:
        for name in ("model.zip", "config.json"):
            rel = (policy / name).relative_to(ROOT / "agents")
            assert any(rel.match(pattern) for pattern in data), f"{rel} is not package data"
    assert (ROOT / "flexarm_gym" / "py.typed").is_file()


def test_installed_layers_are_subpackages():
    import flexarm_gym.agents
    import flexarm_gym.scripts
    import flexarm_gym.wrappers

    assert Path(flexarm_gym.wrappers.__file__).parent == ROOT / "wrappers"
    assert Path(flexarm_gym.agents.__file__).parent == ROOT / "agents"
    assert Path(flexarm_gym.scripts.__file__).parent == ROOT / "scripts"
