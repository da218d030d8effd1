"""Safe arithmetic expressions of the reference coordinates, e.g. "0.5*cos(2*pi*y)".

Scenes give initial fields and displacements as text. The text is parsed with Python's
``ast`` and only a whitelist is accepted: numbers, the names x, y (and z on curved surfaces:
reference coordinates), pi, Lx, Ly (the rectangle's size), + - * / ** and parentheses, and the functions
sin cos tan exp log sqrt abs tanh of one argument. Evaluation walks the tree with numpy;
nothing is ever passed to ``eval``. An expression has at most MAX_LENGTH characters and
MAX_DEPTH levels of nesting (checked without recursion before the tree is walked).
"""
from __future__ import annotations

import ast
import math

import numpy as np

FUNCTIONS = {
    "sin": np.sin, "cos": np.cos, "tan": np.tan, "exp": np.exp, "log": np.log,
    "sqrt": np.sqrt, "abs": np.abs, "tanh": np.tanh,
}
VARIABLES = ("x", "y", "z")
CONSTANTS = {"pi": math.pi}
PARAMETERS = ("Lx", "Ly")
MAX_LENGTH = 10_000
MAX_DEPTH = 300   # recursion in _check/_eval stays far below Python's limit of 1000

_BINOPS = {ast.Add: np.add, ast.Sub: np.subtract, ast.Mult: np.multiply,
           ast.Div: np.divide, ast.Pow: np.power}
_UNOPS = {ast.UAdd: np.positive, ast.USub: np.negative}


class ExpressionError(ValueError):
    """Malformed or unsafe expression text."""


def _describe(node) -> str:
    return f"{type(node).__name__.lower()} at column {getattr(node, 'col_offset', 0) + 1}"


def _shown(text: str) -> str:
    return repr(text) if len(text) <= 60 else f"{text[:40]!r}... ({len(text)} characters)"


def _depth(tree) -> int:
    """Nesting depth of an ast, without recursion."""
    deepest, stack = 0, [(tree, 1)]
    while stack:
        node, d = stack.pop()
        deepest = max(deepest, d)
        if d > MAX_DEPTH:
            break
        stack.extend((c, d + 1) for c in ast.iter_child_nodes(node))
    return deepest


class Expression:
    """A parsed, validated expression; call it with arrays x, y (and Lx, Ly)."""

    def __init__(self, text):
        if isinstance(text, (int, float)) and not isinstance(text, bool):
            text = repr(float(text))
        if not isinstance(text, str):
            raise ExpressionError(f"expected a string expression, got {type(text).__name__}")
        if len(text) > MAX_LENGTH:
            raise ExpressionError(f"expression of {len(text)} characters (at most "
                                  f"{MAX_LENGTH})")
        self.text = text
        try:
            tree = ast.parse(text.strip() or "(", mode="eval")
        except SyntaxError as e:
            raise ExpressionError(f"cannot parse {_shown(text)}: {e.msg}") from None
        except (RecursionError, MemoryError, ValueError):
            raise ExpressionError(f"expression {_shown(text)} is nested too deeply (at most "
                                  f"{MAX_DEPTH} levels)") from None
        if _depth(tree) > MAX_DEPTH:
            raise ExpressionError(f"expression {_shown(text)} is nested too deeply (at most "
                                  f"{MAX_DEPTH} levels)")
        self.names: set[str] = set()
        self._check(tree.body)
        self.tree = tree.body

    def _check(self, node):
        if isinstance(node, ast.BinOp):
            if type(node.op) not in _BINOPS:
                raise ExpressionError(f"operator {type(node.op).__name__} is not allowed in "
                                      f"{_shown(self.text)} (allowed: + - * / **)")
            self._check(node.left)
            self._check(node.right)
        elif isinstance(node, ast.UnaryOp):
            if type(node.op) not in _UNOPS:
                raise ExpressionError(f"operator {type(node.op).__name__} is not allowed in "
                                      f"{_shown(self.text)}")
            self._check(node.operand)
        elif isinstance(node, ast.Call):
            if not isinstance(node.func, ast.Name) or node.func.id not in FUNCTIONS:
                name = getattr(node.func, "id", None) or _describe(node.func)
                raise ExpressionError(f"function {name!r} is not allowed in {_shown(self.text)} "
                                      f"(allowed: {' '.join(FUNCTIONS)})")
            if node.keywords or len(node.args) != 1:
                raise ExpressionError(f"{node.func.id}() takes exactly one argument in "
                                      f"{_shown(self.text)}")
            self._check(node.args[0])
        elif isinstance(node, ast.Name):
            allowed = VARIABLES + tuple(CONSTANTS) + PARAMETERS
            if node.id not in allowed:
                raise ExpressionError(f"unknown name {node.id!r} in {_shown(self.text)} "
                                      f"(allowed: {', '.join(allowed)})")
            self.names.add(node.id)
        elif isinstance(node, ast.Constant):
            if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
                raise ExpressionError(f"only real numbers are allowed as constants in "
                                      f"{_shown(self.text)}, not {node.value!r}")
        else:
            raise ExpressionError(f"{_describe(node)} is not allowed in {_shown(self.text)} "
                                  "(numbers, x, y, pi, Lx, Ly, + - * / **, parentheses and "
                                  f"{', '.join(FUNCTIONS)} only)")

    def __call__(self, x, y, Lx=1.0, Ly=1.0, z=0.0):
        env = {"x": np.asarray(x, float), "y": np.asarray(y, float), "z": np.asarray(z, float),
               "Lx": float(Lx), "Ly": float(Ly), **CONSTANTS}
        with np.errstate(all="ignore"):
            val = self._eval(self.tree, env)
        shape = np.broadcast(env["x"], env["y"], env["z"]).shape
        return np.broadcast_to(np.asarray(val, float), shape)

    def _eval(self, node, env):
        if isinstance(node, ast.BinOp):
            return _BINOPS[type(node.op)](self._eval(node.left, env), self._eval(node.right, env))
        if isinstance(node, ast.UnaryOp):
            return _UNOPS[type(node.op)](self._eval(node.operand, env))
        if isinstance(node, ast.Call):
            return FUNCTIONS[node.func.id](self._eval(node.args[0], env))
        if isinstance(node, ast.Name):
            return env[node.id]
        return float(node.value)

    def __repr__(self):
        return f"Expression({_shown(self.text)})"
