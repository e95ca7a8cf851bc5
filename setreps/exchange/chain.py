"""A run's chain as the exchange formats see it: Lambda_0..Lambda_N, the eq. (15) targets
Phi_0..Phi_{N-1} and the tubes T_x,k = x~_k + [[-rx_k, rx_k]], T_u,k = u~_k + [[-ru_k, ru_k]]
(k < N), read from and written to a run's sets.npz (the layout of ``setreps.run.save_sets``)."""

from __future__ import annotations

import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..backend import SetBackend
from ..errors import InputError, SetFileError
from .forms import CleanReport, SetData, clean, from_backend_arrays, to_backend_arrays

#: The plain matrices of a run that travel with its sets (sets.npz keys).
EXTRAS = ("rx", "ru", "w_bar", "x_nominal", "u_nominal")


@dataclass
class Chain:
    """The sets of one run, as ``SetData``; ``extras`` holds the run's ``EXTRAS`` present (rx,
    ru: (N, n), (N, m); x_nominal (N+1, n); u_nominal (N, m); w_bar (N, n)). A single set
    read from a file is a chain with N = 0."""

    backend: str
    sets: list[SetData]
    phi: list[SetData] = field(default_factory=list)
    extras: dict[str, np.ndarray] = field(default_factory=dict)
    #: What import removed from a set (``forms.clean``), by the set's name ("Lambda_3",
    #: "Phi_0", or the file's variable), for the sets where it removed anything.
    cleaned: dict[str, CleanReport] = field(default_factory=dict)

    @property
    def N(self) -> int:
        """The horizon: the chain holds Lambda_0..Lambda_N."""
        return len(self.sets) - 1

    def tubes(self) -> tuple[list[SetData], list[SetData]]:
        """(T_x,0..T_x,N-1, T_u,0..T_u,N-1) as intervals, from rx, ru and the nominal
        trajectory (both empty if the chain does not hold them)."""
        e = self.extras
        if not all(k in e for k in ("rx", "ru", "x_nominal", "u_nominal")):
            return [], []
        n_steps = e["rx"].shape[0]
        tx = [SetData("interval", {"inf": e["x_nominal"][k] - e["rx"][k], "sup": e["x_nominal"][k] + e["rx"][k]})
              for k in range(n_steps)]
        tu = [SetData("interval", {"inf": e["u_nominal"][k] - e["ru"][k], "sup": e["u_nominal"][k] + e["ru"][k]})
              for k in range(n_steps)]
        return tx, tu

    def values(self, backend: SetBackend) -> tuple[list[Any], list[Any]]:
        """(Lambda_0..Lambda_N, Phi_0..Phi_{N-1}) as ``backend``'s set values (its
        ``from_arrays``)."""
        def value(d: SetData) -> Any:
            return backend.from_arrays(to_backend_arrays(d, backend.name))

        return [value(d) for d in self.sets], [value(d) for d in self.phi]


def chain_of_sets(backend: SetBackend, sets: list[Any], phi: list[Any] | None = None,
                  extras: dict[str, np.ndarray] | None = None) -> Chain:
    """A ``Chain`` of set values of ``backend`` (through its ``to_arrays``)."""
    return Chain(backend.name, [from_backend_arrays(backend.to_arrays(s)) for s in sets],
                 [from_backend_arrays(backend.to_arrays(s)) for s in (phi or [])], dict(extras or {}))


def sets_path(run: str | Path) -> Path:
    """A run folder's sets.npz, or the path itself if it is a file."""
    path = Path(run)
    return path / "sets.npz" if path.is_dir() else path


def read_run(run: str | Path) -> Chain:
    """The chain a ``setreps run`` folder (or its sets.npz) holds: every Lambda_k and Phi_k as
    ``SetData`` classified by its arrays' keys, and the ``EXTRAS`` present."""
    path = sets_path(run)
    if not path.exists():
        raise SetFileError(f"{path}: no such file (expected a run folder of `setreps run` or its sets.npz)")
    with np.load(path, allow_pickle=False) as data:
        if "N" not in data.files or "backend" not in data.files:
            raise SetFileError(f"{path}: not a setreps sets.npz (no 'N' or 'backend' array)")
        N = int(data["N"])

        def group(prefix: str) -> dict[str, np.ndarray]:
            return {key[len(prefix):]: data[key] for key in data.files if key.startswith(prefix)}

        sets = [from_backend_arrays(group(f"k{k}_")) for k in range(N + 1)]
        has_phi = any(key.startswith("phi") for key in data.files)
        phi = [from_backend_arrays(group(f"phi{k}_")) for k in range(N)] if has_phi else []
        extras = {k: np.asarray(data[k], float) for k in EXTRAS if k in data.files}
        return Chain(str(data["backend"]), sets, phi, extras)


def write_sets_npz(chain: Chain, backend: SetBackend, path: str | Path) -> Path:
    """Write ``chain`` as a sets.npz that ``setreps.run.load_sets(backend, path)`` reads: the
    sets go through ``backend.from_arrays`` (which validates them) and ``to_arrays``."""
    sets, phi = chain.values(backend)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    entries: list[tuple[str, np.ndarray]] = [("backend", np.array(backend.name)), ("N", np.array(chain.N))]
    for prefix, values in (("k", sets), ("phi", phi)):
        for k, s in enumerate(values):
            entries += [(f"{prefix}{k}_{key}", v) for key, v in backend.to_arrays(s).items()]
    entries += list(chain.extras.items())
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for key, value in entries:
            with zf.open(f"{key}.npy", "w") as f:
                np.lib.format.write_array(f, np.asarray(value), allow_pickle=False)
    return path


def read_set(data: SetData, backend: SetBackend, where: str, generator_tol: float,
             cleaned: dict[str, CleanReport]) -> SetData:
    """``data`` as read on import: cleaned (``forms.clean``; a report that removed anything is
    put in ``cleaned[where]``) and checked to rebuild as a set value of ``backend``
    (``to_backend_arrays`` and its ``from_arrays``); errors name ``where``."""
    try:
        data, report = clean(data, generator_tol)
        backend.from_arrays(to_backend_arrays(data, backend.name))
    except SetFileError as exc:
        raise type(exc)(f"{where}: {exc}") from exc
    except InputError as exc:  # the backend's own validation of the arrays
        raise SetFileError(f"{where}: the {backend.name} backend refuses the {data.kind}: {exc}") from exc
    if report.generators_dropped or report.rows_dropped:
        cleaned[where] = report
    return data
