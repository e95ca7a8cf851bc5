"""A throwaway plugin distribution, built from the code blocks of docs/plugins.md and found
through its entry point with no change to setreps.

The distribution (package ``setreps_lean`` and its ``pyproject.toml``, as the page shows
them) is "installed" the way importlib.metadata sees an installed package, without touching
the venv: its package is copied into a temporary folder with a ``*.dist-info`` whose
``entry_points.txt`` is generated from the page's ``pyproject.toml``, and that folder goes on
``sys.path`` (in process) or ``PYTHONPATH`` (subprocesses). Then ``setreps backends`` lists
it with its tags, ``setreps run --backend lean_zonotope`` uses it, the page's Python snippets
run as written, its own tests (one per check of the conformance kit) pass under pytest, and a
plugin declaring an OUTER tag is refused by ``setreps run`` with a ContractError. Every code
block of the page is exercised here: the excerpts of backends/box.py are checked to be that
file's code.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from tests.conftest import EXTERNAL, ROOT, STUDIES, needs_external

DOC = ROOT / "docs" / "plugins.md"
BLOCK = re.compile(r"^```(\w+)\n(.*?)^```", re.S | re.M)
FILE_MARK = "# file: "
BOX_MARK = "# backends/box.py"
STUDY_MARK = "# study file"
DOC_STUDY = "studies/external/dubins_xu_61.toml"
#: Setting up subprocesses (imports of every backend) and one short run each.
SUBPROCESS_TIMEOUT = 300

BLOATED_MODULE = '''from setreps.backend import Tag
from setreps_lean import LeanZonotopeBackend


class BloatedZonotopeBackend(LeanZonotopeBackend):
    """Declares an outer Minkowski sum: setreps must refuse it."""

    name = "bloated_zonotope"
    tags = {**LeanZonotopeBackend.tags, "minkowski_sum": Tag.OUTER}
'''
BLOATED_PYPROJECT = '''[project]
name = "setreps-bloated"
version = "0.0.1"

[project.entry-points."setreps.backends"]
bloated_zonotope = "setreps_bloated.backend:BloatedZonotopeBackend"

[tool.setuptools]
packages = ["setreps_bloated"]
'''


def doc_blocks() -> list[tuple[str, str]]:
    """(language, text) of every fenced block of docs/plugins.md, in order."""
    return BLOCK.findall(DOC.read_text())


def install(src: Path, site: Path) -> None:
    """Make the distribution in ``src`` visible to importlib.metadata from ``site``: copy its
    packages and write NAME-VERSION.dist-info (METADATA, entry_points.txt) from pyproject.toml."""
    meta = tomllib.loads((src / "pyproject.toml").read_text())
    project = meta["project"]
    for package in meta["tool"]["setuptools"]["packages"]:
        shutil.copytree(src / package, site / package)
    dist = site / f"{project['name'].replace('-', '_')}-{project['version']}.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {project['name']}\n"
                                   f"Version: {project['version']}\n")
    lines = []
    for group, points in project["entry-points"].items():
        lines += [f"[{group}]", *(f"{name} = {target}" for name, target in points.items()), ""]
    (dist / "entry_points.txt").write_text("\n".join(lines))


class Plugin:
    """The built and installed distributions, the study file and the output folder."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.src = tmp / "src"
        self.site = tmp / "site"
        self.site.mkdir()
        blocks = doc_blocks()
        for _, text in blocks:
            first, _, rest = text.partition("\n")
            if first.startswith(FILE_MARK):
                path = self.src / first[len(FILE_MARK):].strip()
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(rest)
        self.dist = self.src / "setreps-lean-zonotope"
        install(self.dist, self.site)
        bloated = self.src / "setreps-bloated"
        (bloated / "setreps_bloated").mkdir(parents=True)
        (bloated / "setreps_bloated" / "__init__.py").write_text("")
        (bloated / "setreps_bloated" / "backend.py").write_text(BLOATED_MODULE)
        (bloated / "pyproject.toml").write_text(BLOATED_PYPROJECT)
        install(bloated, self.site)
        study = (STUDIES / "external" / "dubins_xu_61.toml").read_text()
        study = study.replace("../../../shared/external", str(EXTERNAL))
        tables = [text.partition("\n")[2] for lang, text in blocks if text.startswith(STUDY_MARK)]
        self.study = tmp / "dubins_xu_61.toml"
        self.study.write_text(study + "\n" + "\n".join(tables))
        self.runs = tmp / "runs"

    def localize(self, text: str) -> str:
        """The page's paths (run from the repository root) -> this test's files."""
        return text.replace(DOC_STUDY, str(self.study)).replace("runs/", f"{self.runs}/")

    def setreps(self, args: list[str]) -> subprocess.CompletedProcess:
        """``setreps ARGS`` in a subprocess that sees the plugin through PYTHONPATH."""
        return self._python(["-m", "setreps.cli", *args])

    def pytest(self, path: Path) -> subprocess.CompletedProcess:
        """``pytest -v PATH`` in a subprocess that sees the plugin through PYTHONPATH."""
        return self._python(["-m", "pytest", "-v", "-p", "no:cacheprovider", str(path)])

    def _python(self, args: list[str]) -> subprocess.CompletedProcess:
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join([str(self.site), *filter(None, [env.get("PYTHONPATH")])])
        return subprocess.run([sys.executable, *args], capture_output=True, text=True, cwd=self.tmp, env=env,
                              timeout=SUBPROCESS_TIMEOUT)


@pytest.fixture(scope="module")
def plugin(tmp_path_factory) -> Plugin:
    if EXTERNAL is None:
        pytest.skip("shared/external (someone else's trajectories) is not beside this checkout")
    return Plugin(tmp_path_factory.mktemp("plugin"))


@pytest.fixture
def in_process(plugin, monkeypatch):
    """The plugin on sys.path for one test; its modules are forgotten afterwards."""
    monkeypatch.syspath_prepend(str(plugin.site))
    yield plugin
    for name in [m for m in sys.modules if m.split(".")[0] in ("setreps_lean", "setreps_bloated")]:
        del sys.modules[name]


def console_commands(text: str) -> list[tuple[list[str], list[str]]]:
    """(argv after ``setreps``, the output lines the page shows) of each ``$ setreps`` line."""
    out: list[tuple[list[str], list[str]]] = []
    for line in text.splitlines():
        if line.startswith("$ "):
            words = line[2:].split()
            assert words[0] == "setreps", f"the page's console blocks run setreps only: {line!r}"
            out.append((words[1:], []))
        else:
            out[-1][1].append(line)
    return out


def test_box_excerpts_are_the_code():
    source = (ROOT / "backends" / "box.py").read_text()
    excerpts = [text for lang, text in doc_blocks() if text.startswith(BOX_MARK)]
    assert len(excerpts) >= 9  # the class header and every operator of the walk-through
    for text in excerpts:
        body = text.partition("\n")[2]
        assert body in source, f"docs/plugins.md quotes code that is not in backends/box.py:\n{body}"


def test_every_block_is_exercised():
    for lang, text in doc_blocks():
        first = text.partition("\n")[0]
        assert lang in ("python", "toml", "console"), f"unexpected block language {lang!r}"
        if lang == "python" and first.startswith("#"):  # else run by test_the_pages_python_runs_as_written
            assert first.startswith((FILE_MARK, BOX_MARK)), first
        if lang == "toml":
            assert first.startswith((FILE_MARK, STUDY_MARK)), first
        if lang == "console":
            assert first.startswith("$ setreps"), first


@needs_external
def test_setreps_backends_lists_the_plugin_with_its_tags(plugin):
    done = plugin.setreps(["backends"])
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    console = [text for lang, text in doc_blocks() if lang == "console"]
    (args, shown), = [c for c in console_commands(console[0]) if c[0] == ["backends"]]
    start = lines.index(shown[0])
    assert lines[start:start + len(shown)] == shown
    assert lines[start + len(shown)] == "    options:"
    assert "      drop_tol = 0.001: a number >= 0" in lines[start + len(shown):]
    assert any(line.startswith("bloated_zonotope  (setreps_bloated.backend:") for line in lines)


@pytest.fixture(scope="module")
def cli_run(plugin) -> tuple[subprocess.CompletedProcess, Path]:
    """The page's ``$ setreps run ... --backend lean_zonotope ... --out runs/lean``."""
    console = [text for lang, text in doc_blocks() if lang == "console"]
    (args, _), = [c for c in console_commands(console[0]) if c[0][:1] == ["run"]]
    args = plugin.localize(" ".join(args)).split()
    return plugin.setreps(args), Path(args[args.index("--out") + 1])


@needs_external
def test_setreps_run_finds_and_uses_the_plugin(cli_run):
    done, out = cli_run
    assert done.returncode == 0, done.stdout + done.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["backend"] == "lean_zonotope"
    params = summary["backend_params"]
    # drop_tol from the study's [backends.lean_zonotope] table, epsilon and order from [backward]
    assert (params["drop_tol"], params["epsilon"], params["order"]) == (0.05, 0.1, 30)
    assert summary["ok"] and summary["rollouts"] == 20 and summary["unsafe"] == 0
    assert (out / "sets.npz").exists()


@needs_external
def test_the_pages_python_runs_as_written(in_process, cli_run):
    """The Python blocks in order, in one namespace (the last certifies the run above)."""
    plugin = in_process
    assert cli_run[0].returncode == 0, cli_run[0].stderr
    from setreps.registry import load_class

    assert load_class("lean_zonotope").__module__ == "setreps_lean.backend"
    namespace: dict = {}
    snippets = [text for lang, text in doc_blocks() if lang == "python" and not text.startswith("#")]
    assert len(snippets) == 4
    for text in snippets:
        exec(compile(plugin.localize(text), str(DOC), "exec"), namespace)  # noqa: S102
    assert namespace["report"]["points_checked"] > 0


@needs_external
def test_the_plugins_own_tests_pass_one_per_check(plugin):
    """The page's tests/test_conformance.py, run by pytest as the plugin's author runs it: one
    test per check of the kit (``parametrize_with_checks``), and the smoke chain."""
    from setreps.testing import CHECKS

    done = plugin.pytest(plugin.dist / "tests" / "test_conformance.py")
    assert done.returncode == 0, done.stdout + done.stderr
    assert f"{len(CHECKS) + 1} passed" in done.stdout
    for check in CHECKS:
        assert f"test_lean_zonotope_conforms[lean_zonotope-{check}] PASSED" in done.stdout


@needs_external
def test_an_outer_tag_is_refused_by_setreps_run(plugin):
    out = plugin.tmp / "bloated_out"
    done = plugin.setreps(["run", str(plugin.study), "--backend", "bloated_zonotope", "--rollouts", "2",
                           "--out", str(out)])
    # a backend that breaks the contract is bad input: exit status 2
    assert done.returncode == 2, done.stdout + done.stderr
    assert "ContractError" in done.stderr
    assert "backend 'bloated_zonotope': 'minkowski_sum' is declared outer" in done.stderr
    assert not out.exists()
