"""Keeps numba's on-disk kernel cache consistent with the package's sources.

numba keys a cached kernel on the modification time and size of the file that defines it, and
only that file: a kernel of ``envs/fused_step.py`` that calls ``sim/engine.py``'s compiled row
kernel keeps the engine's old code in its cache after ``engine.py`` alone is edited (or changed
by a ``git pull`` or a merge that leaves ``fused_step.py`` untouched). The single and the vector
env then run different physics without any error. This module, run once when ``flexarm_gym`` is
imported (before any kernel is loaded), hashes the contents of the package's source files and,
when the hash differs from the one recorded at the last import, deletes the package's cached
kernels so numba compiles each again. An installed release is never edited in part, so there the
hash is written once and nothing else happens.

The cache folders are numba's documented ones: ``__pycache__`` beside the sources, or the
folder ``NUMBA_CACHE_DIR`` names, where numba keeps each source folder's kernels in a subfolder
named after the folder and a SHA-1 of its absolute path. It imports nothing from the package.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numba

#: The package's folder; every ``.py`` file under it is hashed (kernels call across modules).
PACKAGE_DIR = Path(os.path.abspath(__file__)).parent  # numba names cache folders by abspath


def stamp_path(package_dir: Path) -> Path:
    """Where the hash of the last import's sources is kept, one file per cache folder in use.

    Args:
        package_dir: The package's folder.

    Returns:
        A file in the package's ``__pycache__`` named after ``NUMBA_CACHE_DIR`` (or its absence).
    """
    where = hashlib.sha1(str(numba.config.CACHE_DIR or "in-tree").encode()).hexdigest()[:12]
    return package_dir / "__pycache__" / f"kernel-sources-{where}.sha1"


def source_files(package_dir: Path = PACKAGE_DIR) -> list[Path]:
    """The package's Python source files, in a fixed order.

    Args:
        package_dir: The package's folder.

    Returns:
        Every ``.py`` file under it, sorted by path.
    """
    return sorted(p for p in package_dir.rglob("*.py") if "__pycache__" not in p.parts)


def sources_digest(files: list[Path]) -> str:
    """The SHA-1 of the files' names and contents.

    Args:
        files: The source files, as :func:`source_files` lists them.

    Returns:
        The hex digest.
    """
    digest = hashlib.sha1()
    for path in files:
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def cache_folders(files: list[Path]) -> list[Path]:
    """The folders numba may keep the files' compiled kernels in.

    Args:
        files: The source files.

    Returns:
        Each source folder's ``__pycache__``, and its folder under ``NUMBA_CACHE_DIR`` if set.
    """
    folders = set()
    cache_dir = numba.config.CACHE_DIR
    for source_dir in {path.parent for path in files}:
        folders.add(source_dir / "__pycache__")
        if cache_dir:
            hashed = hashlib.sha1(str(source_dir).encode()).hexdigest()
            folders.add(Path(cache_dir) / f"{source_dir.name}_{hashed}")
    return sorted(folders)


def clear_stale_kernel_caches(
    package_dir: Path = PACKAGE_DIR, stamp_file: Path | None = None
) -> bool:
    """Deletes the package's cached kernels if any source changed since the last import.

    Args:
        package_dir: The package whose sources are checked.
        stamp_file: Where the last import's digest is kept (default :func:`stamp_path`).

    Returns:
        True if the sources changed (or no digest was recorded) and the caches were cleared.
    """
    stamp_file = stamp_path(package_dir) if stamp_file is None else stamp_file
    try:
        files = source_files(package_dir)
        digest = sources_digest(files)
        if stamp_file.is_file() and stamp_file.read_text().strip() == digest:
            return False
        modules = {path.stem for path in files}
        for folder in cache_folders(files):
            for cached in [*folder.glob("*.nbi"), *folder.glob("*.nbc")]:
                # numba names them <module>.<function>-<line>.py<version>[.<n>].nb[ic].
                if cached.name.split(".", 1)[0] in modules:
                    cached.unlink(missing_ok=True)
        stamp_file.parent.mkdir(exist_ok=True)
        partial = stamp_file.with_name(f"{stamp_file.name}.{os.getpid()}.tmp")
        partial.write_text(digest + "\n")
        os.replace(partial, stamp_file)
    except OSError:
        # A read-only install: its files are never edited one by one.
        return False
    return True
