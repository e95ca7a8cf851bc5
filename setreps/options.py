"""Choices declared once, checked by one validator.

A backend declares each option as an ``Option`` (its default and the values it accepts) in its
``options`` table; ``SetBackend.__init__`` checks every value with ``Option.check``. Choices
that are not backend options (the controller's relaxation, a disturbance mode) go through
``one_of``. Either way a bad value is a ``StudyFileError`` that names the owner, the option,
the value and what is accepted.
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Mapping

from .errors import StudyFileError


def one_of(what: str, value: Any, choices: Iterable[Any]) -> Any:
    """``value`` if it is one of ``choices``, else a StudyFileError naming ``what``."""
    allowed = list(choices)
    if isinstance(value, bool) or value not in allowed:  # True == 1 would pass `in`
        raise StudyFileError(f"{what} {value!r}: expected one of {allowed}")
    return value


@dataclass(frozen=True)
class Option:
    """One option: its default and what it accepts.

    A value is accepted if it is one of ``choices``, or a number of type ``number`` (``int``
    or ``float``; an ``int`` is a float too, a bool never a number) in the interval from
    ``low`` to ``high`` (either end open with ``low_open`` / ``high_open``; None: unbounded),
    or passes ``accepts`` (a predicate for the values neither describes, e.g. a list of
    offsets; ``accepts_text`` says in words what it accepts). The default is accepted too.
    """

    default: Any
    choices: tuple[Any, ...] = ()
    number: type | None = None
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    accepts: Callable[[Any], bool] | None = None
    accepts_text: str = ""

    def _is_number(self, value: Any) -> bool:
        if self.number is None or isinstance(value, bool) or not isinstance(value, numbers.Real):
            return False
        if self.number is int and not isinstance(value, numbers.Integral):
            return False
        v = float(value)
        if self.low is not None and (v < self.low or (self.low_open and v == self.low)):
            return False
        return not (self.high is not None and (v > self.high or (self.high_open and v == self.high)))

    def accepted(self, value: Any) -> bool:
        if any(value is c or (not isinstance(value, bool) and _equal(value, c)) for c in self.choices):
            return True
        if self._is_number(value):
            return True
        if self.accepts is not None and self.accepts(value):
            return True
        return value is self.default or (not isinstance(value, bool) and _equal(value, self.default))

    def describe(self) -> str:
        """What the option accepts, in words."""
        parts = []
        if self.number is not None:
            kind = "an integer" if self.number is int else "a number"
            lo = "" if self.low is None else f"{'>' if self.low_open else '>='} {self.low:g}"
            hi = "" if self.high is None else f"{'<' if self.high_open else '<='} {self.high:g}"
            parts.append(" ".join(p for p in (kind, lo, "and" if lo and hi else "", hi) if p))
        if self.choices:
            parts.append(f"one of {list(self.choices)}")
        if self.accepts_text:
            parts.append(self.accepts_text)
        return " or ".join(parts) or f"the default {self.default!r}"

    def check(self, owner: str, name: str, value: Any) -> Any:
        """``value`` if accepted, else a StudyFileError naming owner, option and value."""
        if not self.accepted(value):
            raise StudyFileError(f"{owner} option {name} = {value!r}: expected {self.describe()}")
        return value


def _equal(a: Any, b: Any) -> bool:
    try:
        return bool(a == b)
    except (TypeError, ValueError):  # arrays compare elementwise
        return False


def _anything(_: Any) -> bool:
    return True


def declared(options: Mapping[str, Any]) -> dict[str, Option]:
    """An options table with every entry an ``Option``: a bare default declares an option
    that accepts any value (the backend checks it itself)."""
    return {k: v if isinstance(v, Option) else Option(v, accepts=_anything, accepts_text="any value")
            for k, v in options.items()}


def defaults(options: Mapping[str, Any]) -> dict[str, Any]:
    """name -> default of an options table."""
    return {k: o.default for k, o in declared(options).items()}


def checked(owner: str, options: Mapping[str, Any], values: Mapping[str, Any]) -> dict[str, Any]:
    """The defaults of ``options`` updated by ``values``, every value checked; an unknown name
    is an error naming the known ones."""
    table = declared(options)
    unknown = set(values) - set(table)
    if unknown:
        raise StudyFileError(f"{owner}: unknown option(s) {sorted(unknown)}; known: {sorted(table)}")
    return {k: (table[k].check(owner, k, values[k]) if k in values else table[k].default) for k in table}
