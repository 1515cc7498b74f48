"""One way to check a message between processes: every field by its path, every problem a :class:`ProtocolError`.

The links (the status endpoint, the job link, the typed status snapshot) parse JSON and then check what they
got with these functions. Each takes the value and its *path* (``job.batteries[0].confidence``, built with
:func:`at`) and returns the value as the type it promises, or raises :class:`ProtocolError` whose text begins
with the path and says what is wrong: missing or unknown fields, the wrong type (a boolean is not an integer,
an integer is a number), a value out of its range, NaN or an infinity. Nothing here touches a socket.
"""

from __future__ import annotations

import json
import math
from collections.abc import Collection, Iterable, Mapping
from typing import Any

INT64_MIN = -(2**63)
INT64_MAX = 2**63 - 1


class ProtocolError(ValueError):
    """A message that does not follow its protocol; the text says where (the field's path) and how, ``kind``
    which check it failed (``oversized``, ``binary frame``, ``not JSON``, ``not an object``, ``wrong version``,
    ``wrong type``, ``bad field``), for the links that count what they refuse."""

    def __init__(self, detail: str, kind: str = "bad field") -> None:
        super().__init__(detail)
        self.kind = kind


def at(path: str, key: str | int) -> str:
    """The path of ``key`` inside ``path``: ``a.b`` for a field, ``a[3]`` for an item of a list."""
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


def _where(path: str) -> str:
    return path or "the message"


def _refuse_constant(name: str) -> None:
    raise ValueError(f"{name} is not JSON")


def loads(raw: str | bytes) -> Any:
    """Parsed JSON (NaN and infinities refused), or :class:`ProtocolError` beginning ``not JSON``."""
    try:
        return json.loads(raw, parse_constant=_refuse_constant)
    except (ValueError, RecursionError) as exc:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise ProtocolError(f"not JSON: {str(exc)[:200]}", "not JSON") from exc


def envelope(raw: str | bytes, version: int, allowed: Collection[str], *, max_bytes: int | None = None,
             text_only: bool = False) -> dict[str, Any]:
    """A message of the links' common shape: a JSON object with ``"v": version`` and a ``type`` among
    ``allowed``; its fields are left to the caller. Checked in this order, each its ``kind``: ``oversized``
    (more than ``max_bytes`` UTF-8 bytes), ``binary frame`` (bytes where ``text_only``), ``not JSON``,
    ``not an object``, ``wrong version``, ``wrong type``."""
    if max_bytes is not None:
        size = len(raw) if isinstance(raw, bytes) else len(raw.encode("utf-8", "surrogatepass"))
        if size > max_bytes:
            raise ProtocolError(f"message of {size} bytes (at most {max_bytes})", "oversized")
    if text_only and isinstance(raw, bytes):
        raise ProtocolError("messages are JSON text frames", "binary frame")
    msg = loads(raw)
    if not isinstance(msg, dict):
        raise ProtocolError("a message is a JSON object", "not an object")
    if type(msg.get("v")) is not int or msg["v"] != version:
        raise ProtocolError(f"unsupported protocol version {str(msg.get('v'))[:20]!r} (this is {version})",
                            "wrong version")
    kind = msg.get("type")
    if not isinstance(kind, str) or kind not in allowed:
        expected = f"one of {', '.join(allowed)}" if allowed else "nothing"
        raise ProtocolError(f"unexpected message type {str(kind)[:40]!r} (expected {expected})", "wrong type")
    return msg


def obj(value: Any, path: str) -> Mapping[str, Any]:
    """``value`` if it is a JSON object."""
    if not isinstance(value, dict):
        raise ProtocolError(f"{_where(path)} must be an object, not {type(value).__name__}")
    return value


def fields(value: Any, path: str, required: Iterable[str], optional: Iterable[str] = ()) -> Mapping[str, Any]:
    """``value`` if it is an object with every ``required`` key, and no key that is neither required nor
    ``optional`` (all the missing and unknown ones are named at once)."""
    d = obj(value, path)
    need = list(required)
    known = set(need) | set(optional)
    missing = [n for n in need if n not in d]
    extra = sorted(str(k)[:40] for k in d if k not in known)
    problems = [f"missing {', '.join(missing)}"] if missing else []
    problems += [f"unknown {', '.join(extra)}"] if extra else []
    if problems:
        raise ProtocolError(f"{_where(path)}: {'; '.join(problems)}")
    return d


def integer(value: Any, path: str, lo: int = INT64_MIN, hi: int = INT64_MAX) -> int:
    """``value`` if it is a JSON integer (not a boolean, not a float) in [lo, hi]."""
    if type(value) is not int:
        raise ProtocolError(f"{path} must be an integer, not {type(value).__name__}")
    if not lo <= value <= hi:
        raise ProtocolError(f"{path} = {value} is outside [{lo}, {hi}]")
    return value


def number(value: Any, path: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    """``value`` as a float if it is a finite JSON number (an integer counts, a boolean does not) in [lo, hi]."""
    if type(value) not in (int, float):
        raise ProtocolError(f"{path} must be a number, not {type(value).__name__}")
    x = float(value)
    if not math.isfinite(x):
        raise ProtocolError(f"{path} must be finite")
    if not lo <= x <= hi:
        raise ProtocolError(f"{path} = {x} is outside [{lo:g}, {hi:g}]")
    return x


def boolean(value: Any, path: str) -> bool:
    """``value`` if it is ``true`` or ``false``."""
    if type(value) is not bool:
        raise ProtocolError(f"{path} must be true or false, not {type(value).__name__}")
    return value


def text(value: Any, path: str, max_chars: int = 1000, min_chars: int = 0) -> str:
    """``value`` if it is a string of ``min_chars`` to ``max_chars`` characters."""
    if not isinstance(value, str):
        raise ProtocolError(f"{path} must be a string, not {type(value).__name__}")
    if not min_chars <= len(value) <= max_chars:
        need = f"a string of {min_chars} to {max_chars}" if min_chars > 1 else (
            f"a {'non-empty ' if min_chars else ''}string of at most {max_chars}")
        raise ProtocolError(f"{path} must be {need} characters")
    return value


def choice(value: Any, path: str, allowed: Collection[str], what: str = "value") -> str:
    """``value`` if it is one of the strings ``allowed``."""
    if not isinstance(value, str) or value not in allowed:
        raise ProtocolError(f"{path}: unknown {what} {str(value)[:40]!r} (known: {', '.join(allowed)})")
    return value


def array(value: Any, path: str, max_items: int | None = None) -> list[Any] | tuple[Any, ...]:
    """``value`` if it is a list (or a tuple, for data not yet on the wire) of at most ``max_items``."""
    if not isinstance(value, list | tuple):
        raise ProtocolError(f"{path} must be a list, not {type(value).__name__}")
    if max_items is not None and len(value) > max_items:
        raise ProtocolError(f"{path}: {len(value)} items (at most {max_items})")
    return value


def pair(value: Any, path: str, bound: float, *, positive: bool = False) -> tuple[float, float]:
    """``value`` as two finite floats with |·| ≤ ``bound`` (and both > 0 when ``positive``)."""
    if not isinstance(value, list | tuple) or len(value) != 2:
        raise ProtocolError(f"{path} must be a pair of numbers")
    a = number(value[0], path, -bound, bound)
    b = number(value[1], path, -bound, bound)
    if positive and not (a > 0 and b > 0):
        raise ProtocolError(f"{path} = ({a}, {b}) must be > 0")
    return (a, b)
