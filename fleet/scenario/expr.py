"""Numbers written as small expressions (``pi/2``, ``sqrt(32)``), since the paper states its
constants that way.

The evaluator is bounded before it starts (text length, syntax-tree depth and size) and checks
every intermediate result (a real, finite float), so no input reaches a RecursionError, a
MemoryError, a complex number or a huge integer: each failure is an `ExpressionError` whose
text says what is wrong.
"""

from __future__ import annotations

import ast
import math
import operator
from collections.abc import Callable
from typing import Any

MAX_CHARS = 200
MAX_DEPTH = 40
MAX_NODES = 100

NAMES = {"pi": math.pi, "e": math.e}
FUNCS: dict[str, Callable[[float], float]] = {
    "sqrt": math.sqrt, "sin": math.sin, "cos": math.cos, "tan": math.tan,
    "radians": math.radians, "degrees": math.degrees, "exp": math.exp, "log": math.log,
}
_BINOPS: dict[type[ast.operator], Callable[[float, float], Any]] = {
    ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul,
    ast.Div: operator.truediv, ast.Pow: operator.pow,
}
ALLOWED = (f"numbers, + - * / **, {', '.join(NAMES)}, "
           f"{', '.join(f'{f}()' for f in FUNCS)}")


class ExpressionError(ValueError):
    """An expression that is not a real, finite number; the text says why."""


def _real(value: Any, what: str) -> float:
    # float ** float gives a complex number for a negative base: refuse it, never carry it on.
    if isinstance(value, complex) or not isinstance(value, (int, float)):
        raise ExpressionError(f"{what} is not a real number")
    result = float(value)
    if not math.isfinite(result):
        raise ExpressionError(f"{what} is not finite")
    return result


def _shape(tree: ast.AST) -> None:
    """Refuse a tree too deep or too large before evaluating any of it (iteratively: the
    check itself must not recurse on a hostile input)."""
    stack: list[tuple[ast.AST, int]] = [(tree, 1)]
    count = 0
    while stack:
        node, depth = stack.pop()
        count += 1
        if count > MAX_NODES:
            raise ExpressionError(f"too long: more than {MAX_NODES} terms")
        if depth > MAX_DEPTH:
            raise ExpressionError(f"nested too deeply: more than {MAX_DEPTH} levels")
        stack.extend((child, depth + 1) for child in ast.iter_child_nodes(node))


def _eval(node: ast.AST) -> float:
    if isinstance(node, ast.Constant) and type(node.value) in (int, float):
        return _real(node.value, f"the constant {node.value!r}")
    if isinstance(node, ast.Name):
        if node.id in NAMES:
            return NAMES[node.id]
        raise ExpressionError(f"unknown name {node.id!r}; allowed: {ALLOWED}")
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        value = _eval(node.operand)
        return -value if isinstance(node.op, ast.USub) else value
    if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
        left, right = _eval(node.left), _eval(node.right)
        try:
            result = _BINOPS[type(node.op)](left, right)
        except ZeroDivisionError:
            raise ExpressionError("division by zero") from None
        except OverflowError:
            raise ExpressionError("the result overflows a float") from None
        return _real(result, "the result")
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
        name = node.func.id
        if name not in FUNCS:
            raise ExpressionError(f"unknown function {name!r}; allowed: {ALLOWED}")
        if len(node.args) != 1 or node.keywords:
            raise ExpressionError(f"{name}() takes exactly one argument")
        argument = _eval(node.args[0])
        try:
            return _real(FUNCS[name](argument), f"{name}({argument:g})")
        except OverflowError:
            raise ExpressionError(f"{name}({argument:g}) overflows a float") from None
        except ValueError:
            raise ExpressionError(f"{name}({argument:g}) is not defined (math domain)") \
                from None
    raise ExpressionError(f"only {ALLOWED} are allowed")


def evaluate(text: str) -> float:
    """The value of an expression such as ``pi/2`` or ``sqrt(32)``; ExpressionError if it
    is not one, or not a real finite number."""
    if len(text) > MAX_CHARS:
        raise ExpressionError(f"too long: {len(text)} characters, at most {MAX_CHARS}")
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except (SyntaxError, ValueError, RecursionError, MemoryError) as exc:
        reason = exc.msg if isinstance(exc, SyntaxError) else type(exc).__name__
        raise ExpressionError(f"not an expression ({reason})") from None
    _shape(tree)
    return _eval(tree.body)


def parse_number(value: Any) -> float:
    """A YAML number, or a string expression such as 'pi/2' or 'sqrt(2)'; ValueError (an
    ExpressionError for a string) otherwise."""
    if isinstance(value, bool):
        raise ExpressionError(f"expected a number, got {value!r}")
    if isinstance(value, (int, float)):
        try:
            return _real(value, repr(value))
        except ExpressionError:
            raise ExpressionError(f"must be finite, got {value!r}") from None
    if isinstance(value, str):
        try:
            return evaluate(value)
        except ExpressionError as exc:
            raise ExpressionError(f"cannot read {shorten(value)} as a number: {exc}") from None
    raise ExpressionError(f"expected a number, got {shorten(value)}")


def shorten(value: Any, limit: int = 60) -> str:
    """repr(value), cut to `limit` characters: an error line quotes a prefix, never a whole
    hostile value."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} chars)"
