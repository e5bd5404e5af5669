"""Exact JSON round trips for metadata: tuples, sets and non-string keys included.

Plain JSON turns tuples into lists and integer keys into strings, so a simulator's
hashable ground-truth state (a tuple, a frozenset) would not come back equal. This codec
writes those as one-key tagged objects (``{"$tuple": [...]}``, ``{"$frozenset": [...]}``,
``{"$set": [...]}``, ``{"$dict": [[key, value], ...]}``) and reads them back as the same
types. Strings, booleans, ``None``, ints, finite floats, lists and string-keyed dicts are
written as themselves. NumPy scalars are written as the equal Python number. Anything
else (arrays, NaN/inf, arbitrary objects) is refused with the path of the offending value.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from bop_core.errors import InputFormatError

TAGS = ("$tuple", "$set", "$frozenset", "$dict")


class UnencodableValueError(InputFormatError):
    """A value has no exact JSON form; ``path`` locates it (``metadata['a'][0]``)."""

    def __init__(self, path: str, reason: str):
        self.path = path
        self.reason = reason
        super().__init__(f"{path}: {reason}")


def _canonical(encoded: Any) -> str:
    return json.dumps(encoded, sort_keys=True, allow_nan=False)


def encode_value(value: Any, path: str = "value") -> Any:
    """The JSON-compatible form of ``value``; :class:`UnencodableValueError` if none."""
    if value is None or isinstance(value, bool | str):
        return value
    if isinstance(value, np.generic):
        if isinstance(value, np.bool_ | np.integer | np.floating):
            return encode_value(value.item(), path)
        raise UnencodableValueError(path, f"numpy scalar of dtype {value.dtype} has no JSON form")
    if isinstance(value, int):
        return value
    if isinstance(value, float):
        if not math.isfinite(value):
            raise UnencodableValueError(path, f"non-finite number {value}")
        return value
    if isinstance(value, list):
        return [encode_value(v, f"{path}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, tuple):
        return {"$tuple": [encode_value(v, f"{path}[{i}]") for i, v in enumerate(value)]}
    if isinstance(value, set | frozenset):
        tag = "$frozenset" if isinstance(value, frozenset) else "$set"
        items = [encode_value(v, f"{path}{{item}}") for v in value]
        return {tag: sorted(items, key=_canonical)}
    if isinstance(value, dict):
        plain = all(isinstance(k, str) and not k.startswith("$") for k in value)
        if plain:
            return {k: encode_value(v, f"{path}[{k!r}]") for k, v in value.items()}
        return {"$dict": [[encode_value(k, f"{path}{{key {k!r}}}"),
                           encode_value(v, f"{path}[{k!r}]")] for k, v in value.items()]}
    if isinstance(value, np.ndarray):
        raise UnencodableValueError(path, f"array of shape {value.shape}; store arrays as "
                                          "observations, not metadata")
    raise UnencodableValueError(path, f"{type(value).__name__} has no JSON form; use str, "
                                      "number, bool, None, list, tuple, set or dict")


def _hashable(value: Any, path: str) -> Any:
    try:
        hash(value)
    except TypeError:
        raise UnencodableValueError(path, f"{type(value).__name__} used as a set item or "
                                          "dict key is not hashable") from None
    return value


def decode_value(data: Any, path: str = "value") -> Any:
    """Inverse of :func:`encode_value`; :class:`UnencodableValueError` on a bad tag."""
    if isinstance(data, list):
        return [decode_value(v, f"{path}[{i}]") for i, v in enumerate(data)]
    if not isinstance(data, dict):
        return data
    if len(data) == 1:
        (tag, body), = data.items()
        if tag in TAGS:
            if not isinstance(body, list):
                raise UnencodableValueError(path, f"{tag} must hold a list")
            items = [decode_value(v, f"{path}[{i}]") for i, v in enumerate(body)]
            if tag == "$tuple":
                return tuple(items)
            if tag in ("$set", "$frozenset"):
                hashed = [_hashable(v, f"{path}[{i}]") for i, v in enumerate(items)]
                return frozenset(hashed) if tag == "$frozenset" else set(hashed)
            result = {}
            for i, pair in enumerate(items):
                if not isinstance(pair, list) or len(pair) != 2:
                    raise UnencodableValueError(f"{path}[{i}]",
                                                "$dict entries must be [key, value]")
                result[_hashable(pair[0], f"{path}[{i}][0]")] = pair[1]
            return result
    return {k: decode_value(v, f"{path}[{k!r}]") for k, v in data.items()}
