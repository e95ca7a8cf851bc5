"""Find set backends: through the ``setreps.backends`` entry-point group, or passed directly.

A third-party package declares, in its ``pyproject.toml``::

    [project.entry-points."setreps.backends"]
    my_sets = "my_package.module:MyBackend"

and ``setreps run STUDY --backend my_sets`` finds it with no change to setreps.
"""

from __future__ import annotations

from importlib.metadata import EntryPoint, entry_points
from typing import Any

from .backend import SetBackend, check_contract, check_tags, overridden_operators
from .errors import BackendLoadError, ContractError, UnknownBackendError
from .options import declared

GROUP = "setreps.backends"


def registered() -> dict[str, EntryPoint]:
    """Entry points of the group, by name (not imported yet)."""
    return {ep.name: ep for ep in entry_points(group=GROUP)}


def load_class(name: str) -> type[SetBackend]:
    eps = registered()
    if name not in eps:
        raise UnknownBackendError(
            f"unknown backend {name!r}; registered: {sorted(eps) or 'none'} "
            f"(entry-point group {GROUP!r})")
    try:
        cls = eps[name].load()
    except Exception as exc:  # an import error in a plugin must not look like a missing name
        raise BackendLoadError(f"backend {name!r} ({eps[name].value}) failed to import: {exc!r}") from exc
    if not (isinstance(cls, type) and issubclass(cls, SetBackend)):
        raise ContractError(f"entry point {name!r} -> {eps[name].value} is not a SetBackend subclass")
    return cls


def get_backend(backend: str | SetBackend | type[SetBackend], **options: Any) -> SetBackend:
    """A checked backend instance from a registered name, a class or an instance.

    ``options`` go to the constructor (for an instance they must be empty).
    """
    if isinstance(backend, SetBackend):
        if options:
            raise ContractError("options cannot be applied to a backend instance; pass the class or name")
        return check_contract(backend)
    cls = backend if isinstance(backend, type) else load_class(str(backend))
    if not issubclass(cls, SetBackend):
        raise ContractError(f"{cls!r} is not a SetBackend subclass")
    return check_contract(cls(**options))


def accepted_options(cls: type[SetBackend], shared: dict[str, Any], own: dict[str, Any]) -> dict[str, Any]:
    """Options for ``cls``: the shared ones it declares (e.g. epsilon, order from a study's
    [backward] table), overridden by its own table."""
    picked = {k: v for k, v in shared.items() if k in cls.SHARED_OPTIONS and k in cls.options}
    return {**picked, **own}


def describe_all() -> list[dict[str, Any]]:
    """One entry per registered backend: its tags and its options (each one's default and what
    it accepts, ``Option.describe``), or the error that stops it from loading."""
    out: list[dict[str, Any]] = []
    for name, ep in sorted(registered().items()):
        try:
            cls = load_class(name)
        except (BackendLoadError, ContractError) as exc:
            out.append({"name": name, "target": ep.value, "error": str(exc)})
            continue
        entry = {"name": name, "target": ep.value, "description": cls.description,
                 "tags": {op: getattr(t, "value", t) for op, t in getattr(cls, "tags", {}).items()},
                 "options": {k: {"default": o.default, "accepts": o.describe()}
                             for k, o in declared(cls.options).items()}}
        try:
            check_tags(name, getattr(cls, "tags", None), overridden_operators(cls))
        except ContractError as exc:
            entry["contract_error"] = str(exc)
        out.append(entry)
    return out
