"""The installed layout: every package folder is in pyproject.toml's package list, and the
built-in backends import as ``setreps_backends`` from the folder ``backends/``."""
import tomllib

from .conftest import ROOT


def _declared() -> tuple[list[str], dict[str, str]]:
    tool = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    return tool["packages"], tool["package-dir"]


def test_every_package_folder_is_declared():
    packages, folders = _declared()
    found = set()
    for name, folder in folders.items():
        base = ROOT / folder
        for init in base.rglob("__init__.py"):
            if "__pycache__" in init.parts:
                continue
            parts = init.parent.relative_to(base).parts
            found.add(".".join((name, *parts)))
    assert found == set(packages), f"pyproject.toml [tool.setuptools] packages misses {found - set(packages)}"


def test_the_backends_folder_imports_as_setreps_backends():
    import setreps_backends.zonotope as zonotope
    from setreps.registry import load_class

    assert zonotope.__file__.startswith(str(ROOT / "backends"))
    assert load_class("zonotope") is zonotope.ZonotopeBackend
