"""Whitelist parser: expression strings from study files to sympy expressions.

Strings are parsed with Python's ``ast`` in ``eval`` mode and translated node by node. Only
numbers, the declared names, the constants ``pi`` and ``e``, the operators ``+ - * / **`` and
calls of the functions in ``FUNCTIONS`` by bare name are accepted. Nothing is evaluated by
``eval`` or ``sympify``, so a study file cannot run code: ``__import__('os')``, attribute
access, subscripts, keywords and lambdas are all an ``ExpressionError``.
"""

from __future__ import annotations

import ast
import math
from typing import Mapping

import sympy as sp

from .errors import ExpressionError

#: The elementary functions an expression may call (each has an interval version in
#: ``setreps.interval.FUNCTIONS``).
FUNCTIONS: dict[str, sp.Function] = {
    "sin": sp.sin,
    "cos": sp.cos,
    "tan": sp.tan,
    "exp": sp.exp,
    "log": sp.log,
    "sqrt": sp.sqrt,
    "abs": sp.Abs,
    "atan": sp.atan,
    "tanh": sp.tanh,
    "sinh": sp.sinh,
    "cosh": sp.cosh,
}
CONSTANTS: dict[str, sp.Expr] = {"pi": sp.pi, "e": sp.E}
MAX_LENGTH = 10_000
MAX_DEPTH = 100
#: Largest |exponent| of a power of a number (sympy evaluates 9**9**9 exactly: it would hang).
MAX_EXPONENT = 1024
#: Largest size in bits of an exact rational a power of numbers may produce.
MAX_POWER_BITS = 100_000


def number_to_sympy(value: float | int) -> sp.Expr:
    """A number from a TOML file as the exact decimal it was written as (0.01 -> 1/100)."""
    if isinstance(value, bool):
        raise ExpressionError(f"expected a number, got the boolean {value}")
    if isinstance(value, int):
        return sp.Integer(value)
    if not math.isfinite(value):
        raise ExpressionError(f"expected a finite number, got {value}")
    return sp.Rational(repr(float(value)))


def parse_expression(text: str | float, names: Mapping[str, sp.Expr], *, where: str = "expression") -> sp.Expr:
    """Parse ``text`` into a sympy expression over ``names`` (symbols or numbers).

    ``where`` names the place in the study file for the error message.
    """
    if isinstance(text, bool) or not isinstance(text, (str, int, float)):
        raise ExpressionError(f"{where}: expected an expression string or a number, got {type(text).__name__}")
    if not isinstance(text, str):
        try:
            return number_to_sympy(text)
        except ExpressionError as exc:
            raise ExpressionError(f"{where}: {exc}") from None
    if len(text) > MAX_LENGTH:
        raise ExpressionError(f"{where}: expression longer than {MAX_LENGTH} characters")
    text = text.strip()  # leading blanks would be an IndentationError; columns count from here
    try:
        tree = ast.parse(text, mode="eval")
    except SyntaxError as exc:
        raise ExpressionError(f"{where}: cannot parse {text!r}: {exc.msg}") from None
    except (RecursionError, MemoryError):  # e.g. 9000 unary minus signs overflow the parser
        raise ExpressionError(f"{where}: expression nested too deeply ({len(text)} characters)") from None
    clash = set(names) & (set(FUNCTIONS) | set(CONSTANTS))
    if clash:
        raise ExpressionError(f"{where}: the names {sorted(clash)} are reserved")
    return _Translator(names, where, text).visit(tree.body, 0)


def _short(value: sp.Expr) -> str:
    try:
        text = str(value)
    except ValueError:  # an integer beyond Python's str() digit limit
        return "(a huge number)"
    return text if len(text) <= 60 else text[:57] + "..."


class _Translator:
    _BINOPS = {
        ast.Add: lambda a, b: a + b,
        ast.Sub: lambda a, b: a - b,
        ast.Mult: lambda a, b: a * b,
        ast.Div: lambda a, b: a / b,
        ast.Pow: lambda a, b: a**b,
    }

    def __init__(self, names: Mapping[str, sp.Expr], where: str, text: str) -> None:
        self.names = names
        self.where = where
        self.text = text

    def fail(self, node: ast.AST, what: str) -> ExpressionError:
        col = getattr(node, "col_offset", 0)
        return ExpressionError(f"{self.where}: {what} at column {col + 1} of {self.text!r}")

    def visit(self, node: ast.AST, depth: int) -> sp.Expr:
        value = self._visit(node, depth)
        # sympy folds constants: log(0) = zoo, 0**-1 = zoo, sqrt(-1) = I, (-1)**(1/3) complex
        if value.has(sp.zoo, sp.nan, sp.oo, sp.S.NegativeInfinity) or (
                value.is_number and value.is_extended_real is False):
            raise self.fail(node, f"the value {_short(value)} is not a finite real number")
        return value

    def _check_power(self, node: ast.AST, base: sp.Expr, expo: sp.Expr) -> None:
        """Refuse powers of numbers that sympy would evaluate into giant exact numbers."""
        if not (base.is_number and expo.is_number):
            return
        if abs(expo) > MAX_EXPONENT:
            raise self.fail(node, f"exponent {expo} of a number exceeds {MAX_EXPONENT} in magnitude")
        if base.is_Rational and expo.is_Rational and base != 0:
            bits = abs(expo) * max(abs(base.p).bit_length(), abs(base.q).bit_length())
            if bits > MAX_POWER_BITS:
                raise self.fail(node, f"a power of a number with about {int(bits)} bits is too large to evaluate")

    def _visit(self, node: ast.AST, depth: int) -> sp.Expr:
        if depth > MAX_DEPTH:
            raise self.fail(node, "expression nested too deeply")
        if isinstance(node, ast.Constant):
            if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
                raise self.fail(node, f"literal {node.value!r} is not a number")
            if isinstance(node.value, float) and not math.isfinite(node.value):
                raise self.fail(node, "a literal that is not a finite number")
            return number_to_sympy(node.value)
        if isinstance(node, ast.Name):
            if node.id in self.names:
                return self.names[node.id]
            if node.id in CONSTANTS:
                return CONSTANTS[node.id]
            raise self.fail(node, f"unknown name {node.id!r}")
        if isinstance(node, ast.BinOp):
            op = self._BINOPS.get(type(node.op))
            if op is None:
                raise self.fail(node, f"operator {type(node.op).__name__} is not allowed")
            left = self.visit(node.left, depth + 1)
            right = self.visit(node.right, depth + 1)
            if isinstance(node.op, ast.Div) and right == 0:
                raise self.fail(node, "division by zero")
            if isinstance(node.op, ast.Pow):
                self._check_power(node, left, right)
            return op(left, right)
        if isinstance(node, ast.UnaryOp):
            operand = self.visit(node.operand, depth + 1)
            if isinstance(node.op, ast.USub):
                return -operand
            if isinstance(node.op, ast.UAdd):
                return operand
            raise self.fail(node, f"operator {type(node.op).__name__} is not allowed")
        if isinstance(node, ast.Call):
            if not isinstance(node.func, ast.Name) or node.func.id not in FUNCTIONS:
                # the called text itself (e.g. __import__('os').getpid), not only its node type
                name = ast.get_source_segment(self.text, node.func) or type(node.func).__name__
                raise self.fail(node, f"call of {name[:60]!r} is not allowed (allowed: {sorted(FUNCTIONS)})")
            if node.keywords or len(node.args) != 1:
                raise self.fail(node, f"{node.func.id} takes exactly one positional argument")
            return FUNCTIONS[node.func.id](self.visit(node.args[0], depth + 1))
        raise self.fail(node, f"{type(node).__name__} is not allowed")
