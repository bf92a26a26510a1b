"""The exact length of one CDR-serialized ROS 2 message, walked from its ros2msg definition.

Why: ``rclpy.serialization.serialize_message`` (rmw_fastrtps, Jazzy) returns a buffer sized by
Fast-CDR's *estimate*, so it ends with a few bytes of uninitialised memory that DDS never sends.
Strict readers (rosbags) reject such messages, so the writer cuts each message to the length its
type says, which is exactly what a normal publish puts on the wire. The walk also catches bytes
that do not fit the declared type at all.
"""
from __future__ import annotations

import re
import struct
from dataclasses import dataclass

from .bag_errors import BagError
from .msgdef import DELIMITER, definition_types, normalize_type_name

_SIZES = {"bool": 1, "byte": 1, "char": 1, "int8": 1, "uint8": 1, "int16": 2, "uint16": 2, "int32": 4,
          "uint32": 4, "float32": 4, "int64": 8, "uint64": 8, "float64": 8}
_FIELD = re.compile(r"^([a-zA-Z0-9_/]+)(?:<=\d+)?(\[(<=)?(\d*)\])?\s+[a-zA-Z0-9_]+(\s*=)?")


class Unsupported(Exception):
    """A definition this walker does not handle (wstring, unknown encapsulation): leave the bytes as they are."""


@dataclass(frozen=True)
class Field:
    """One field: its element type, and whether it is a scalar, a fixed array (count) or a sequence."""

    base: str
    kind: str          # "scalar" | "array" | "sequence"
    count: int = 0


@dataclass
class Layout:
    """Fields per type ('pkg/msg/Type'), which types are fixed-size ("plain"), and cached plain sizes."""

    types: dict[str, list[Field]]
    plain: frozenset[str]
    deltas: dict[tuple[str, int], int]


def _plain_types(types: dict[str, list[Field]]) -> frozenset[str]:
    plain: set[str] = set()
    changed = True
    while changed:                     # fixed point: plain = only primitives and plain types, no sequences
        changed = False
        for name, fields in types.items():
            if name not in plain and all(
                    f.kind != "sequence" and (f.base in _SIZES or f.base in plain) for f in fields):
                plain.add(name)
                changed = True
    return frozenset(plain)


def parse_definition(definition: str, type_name: str) -> Layout:
    """Fields of every type in a ``ros2msg`` definition text, keyed by 'pkg/msg/Type'."""
    names = definition_types(definition, type_name)
    blocks = definition.split("\n" + DELIMITER)
    types: dict[str, list[Field]] = {}
    for k, (name, block) in enumerate(zip(names, blocks)):
        body = block if k == 0 else block.split("\n", 1)[1] if "\n" in block else ""
        pkg = name.split("/")[0]
        fields = []
        for raw in body.splitlines():
            line = raw.split("#", 1)[0].strip()
            if not line:
                continue
            m = _FIELD.match(line)
            if not m:
                raise BagError(f"cannot parse line '{raw.strip()}' of the definition of {name}")
            if m.group(5):                      # a constant, not a field
                continue
            base = m.group(1)
            if base not in _SIZES and base not in ("string", "wstring"):
                base = normalize_type_name(base if "/" in base else f"{pkg}/{base}")
            if m.group(2) is None:
                fields.append(Field(base, "scalar"))
            elif m.group(3) or m.group(4) == "":
                fields.append(Field(base, "sequence"))
            else:
                fields.append(Field(base, "array", int(m.group(4))))
        # an empty message is sent as one uint8 (rosidl's structure_needs_at_least_one_member)
        types[name] = fields or [Field("uint8", "scalar")]
    return Layout(types, _plain_types(types), {})


class _Walker:
    def __init__(self, layout: Layout, buf: memoryview, little: bool) -> None:
        self.layout, self.types, self.buf, self.n = layout, layout.types, buf, len(buf)
        self.u32 = struct.Struct("<I" if little else ">I")

    def _need(self, pos: int) -> int:
        if pos > self.n:
            raise ValueError("data ends early")
        return pos

    def _count(self, pos: int) -> tuple[int, int]:
        pos = (pos + 3) & ~3
        self._need(pos + 4)
        return self.u32.unpack_from(self.buf, pos)[0], pos + 4

    def elements(self, base: str, count: int, pos: int) -> int:
        size = _SIZES.get(base)
        if size is not None:                    # primitives: one alignment, then a block
            if count == 0:
                return pos
            pos = (pos + size - 1) & ~(size - 1)
            return self._need(pos + size * count)
        if base in self.layout.plain and count:
            # a fixed-size struct's extent depends only on its start offset modulo 8 (max alignment)
            first = self._plain(base, pos)
            if (pos + first) % 8 == pos % 8:    # every element then starts alike: one block
                return self._need(pos + first * count)
        for _ in range(count):
            pos = self.one(base, pos)
        return pos

    def _plain(self, base: str, pos: int) -> int:
        key = (base, pos % 8)
        delta = self.layout.deltas.get(key)
        if delta is None:
            delta = self._fields(base, pos) - pos
            self.layout.deltas[key] = delta
        return delta

    def one(self, base: str, pos: int) -> int:
        if base in _SIZES:
            return self.elements(base, 1, pos)
        if base == "string":
            length, pos = self._count(pos)
            return self._need(pos + length)
        if base == "wstring":
            raise Unsupported(base)
        if base in self.layout.plain:
            return self._need(pos + self._plain(base, pos))
        return self._fields(base, pos)

    def _fields(self, base: str, pos: int) -> int:
        fields = self.types.get(base)
        if fields is None:
            raise BagError(f"the definition lacks nested type {base}")
        for f in fields:
            if f.kind == "scalar":
                pos = self.one(f.base, pos)
            elif f.kind == "array":
                pos = self.elements(f.base, f.count, pos)
            else:
                count, pos = self._count(pos)
                pos = self.elements(f.base, count, pos)
        return pos


def cdr_length(layout: Layout, type_name: str, data: bytes) -> int:
    """Bytes (with the 4-byte encapsulation header) that one message of ``type_name`` occupies in ``data``.

    Raises ValueError if ``data`` is too short for the type, Unsupported for encodings other than
    plain little/big-endian CDR (what ROS 2 uses) or wstring fields.
    """
    if len(data) < 4 or data[0] != 0 or data[1] not in (0, 1):
        raise Unsupported("encapsulation")
    walker = _Walker(layout, memoryview(data)[4:], little=data[1] == 1)
    return 4 + walker.one(normalize_type_name(type_name), 0)
