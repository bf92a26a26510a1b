"""Malformed ROS messages generated from real ones (mutation fuzzing): every leaf field of a captured message, one
at a time, set to hostile values of its kind (NaN/Inf/huge/negative numbers, empty/garbage/huge strings, JSON text
with each field broken, sequences emptied, halved or lengthened). Nothing is hand-listed per message type.

``value_mutants`` covers the values inside text fields: every number of a JSON document (a scene description,
nested lists included) and every DiagnosticStatus value (the nodes' status records), each set to every hostile
number. Draws are reproducible: ``topic_seed`` mixes a stable hash of the topic with a base seed (FUZZ_SEED_ENV)."""
from __future__ import annotations

import copy
import importlib
import json
import math
import os
import random
import zlib
from collections.abc import Iterator
from typing import Any

from rclpy.serialization import serialize_message

HOSTILE_FLOATS = (math.nan, math.inf, -math.inf, -1.0, 1e30, 0.0)
HOSTILE_INTS = (0, -1, 1, 2**31 - 1, 2**32 - 1, 10**6)
HOSTILE_STRINGS = ("", "nan", "abc", "-1", "1e309", "{", "x" * 5000, "\u00e9\x00")
HOSTILE_JSON = ("abc", None, -1, 1e308, [], {})
#: numbers no measured value may take: not finite, negative, huge, beyond int64 (as JSON numbers and as the text
#: of a status value)
HOSTILE_NUMBERS = (math.nan, math.inf, -math.inf, -1, -1e30, 1e30, 2**63, 10**30, -(2**63) - 1)
HOSTILE_NUMBER_STRINGS = ("nan", "NaN", "inf", "-inf", "-1", "-1e30", "1e30", str(2**63), "99999999999999999999")

#: the environment variable that sets the base seed of the fuzz tests' draws (default 0)
FUZZ_SEED_ENV = "PROBEMDE_FUZZ_SEED"


def base_seed() -> int:
    """The base seed of this run's draws: $PROBEMDE_FUZZ_SEED, else 0."""
    return int(os.environ.get(FUZZ_SEED_ENV, "0"))


def topic_seed(topic: str, base: int) -> int:
    """The seed of one topic's draws: the same in every process (unlike hash(), which Python randomises)."""
    return zlib.crc32(topic.encode()) ^ base


def message_class(type_name: str) -> type:
    """The rclpy message class of 'pkg/msg/Name'."""
    pkg, _, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def _is_message(value: Any) -> bool:
    return hasattr(value, "get_fields_and_field_types")


def _leaves(msg: Any, path: tuple = ()) -> Iterator[tuple[tuple, Any]]:
    """(path, value) of every field to mutate: leaves, and sequences of messages as a whole too."""
    for name in msg.get_fields_and_field_types():
        value = getattr(msg, name)
        if _is_message(value):
            yield from _leaves(value, path + (name,))
        elif isinstance(value, list) and value and _is_message(value[0]):
            yield path + (name,), value
            for i, item in enumerate(value[:4]):
                yield from _leaves(item, path + (name, i))
        else:
            yield path + (name,), value


def _hostile(value: Any) -> list[Any]:
    """Hostile replacements for a field's value, by its kind."""
    if isinstance(value, bool):
        return [not value]
    if isinstance(value, float):
        return list(HOSTILE_FLOATS)
    if isinstance(value, int):
        return list(HOSTILE_INTS)
    if isinstance(value, str):
        out: list[Any] = list(HOSTILE_STRINGS)
        try:
            doc = json.loads(value)
        except ValueError:
            doc = None
        if isinstance(doc, dict):
            out += [json.dumps({**doc, key: bad}) for key in doc for bad in HOSTILE_JSON]
        return out
    items = list(value)
    out = [items[: len(items) // 2], items + items[:1]] if items else [[0.0], [math.nan]]
    if items and isinstance(items[0], float):
        out += [[math.nan] * len(items), [math.inf] * len(items)]
    if items and _is_message(items[0]):
        out += [items * 3]
    return [[]] + out


def _set(msg: Any, path: tuple, value: Any) -> None:
    obj = msg
    for p in path[:-1]:
        obj = obj[p] if isinstance(p, int) else getattr(obj, p)
    setattr(obj, path[-1], value)


def mutants(msg: Any) -> Iterator[Any]:
    """Copies of ``msg`` with one field set to one hostile value each (values the message type refuses skipped)."""
    for path, value in list(_leaves(msg)):
        for bad in _hostile(value):
            m = copy.deepcopy(msg)
            try:
                _set(m, path, bad)
                serialize_message(m)
            except (AssertionError, AttributeError, TypeError, ValueError, OverflowError, SystemError):
                continue                       # the type refuses it (e.g. -1 for a uint): no publisher can send it
            yield m


def sample_mutants(msg: Any, n: int, seed: int = 0) -> list[Any]:
    """At most ``n`` of ``mutants(msg)``, drawn reproducibly."""
    every = list(mutants(msg))
    return every if len(every) <= n else random.Random(seed).sample(every, n)


def _json_leaves(doc: Any, path: tuple = ()) -> Iterator[tuple]:
    """Paths of every number (and other scalar) of a JSON document, inside nested lists and objects too."""
    items = doc.items() if isinstance(doc, dict) else enumerate(doc) if isinstance(doc, list) else None
    if items is None:
        yield path
        return
    for key, value in items:
        yield from _json_leaves(value, path + (key,))


def _with(doc: Any, path: tuple, value: Any) -> Any:
    out = copy.deepcopy(doc)
    obj = out
    for key in path[:-1]:
        obj = obj[key]
    obj[path[-1]] = value
    return out


def value_mutants(msg: Any) -> Iterator[Any]:
    """Copies of ``msg`` with one value inside its text set to one hostile number each: every leaf of a JSON object
    in std_msgs/String ``data`` (HOSTILE_NUMBERS, as JSON: NaN and Infinity as Python's json writes them) and every
    value of every DiagnosticStatus (HOSTILE_NUMBER_STRINGS). Other messages give none."""
    if hasattr(msg, "data") and isinstance(msg.data, str):
        try:
            doc = json.loads(msg.data)
        except ValueError:
            return
        if not isinstance(doc, dict):
            return
        for path in _json_leaves(doc):
            for bad in HOSTILE_NUMBERS:
                m = copy.deepcopy(msg)
                m.data = json.dumps(_with(doc, path, bad))
                yield m
    elif hasattr(msg, "status") and isinstance(msg.status, list):
        for i, status in enumerate(msg.status):
            for j in range(len(status.values)):
                for bad in HOSTILE_NUMBER_STRINGS:
                    m = copy.deepcopy(msg)
                    m.status[i].values[j].value = bad
                    yield m
