"""Per-type decoders and encoders, generated once from each message's dataclass fields.

The codec's reference checker (``codec._decode_fields``) walks a field list and builds a
location string for every field it checks: exact, and the source of every error message,
but ~100 µs for an 11-camera ``telemetry``. The functions made here do the same checks as
straight-line code (``type(v) is str``, one ``isfinite``, a list comprehension per nested
array) and build the frozen dataclass without its ``__init__`` (``object.__new__`` and
its ``__dict__``). They never explain a failure: anything irregular raises
:class:`Irregular` and the codec runs the reference checker on the same input, which
either raises the precise :class:`ProtocolError` or (for inputs this fast path leaves to
it: subclasses, ints in float fields on encode, ...) accepts it. So validation is exactly
the reference's; only the common case is fast. ``tests/test_protocol_compiled.py`` checks
the two agree on random documents.
"""

from __future__ import annotations

import dataclasses
import enum
import types
import typing
from collections.abc import Callable
from typing import Any

_SCALARS = (str, int, bool, bytes)  # float is its own case: ints are accepted, NaN is not


class Irregular(Exception):
    """Not the common case: let the reference checker decide (and explain)."""


_IRREGULAR = Irregular()  # raised often on bad input: one instance, no traceback to build


def plain(value: Any) -> Any:
    """Dataclasses to maps, tuples to lists, enums to their values: what msgpack packs."""
    if value is None or isinstance(value, (str, int, float, bytes)):
        return value
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, (tuple, list)):
        return [plain(v) for v in value]
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, enum.Enum):
        return value.value
    return value


def _string_keys(value: Any) -> Any:
    """Any msgpack value whose maps all have string keys (decode side of ``Any``)."""
    stack = [value]
    while stack:
        item = stack.pop()
        kind = type(item)
        if kind is dict:
            for k in item:
                if type(k) is not str:
                    raise _IRREGULAR
            stack.extend(item.values())
        elif kind is list:
            stack.extend(item)
        elif kind is tuple:  # only reachable on encode, before plain(): leave it to the reference
            raise _IRREGULAR
    return value


def _float(value: Any) -> float:
    if type(value) is float:
        if value - value != 0.0:  # NaN and the infinities, without a call
            raise _IRREGULAR
        return value
    if type(value) is int:
        return float(value)
    raise _IRREGULAR


def _finite_float(value: Any) -> float:
    """Encode side: exactly a finite float (the reference packs an int as the int it is)."""
    if type(value) is not float or value - value != 0.0:
        raise _IRREGULAR
    return value


class _Builder:
    """Generates one function's source: ``lines`` of code, ``names`` it refers to."""

    def __init__(self, names: dict[str, Any]) -> None:
        self.names = names
        self.lines: list[str] = []

    def ref(self, value: Any) -> str:
        name = f"_r{len(self.names)}"
        self.names[name] = value
        return name

    def check(self, var: str, annotation: Any, indent: str, *, encode: bool) -> None:
        """Lines that check ``var`` against ``annotation`` and leave its value in ``var``."""
        emit = self.lines.append
        if annotation in _SCALARS:
            emit(f"{indent}if type({var}) is not {self.ref(annotation)}: raise _IRREGULAR")
            return
        if annotation is float:
            if encode:  # exactly a finite float; an int goes to the reference (it keeps it as is)
                emit(f"{indent}if type({var}) is not float or {var} - {var} != 0.0: raise _IRREGULAR")
            else:
                emit(f"{indent}if type({var}) is float:")
                emit(f"{indent}    if {var} - {var} != 0.0: raise _IRREGULAR")
                emit(f"{indent}elif type({var}) is int: {var} = float({var})")
                emit(f"{indent}else: raise _IRREGULAR")
            return
        origin, args = typing.get_origin(annotation), typing.get_args(annotation)
        if origin in (types.UnionType, typing.Union) and len(args) == 2 and type(None) in args:
            inner = next(a for a in args if a is not type(None))
            emit(f"{indent}if {var} is not None:")
            self.check(var, inner, indent + "    ", encode=encode)
            return
        emit(f"{indent}{var} = {self.ref(value_function(annotation, encode=encode))}({var})")


def value_function(annotation: Any, *, encode: bool) -> Callable[[Any], Any]:
    """value -> value as the dataclass wants it (decode) or as msgpack packs it (encode)."""
    if annotation is Any:
        if encode:
            return lambda value: _string_keys(plain(value))
        return _string_keys
    if annotation is float:
        return _finite_float if encode else _float
    if annotation in _SCALARS:
        def scalar(value: Any) -> Any:
            if type(value) is not annotation:
                raise _IRREGULAR
            return value

        return scalar
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin in (types.UnionType, typing.Union) and len(args) == 2 and type(None) in args:
        inner = value_function(next(a for a in args if a is not type(None)), encode=encode)
        return lambda value: None if value is None else inner(value)
    if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
        return _array_function(args[0], encode=encode)
    if origin is dict and args[0] is str:
        item = value_function(args[1], encode=encode)

        def check_map(value: Any) -> Any:
            if type(value) is not dict:
                raise _IRREGULAR
            for k in value:
                if type(k) is not str:
                    raise _IRREGULAR
            return {k: item(v) for k, v in value.items()}

        return check_map
    if isinstance(annotation, type) and dataclasses.is_dataclass(annotation):
        return encoder(annotation) if encode else decoder(annotation)
    raise TypeError(f"field type {annotation!r} is not in the protocol's vocabulary")


def _array_function(item_type: Any, *, encode: bool) -> Callable[[Any], Any]:
    # On decode msgpack gives lists (the dataclass wants a tuple); on encode the dataclass
    # holds tuples (msgpack wants a list). Either way the other kind is left to the reference.
    wanted = tuple if encode else list
    if item_type in _SCALARS:
        def scalars(value: Any) -> Any:
            if type(value) is not wanted:
                raise _IRREGULAR
            for v in value:
                if type(v) is not item_type:
                    raise _IRREGULAR
            return list(value) if encode else tuple(value)

        return scalars
    item = value_function(item_type, encode=encode)
    if encode:
        return lambda value: [item(v) for v in value] if type(value) is tuple else _irregular()
    return lambda value: tuple([item(v) for v in value]) if type(value) is list else _irregular()


def _irregular() -> Any:
    raise _IRREGULAR


def _fields(cls: type) -> list[tuple[str, Any, dataclasses.Field[Any]]]:
    hints = typing.get_type_hints(cls)
    return [(f.name, hints[f.name], f) for f in dataclasses.fields(cls)]


def _required(f: dataclasses.Field[Any]) -> bool:
    return f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING


_DECODERS: dict[type, Callable[[Any], Any]] = {}
_ENCODERS: dict[type, Callable[[Any], dict[str, Any]]] = {}


def decoder(cls: type) -> Callable[[Any], Any]:
    """``decode(map) -> cls instance``; raises :class:`Irregular` for anything not plainly valid."""
    if cls in _DECODERS:
        return _DECODERS[cls]
    _DECODERS[cls] = lambda document: _DECODERS[cls](document)  # a record nested in itself
    names: dict[str, Any] = {"_IRREGULAR": _IRREGULAR, "_new": object.__new__, "_cls": cls}
    b = _Builder(names)
    fields = _fields(cls)
    b.lines.append("def decode(d):")
    b.lines.append("    if type(d) is not dict: raise _IRREGULAR")
    required = [(i, name) for i, (name, _, f) in enumerate(fields) if _required(f)]
    if required:  # subscripts in one try: cheaper than a .get() call per field
        b.lines.append("    try:")
        b.lines.extend(f"        v{i} = d[{name!r}]" for i, name in required)
        b.lines.append("    except KeyError: raise _IRREGULAR from None")
    for i, (name, annotation, f) in enumerate(fields):
        var = f"v{i}"
        if _required(f):
            b.check(var, annotation, "    ", encode=False)
        else:
            default = (
                f"{b.ref(f.default_factory)}()"
                if f.default is dataclasses.MISSING
                else b.ref(f.default)
            )
            b.lines.append(f"    if {name!r} in d:")
            b.lines.append(f"        {var} = d[{name!r}]")
            b.check(var, annotation, "        ", encode=False)
            b.lines.append(f"    else: {var} = {default}")
    b.lines.append("    o = _new(_cls)")
    items = ", ".join(f"{name!r}: v{i}" for i, (name, _, _) in enumerate(fields))
    b.lines.append(f"    o.__dict__.update({{{items}}})")
    b.lines.append("    return o")
    function = _compile(b, "decode", cls)
    _DECODERS[cls] = function
    return function


def encoder(cls: type) -> Callable[[Any], dict[str, Any]]:
    """``encode(cls instance) -> map`` of exactly that class; :class:`Irregular` otherwise."""
    if cls in _ENCODERS:
        return _ENCODERS[cls]
    _ENCODERS[cls] = lambda obj: _ENCODERS[cls](obj)
    names: dict[str, Any] = {"_IRREGULAR": _IRREGULAR, "_cls": cls}
    b = _Builder(names)
    fields = _fields(cls)
    b.lines.append("def encode(o):")
    b.lines.append("    if type(o) is not _cls: raise _IRREGULAR")
    b.lines.append("    d = o.__dict__")
    for i, (name, annotation, _) in enumerate(fields):
        b.lines.append(f"    v{i} = d[{name!r}]")
        b.check(f"v{i}", annotation, "    ", encode=True)
    items = ", ".join(f"{name!r}: v{i}" for i, (name, _, _) in enumerate(fields))
    b.lines.append(f"    return {{{items}}}")
    function = _compile(b, "encode", cls)
    _ENCODERS[cls] = function
    return function


def _compile(b: _Builder, name: str, cls: type) -> Callable[..., Any]:
    namespace = dict(b.names)
    code = compile("\n".join(b.lines), f"<protocol {name} {cls.__name__}>", "exec")
    exec(code, namespace)  # our own generated source, from our own dataclasses
    return namespace[name]  # type: ignore[no-any-return]


__all__ = ["Irregular", "decoder", "encoder", "plain"]
