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

from .chain import Chain, chain_of_sets, read_run, write_sets_npz
from .cora import load_cora, save_cora, save_cora_sets
from .forms import ACCEPTS, GENERATOR_TOL, CleanReport, SetData, clean

__all__ = ["ACCEPTS", "GENERATOR_TOL", "Chain", "CleanReport", "SetData", "chain_of_sets", "clean", "load_cora",
           "read_run", "save_cora", "save_cora_sets", "write_sets_npz"]
