"""Numbers in configs: TOML numbers or strings with pi (\"-7pi/30\", \"5*pi/8\", \"1e-3\"),
and rectangular arrays of them."""

from __future__ import annotations

import ast
import math
import operator
import re

import numpy as np

from .errors import ConfigError

_BINOPS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul, ast.Div: operator.truediv}


def _eval_expr(node):
    if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and not isinstance(node.value, bool):
        return float(node.value)
    if isinstance(node, ast.Name) and node.id == "pi":
        return math.pi
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        v = _eval_expr(node.operand)
        return -v if isinstance(node.op, ast.USub) else v
    if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
        return _BINOPS[type(node.op)](_eval_expr(node.left), _eval_expr(node.right))
    raise ValueError


def parse_number(value, field: str) -> float:
    """A finite float from a TOML number or a string such as "-7pi/30"."""
    if isinstance(value, bool):
        raise ConfigError(f"{field} = {value!r} is a boolean; expected a number")
    if isinstance(value, (int, float)):
        x = float(value)
    elif isinstance(value, str):
        text = value.strip().replace("π", "pi")
        # "7pi" -> "7*pi"
        text = re.sub(r"(\d)\s*pi", r"\1*pi", text)
        try:
            x = _eval_expr(ast.parse(text, mode="eval").body)
        except (SyntaxError, ValueError, ZeroDivisionError):
            raise ConfigError(
                f"{field} = {value!r} is not a number; write a number or an expression of pi such as \"-7pi/30\""
            ) from None
    else:
        raise ConfigError(f"{field} = {value!r} is not a number")
    if not math.isfinite(x):
        raise ConfigError(f"{field} = {value!r} is not finite; expected a finite number")
    return x


def parse_array(value, field: str) -> np.ndarray:
    """A float array from a number, a pi expression or nested lists of them (rectangular)."""
    if isinstance(value, (list, tuple)):
        items = [parse_array(v, f"{field}[{k + 1}]") for k, v in enumerate(value)]
        shapes = {it.shape for it in items}
        if len(shapes) > 1:
            raise ConfigError(f"{field} is a ragged array (rows of different lengths); expected a rectangular array")
        return np.array(items, dtype=float) if items else np.zeros((0,))
    return np.asarray(parse_number(value, field))


def _shape_str(shape):
    return "(" + ", ".join(str(s) for s in shape) + ")"
