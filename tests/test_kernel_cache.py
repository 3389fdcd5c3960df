"""numba's cache and edits to another module: the stale kernel it keeps, and the check that
``flexarm_gym`` runs at import to recompile it."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from flexarm_gym import kernel_cache
from flexarm_gym.kernel_cache import clear_stale_kernel_caches

CALLEE = "import numba\n\n\n@numba.njit(cache=True)\ndef value():\n    return {}\n"
CALLER = textwrap.dedent(
    """
    import numba

    from kernels_pkg.callee import value


    @numba.njit(cache=True)
    def twice():
        return 2 * value()
    """
)
RUN = textwrap.dedent(
    """
    import sys
    from pathlib import Path
    sys.path.insert(0, sys.argv[1])
    if sys.argv[2] == "checked":
        # The module alone: importing flexarm_gym would check the real package's caches too.
        import importlib.util
        spec = importlib.util.spec_from_file_location("kernel_cache", sys.argv[3])
        kernel_cache = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(kernel_cache)
        package = Path(sys.argv[1]) / "kernels_pkg"
        kernel_cache.clear_stale_kernel_caches(package, package / "__pycache__" / "stamp")
    from kernels_pkg.caller import twice
    print(twice())
    """
)


def _package(root: Path) -> Path:
    package = root / "kernels_pkg"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "callee.py").write_text(CALLEE.format(1))
    (package / "caller.py").write_text(CALLER)
    return package


def _twice(root: Path, mode: str, cache_dir: Path | None = None) -> int:
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = str(cache_dir)
    out = subprocess.run(
        [sys.executable, "-c", RUN, str(root), mode, kernel_cache.__file__],
        capture_output=True, text=True, check=True, env=env,
    )  # fmt: skip
    return int(out.stdout.strip())


def _edit_callee(package: Path, value: int) -> None:
    # Another size and a later modification time, as an editor's save or a merge gives.
    (package / "callee.py").write_text(CALLEE.format(value) + "# edited\n")


def test_numba_alone_keeps_a_callers_stale_kernel_after_its_callee_is_edited(tmp_path):
    # The failure the check exists for: numba keys the caller's cache on caller.py only.
    package = _package(tmp_path)
    assert _twice(tmp_path, "plain") == 2
    _edit_callee(package, 5)
    assert _twice(tmp_path, "plain") == 2  # stale: the edited callee returns 5


@pytest.mark.parametrize("numba_cache_dir", [False, True])
def test_the_check_recompiles_a_caller_whose_callee_was_edited(tmp_path, numba_cache_dir):
    root = tmp_path / "src"
    root.mkdir()
    package = _package(root)
    cache_dir = tmp_path / "numba-cache" if numba_cache_dir else None
    assert _twice(root, "checked", cache_dir) == 2
    where = cache_dir if numba_cache_dir else package / "__pycache__"
    assert any(where.rglob("caller.twice-*.nbi"))  # the cache is where the check looks
    _edit_callee(package, 5)
    assert _twice(root, "checked", cache_dir) == 10
    assert _twice(root, "checked", cache_dir) == 10  # once recompiled, the cache is used again


def test_the_check_keeps_the_cache_while_the_sources_are_unchanged(tmp_path):
    package = _package(tmp_path)
    assert _twice(tmp_path, "checked") == 2
    cached = sorted(p.name for p in (package / "__pycache__").glob("*.nb?"))
    assert len(cached) == 4  # an index and a kernel for each function
    stamp = package / "__pycache__" / "stamp"
    assert not clear_stale_kernel_caches(package, stamp)
    assert cached == sorted(p.name for p in (package / "__pycache__").glob("*.nb?"))
    (package / "notes.txt").write_text("not a source")
    (package / "__pycache__" / "other.f-1.py311.nbi").write_text("not ours")
    _edit_callee(package, 5)
    assert clear_stale_kernel_caches(package, stamp)
    left = sorted(p.name for p in (package / "__pycache__").glob("*.nb?"))
    assert left == ["other.f-1.py311.nbi"]  # only the package's own kernels go
