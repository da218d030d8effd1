"""Values back to TOML text, for messages and for --set: what the user typed (``true``,
``{ value = 0.1 }``, ``"upper"``), never Python's spelling (``True``, ``{'value': 0.1}``), and
long inputs abbreviated so that an error stays one readable line."""
from __future__ import annotations

import datetime
import difflib
import math

MAX_SHOWN = 80      # characters of a value shown in a message
MAX_DEPTH = 50      # nesting depth written out in full


def _string(s: str) -> str:
    out = ['"']
    for ch in s:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ch == "\n":
            out.append("\\n")
        elif ch == "\t":
            out.append("\\t")
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)


def _key(k: str) -> str:
    bare = k and all(c.isalnum() or c in "-_" for c in k) and k.isascii()
    return k if bare else _string(k)


def toml_value(v, depth: int = 0) -> str:
    """A Python value (as tomllib returns it) as TOML text."""
    if depth > MAX_DEPTH:
        return "..."
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v) if abs(v) < 10 ** 30 else f"{str(v)[:12]}...({len(str(abs(v)))} digits)"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, (datetime.datetime, datetime.date, datetime.time)):
        return v.isoformat()
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x, depth + 1) for x in v) + "]"
    if isinstance(v, dict):
        if not v:
            return "{}"
        return "{ " + ", ".join(f"{_key(str(k))} = {toml_value(x, depth + 1)}"
                                for k, x in v.items()) + " }"
    return _string(str(v))


def abbreviate(text: str, limit: int = MAX_SHOWN) -> str:
    if len(text) <= limit:
        return text
    return f"{text[: limit - 20]}... ({len(text)} characters)"


def show(v) -> str:
    """A value for a message: TOML spelling, at most about MAX_SHOWN characters."""
    return abbreviate(toml_value(v))


def suggest(name: str, options) -> str:
    """"; did you mean 'x'?" for the closest of ``options`` to a mistyped ``name``, or ""."""
    close = difflib.get_close_matches(name, list(options), n=1)
    return f"; did you mean {close[0]!r}?" if close else ""
