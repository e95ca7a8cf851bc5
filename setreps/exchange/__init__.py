"""Sets that other tools read and write (docs/exchange.md): a run's chain, or single sets, as
CORA-layout MATLAB files (``cora``) and ZonoOpt JSON files (``zonoopt``), and back into a
backend's set values.

- ``forms``: the five exchanged set classes (``SetData``), to and from a backend's arrays, and
  the import-time ``clean`` (near-zero generators, exactly redundant rows);
- ``chain``: a run's sets.npz as a ``Chain`` (``read_run``, ``write_sets_npz``);
- ``cora``: ``save_cora`` / ``load_cora`` (and ``save_cora_sets``);
- ``zonoopt``: ``save_zonoopt`` / ``load_zonoopt`` through ZonoOpt's own ``to_json`` /
  ``from_json`` (and ``to_zonoopt`` / ``from_zonoopt`` for one set).
"""

from __future__ import annotations

from pathlib import Path

from ..backend import SetBackend
from ..errors import SetFileError
from .chain import Chain, chain_of_sets, read_run, write_sets_npz
from .cora import load_cora, save_cora, save_cora_sets
from .forms import ACCEPTS, GENERATOR_TOL, CleanReport, SetData, clean
from .zonoopt import from_zonoopt, load_zonoopt, save_zonoopt, save_zonoopt_set, to_zonoopt

#: The formats of ``export_run`` / ``import_file`` (and the CLI's --format).
FORMATS = ("cora", "zonoopt")


def export_run(run: str | Path, fmt: str, out: str | Path) -> Path:
    """Write a run's chain (its folder or sets.npz) in format ``fmt``: a CORA-layout .mat file
    or a folder of ZonoOpt JSON files (returns the .mat file or the folder's manifest)."""
    chain = read_run(run)
    if fmt == "cora":
        return save_cora(chain, out)
    if fmt == "zonoopt":
        return save_zonoopt(chain, out)
    raise SetFileError(f"unknown exchange format {fmt!r} (known: {', '.join(FORMATS)})")


def import_file(path: str | Path, fmt: str, backend: SetBackend, *, variable: str | None = None,
                generator_tol: float = GENERATOR_TOL) -> Chain:
    """The chain (or single set, N = 0) of a file in format ``fmt``, checked against
    ``backend`` (``load_cora`` / ``load_zonoopt``)."""
    if fmt == "cora":
        return load_cora(path, backend, variable=variable, generator_tol=generator_tol)
    if fmt == "zonoopt":
        if variable is not None:
            raise SetFileError("a ZonoOpt file holds one set or a chain: it has no variables")
        return load_zonoopt(path, backend, generator_tol=generator_tol)
    raise SetFileError(f"unknown exchange format {fmt!r} (known: {', '.join(FORMATS)})")


__all__ = ["ACCEPTS", "FORMATS", "GENERATOR_TOL", "Chain", "CleanReport", "SetData", "chain_of_sets", "clean",
           "export_run", "from_zonoopt", "import_file", "load_cora", "load_zonoopt", "read_run", "save_cora",
           "save_cora_sets", "save_zonoopt", "save_zonoopt_set", "to_zonoopt", "write_sets_npz"]
