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


#: What each sub-package of flexarm_gym (and each module at its top) may import from the
#: package: the data flow scenario -> engine -> measurement -> monitor -> envs, one way.
#: ``env`` and ``vector_env`` are the old entry points that saved env specs name.
CORE = {
    "validation": set(),
    "kernel_cache": set(),  # imports nothing of the package: it runs before the rest loads
    "dynamics": {"validation"},
    "scenario": {"validation", "dynamics"},
    "numpy_reference": {"validation", "dynamics", "scenario"},
    "sim": {"validation", "dynamics", "scenario"},
    "monitor": {"validation", "dynamics", "scenario", "sim", "numpy_reference"},
    "envs": {"validation", "dynamics", "scenario", "sim", "monitor", "numpy_reference"},
    "fdi": {"validation", "dynamics", "scenario", "sim", "monitor", "envs"},
    "env": {"envs"},
    "vector_env": {"envs"},
}


def _core_unit(path: Path) -> str:
    parts = path.relative_to(ROOT / "flexarm_gym").parts
    return parts[0] if len(parts) > 1 else path.stem


def test_every_core_module_belongs_to_a_known_unit():
    units = {_core_unit(p) for p in (ROOT / "flexarm_gym").rglob("*.py")} - {"__init__"}
    assert units == set(CORE), "a sub-package or module without layering rules"


@pytest.mark.parametrize("unit", sorted(CORE))
def test_core_sub_packages_point_one_way(unit):
    bad = []
    for path in sorted((ROOT / "flexarm_gym").rglob("*.py")):
        if _core_unit(path) != unit:
            continue
        for line, module in imported_modules(path):
            parts = module.split(".")
            if parts[0] != "flexarm_gym" or len(parts) < 2:
                continue
            target = parts[1]
            if target in CORE and target != unit and target not in CORE[unit]:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {module}")
    assert not bad, "a sub-package imports one it may not:\n" + "\n".join(bad)


def test_agents_controllers_never_import_the_experiments():
    """Inside agents/: the experiment code builds on the controllers, never the reverse."""
    bad = []
    for path in sorted((ROOT / "agents").glob("*.py")):
        if path.name == "__init__.py":  # re-exports the episode runner
            continue
        for line, module in imported_modules(path):
            if module.startswith("flexarm_gym.agents.experiments"):
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {module}")
    assert not bad, "\n".join(bad)


def test_saved_specs_with_the_old_entry_points_still_load():
    import gymnasium as gym
    from gymnasium.envs.registration import EnvSpec

    import flexarm_gym  # noqa: F401  (registers Flexarm-v0)

    spec = gym.make("Flexarm-v0", scenario="paper_case_2", duration=0.1).spec
    old = spec.to_json().replace(spec.entry_point, "flexarm_gym.env:FlexarmEnv")
    first, again = gym.make(spec), gym.make(EnvSpec.from_json(old))
    assert type(again.unwrapped) is type(first.unwrapped)
    obs_a, _ = first.reset(seed=3)
    obs_b, _ = again.reset(seed=3)
    assert (obs_a == obs_b).all()  # the same class and code: bit for bit
    vec = gym.make_vec(
        EnvSpec.from_json(
            old.replace(
                '"vector_entry_point": "flexarm_gym.envs.vector_env:FlexarmVectorEnv"',
                '"vector_entry_point": "flexarm_gym.vector_env:FlexarmVectorEnv"',
            )
        ),
        num_envs=2,
    )
    assert type(vec).__name__ == "FlexarmVectorEnv"


#: Issue 22's bound on a compiled kernel's signature: state travels as a few packed groups
#: (the model's arrays, the state, the contact slots...), not as lists of arrays.
MAX_KERNEL_ARGUMENTS = 12


def _compiled(node: ast.FunctionDef) -> bool:
    """Whether a function is compiled by numba (``@nb.njit``, ``@njit(...)``, ``@register_jitable``)."""
    for decorator in node.decorator_list:
        target = decorator.func if isinstance(decorator, ast.Call) else decorator
        name = target.attr if isinstance(target, ast.Attribute) else getattr(target, "id", "")
        if name in ("njit", "jit", "register_jitable", "generated_jit"):
            return True
    return False


def test_no_compiled_kernel_takes_more_than_a_dozen_arguments():
    wide = []
    for path in sorted((ROOT / "flexarm_gym").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.FunctionDef) and _compiled(node):
                args = node.args
                count = len(args.posonlyargs) + len(args.args) + len(args.kwonlyargs)
                if count > MAX_KERNEL_ARGUMENTS:
                    wide.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name}: {count}")
    assert not wide, "kernels with more than a dozen arguments:\n" + "\n".join(wide)


def test_the_kernel_scan_sees_the_kernels():
    """The scan above is not vacuous: it finds the engine's row kernel and the RK4 step."""
    found = set()
    for path in (ROOT / "flexarm_gym").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.FunctionDef) and _compiled(node):
                found.add(node.name)
    assert {"advance_rows", "rk4_step", "rk4_step_batch"} <= found
