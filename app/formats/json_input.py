"""JSON from clients: the one reader of the bodies the service parses itself (profile uploads,
GeoJSON inventories, raw or as a form's file part, in the API process or in a parse process), and
the one refusal of JSON nested too deep, which the API also gives for the bodies FastAPI parses
(app.api.errors).

Python's reader recurses once per level of arrays and objects within each other: ``[`` x 100,000
raised RecursionError (a plain-text 500) where it was not caught.  Caught here, and held to
`MAX_JSON_DEPTH`, far beyond what any body of the contract needs (a GeoJSON feature's coordinates
are 5 levels down) and far below the interpreter's recursion limit, so what is read is safe to
validate, show in an error or write back."""

from __future__ import annotations

import json
from collections.abc import Iterator
from typing import Any

from app.errors import Invalid

MAX_JSON_DEPTH = 64


def too_deep(field: str = "body") -> Invalid:
    return Invalid(
        field, f"JSON nested more than {MAX_JSON_DEPTH} levels deep (arrays and objects within each other)"
    )


def read_json(text: str, field: str = "body") -> Any:
    """The JSON value of ``text``; `Invalid` naming ``field`` when it is not JSON or is nested
    deeper than `MAX_JSON_DEPTH`."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise Invalid(field, f"not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
    except RecursionError:
        raise too_deep(field) from None
    if _deeper_than(value, MAX_JSON_DEPTH):
        raise too_deep(field)
    return value


_CONTAINERS = (list, dict)
_CONTAINER_TYPES = {list, dict}


def _deeper_than(value: Any, limit: int) -> bool:
    """Whether ``value`` has arrays and objects more than ``limit`` levels within each other.
    Depth first with a stack of iterators (memory grows with the depth, not the width); an array
    of plain values (a profile's million elevations) is passed over in one C-level look at its
    element types."""
    if not isinstance(value, _CONTAINERS):
        return False
    top = _inner(value)
    stack = [top] if top is not None else []
    while stack:
        for child in stack[-1]:
            if isinstance(child, _CONTAINERS):
                if len(stack) >= limit:
                    return True
                inner = _inner(child)
                if inner is not None:
                    stack.append(inner)
                    break
        else:
            stack.pop()
    return False


def _inner(node: list[Any] | dict[str, Any]) -> Iterator[Any] | None:
    """An iterator over the node's children, or None when none of them is an array or object."""
    children = node.values() if isinstance(node, dict) else node
    if not set(map(type, children)) & _CONTAINER_TYPES:  # json.loads makes no subclasses
        return None
    return iter(children)
