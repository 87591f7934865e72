"""Raw YAML data -> msgspec Structs, with the one error style.

Two passes over the data, both led by the target type:

1. `prepare`: every string where the type wants a float is evaluated as an expression
   (`fleet.scenario.expr`), and every float must be finite unless its field says
   ``Meta(extra={"allow_inf": True})``;
2. `msgspec.convert`, whose first `ValidationError` is rewritten as
   ``<file>: <key>: <rule>, got <value>``: the key from msgspec's ``$.robots[1].d``, the
   value from the document, the rule from the field's `Meta` (``extra={"rule": ...}`` wins),
   and a "did you mean" hint for an unknown key.

A `__post_init__` may raise ``ValueError("<sub key>: <rule>")`` for a rule across fields; the
sub key is appended to the Struct's own key.
"""

from __future__ import annotations

import math
import re
import types
from collections.abc import Sequence
from functools import cache
from typing import Annotated, Any, Literal, TypeVar, Union, get_args, get_origin

import msgspec

from fleet.scenario.errors import ConfigError, got, join_key, unknown_key_rule
from fleet.scenario.expr import ExpressionError, evaluate

T = TypeVar("T")
Step = str | int

_NOTHING = object()


def _unwrap(tp: Any) -> tuple[Any, list[msgspec.Meta]]:
    metas: list[msgspec.Meta] = []
    while get_origin(tp) is Annotated:
        args = get_args(tp)
        tp = args[0]
        metas.extend(m for m in args[1:] if isinstance(m, msgspec.Meta))
    return tp, metas


def _members(tp: Any) -> list[tuple[Any, list[msgspec.Meta]]]:
    base, metas = _unwrap(tp)
    if get_origin(base) in (Union, types.UnionType):
        return [(b, metas + m) for b, m in (_unwrap(a) for a in get_args(base))]
    return [(base, metas)]


def _is_struct(tp: Any) -> bool:
    return isinstance(tp, type) and issubclass(tp, msgspec.Struct)


@cache
def _fields(cls: type[msgspec.Struct]) -> dict[str, Any]:
    return {f.encode_name: f.type for f in msgspec.structs.fields(cls)}


def _tag(cls: Any) -> tuple[str | None, Any]:
    config = cls.__struct_config__
    return config.tag_field, config.tag


def _struct_for(members: Sequence[tuple[Any, list[msgspec.Meta]]], raw: Any) -> Any:
    structs = [tp for tp, _ in members if _is_struct(tp)]
    if len(structs) == 1:
        return structs[0]
    for cls in structs:
        field, tag = _tag(cls)
        if isinstance(raw, dict) and field is not None and raw.get(field) == tag:
            return cls
    return None


def _has(members: Sequence[tuple[Any, list[msgspec.Meta]]], tp: Any) -> bool:
    return any(m is tp for m, _ in members)


def _nullable(tp: Any) -> bool:
    return any(m is type(None) or m is Any for m, _ in _members(tp))


def _extra(metas: Sequence[msgspec.Meta], key: str) -> Any:
    for meta in metas:
        if meta.extra and key in meta.extra:
            return meta.extra[key]
    return None


def _container(members: Sequence[tuple[Any, list[msgspec.Meta]]], origin: Any) -> Any:
    for tp, _ in members:
        if get_origin(tp) is origin or tp is origin:
            return tp
    return None


# --- pass 1: expressions and finiteness --------------------------------------------------


def prepare(tp: Any, raw: Any, source: str, path: str = "") -> Any:
    """`raw` with every float-typed expression evaluated; ConfigError at the first bad one."""
    members = _members(tp)
    if _has(members, float) and not isinstance(raw, bool):
        metas = [m for tp_, ms in members if tp_ is float for m in ms]
        if isinstance(raw, str) and not _has(members, str):
            try:
                return evaluate(raw)
            except ExpressionError as exc:
                raise ConfigError(source, path or "<top level>",
                                  f"must be a number or an expression such as sqrt(2): {exc}"
                                  f", {got(raw)}") from None
        if isinstance(raw, float) and not math.isfinite(raw) and not (
                math.isinf(raw) and _extra(metas, "allow_inf")):
            raise ConfigError(source, path, f"must be finite, {got(raw)}")
    if isinstance(raw, dict):
        struct = _struct_for(members, raw)
        if struct is not None:
            fields = _fields(struct)
            # A YAML key with nothing after it (`safety:`) means "the defaults", unless the
            # field itself may be null.
            return {k: prepare(fields[k], v, source, join_key(path, k)) if k in fields else v
                    for k, v in raw.items()
                    if not (v is None and k in fields and not _nullable(fields[k]))}
        mapping = _container(members, dict)
        if mapping is not None and len(get_args(mapping)) == 2:
            value_tp = get_args(mapping)[1]
            return {k: prepare(value_tp, v, source, join_key(path, str(k)))
                    for k, v in raw.items()}
    if isinstance(raw, list):
        listed = _container(members, list)
        if listed is not None and get_args(listed):
            return [prepare(get_args(listed)[0], v, source, join_key(path, i))
                    for i, v in enumerate(raw)]
        tupled = _container(members, tuple)
        if tupled is not None:
            args = get_args(tupled)
            if len(args) == 2 and args[1] is Ellipsis:
                return [prepare(args[0], v, source, join_key(path, i)) for i, v in enumerate(raw)]
            return [prepare(args[i], v, source, join_key(path, i)) if i < len(args) else v
                    for i, v in enumerate(raw)]
    return raw


# --- pass 2: msgspec, and its errors in our style ----------------------------------------


_AT = re.compile(r"(?s)(.*) - at `(\$[^`]*)`")
_KEY_AT = re.compile(r"(?s)(.*) - at `key` in `(\$[^`]*)`")
_STEP = re.compile(r"\.([^.\[]+)|\[(\d+|\.\.\.)\]")
_BOUND = re.compile(r"Expected `[^`]+` (>=|>|<=|<) (\S+)")
_SUBKEY = re.compile(r"([A-Za-z_][A-Za-z0-9_]*(?:\[\d+\])*(?:\.[A-Za-z_][A-Za-z0-9_]*"
                     r"(?:\[\d+\])*)*): (.*)", re.S)
_WORDS = {"float": "a number", "int": "an integer", "str": "a string", "bool": "true or false",
          "array": "a list", "object": "a mapping", "null": "null"}


def _steps(path: str) -> list[Step]:
    steps: list[Step] = []
    for name, index in _STEP.findall(path[1:]):
        if name:
            steps.append(name)
        elif index != "...":
            steps.append(int(index))
    return steps


def _key(steps: Sequence[Step]) -> str:
    out = ""
    for step in steps:
        out = join_key(out, step)
    return out


def _walk(tp: Any, raw: Any, steps: Sequence[Step]) -> tuple[Any, Any]:
    """The declared type and the document's value at `steps` (None / _NOTHING if absent)."""
    for step in steps:
        members = _members(tp)
        nxt: Any = None
        if isinstance(step, str):
            struct = _struct_for(members, raw)
            if struct is not None:
                nxt = _fields(struct).get(step)
            elif (mapping := _container(members, dict)) is not None and get_args(mapping):
                nxt = get_args(mapping)[1]
        else:
            if (listed := _container(members, list)) is not None and get_args(listed):
                nxt = get_args(listed)[0]
            elif (tupled := _container(members, tuple)) is not None:
                args = get_args(tupled)
                nxt = args[0] if len(args) == 2 and args[1] is Ellipsis else (
                    args[step] if step < len(args) else None)
        try:
            raw = raw[step]
        except (KeyError, IndexError, TypeError):
            raw = _NOTHING
        tp = nxt
    return tp, raw


def _num(text: str) -> str:
    try:
        return format(float(text), "g")
    except ValueError:
        return text


def _rule(message: str, tp: Any, raw: Any) -> str:
    members = _members(tp) if tp is not None else []
    metas = [m for _, ms in members for m in ms]
    custom = _extra(metas, "rule")
    if custom:
        return str(custom)
    if message.startswith("Invalid enum value") or message.startswith("Invalid value"):
        choices = [str(a) for m, _ in members if get_origin(m) is Literal for a in get_args(m)]
        return f"must be one of {', '.join(choices)}" if choices else "is not allowed"
    bound = _BOUND.match(message)
    if bound:
        low = next((m.ge for m in metas if m.ge is not None), None)
        high = next((m.le for m in metas if m.le is not None), None)
        if low is not None and high is not None:
            return f"must be in [{low:g}, {high:g}]"
        return f"must be {bound.group(1)} {_num(bound.group(2))}"
    if message.startswith("Expected `"):
        expected = message[len("Expected `"):].split("`", 1)[0]
        if " of length " in message:
            return f"must be a list of length {message.split(' of length ')[1].split(',')[0]}"
        words = [_WORDS.get(w.strip(), w.strip()) for w in expected.split("|")]
        return "must be " + " or ".join(w for w in words if w != "null")
    return message


def convert(raw: Any, tp: type[T], source: str, *, path: str = "") -> T:
    """`raw` as an instance of `tp` (a Struct), or a ConfigError in the one style."""
    prepared = prepare(tp, raw, source, path)
    try:
        return msgspec.convert(prepared, tp)
    except msgspec.ValidationError as exc:
        raise translate(exc, tp, raw, source, path) from None


def translate(exc: msgspec.ValidationError, tp: Any, raw: Any, source: str,
              path: str = "") -> ConfigError:
    text = str(exc)
    prefix = [path] if path else []
    keyed = _KEY_AT.fullmatch(text)
    if keyed:
        steps = _steps(keyed.group(2))
        return ConfigError(source, _key([*prefix, *steps]) or "<top level>",
                           "keys must be strings")
    at = _AT.fullmatch(text)
    message, steps = (at.group(1), _steps(at.group(2))) if at else (text, [])
    if message.startswith("Object contains unknown field `"):
        name = message.split("`")[1]
        here, value = _walk(tp, raw, steps)
        struct = _struct_for(_members(here), value) if here is not None else None
        allowed = list(_fields(struct)) if struct is not None else []
        return ConfigError(source, _key([*prefix, *steps, name]),
                           unknown_key_rule(name, allowed))
    if message.startswith("Object missing required field `"):
        name = message.split("`")[1]
        field_tp, _ = _walk(tp, raw, [*steps, name])
        custom = _extra([m for _, ms in _members(field_tp) for m in ms], "missing")
        return ConfigError(source, _key([*prefix, *steps, name]),
                           f"required key missing{': ' + custom if custom else ''}")
    here, value = _walk(tp, raw, steps)
    if message.startswith("Invalid value") and steps and isinstance(steps[-1], str):
        parent, _ = _walk(tp, raw, steps[:-1])
        tags = [str(_tag(m)[1]) for m, _ in _members(parent)
                if _is_struct(m) and _tag(m)[0] == steps[-1]]
        if tags:
            return ConfigError(source, _key([*prefix, *steps]),
                               f"must be one of {', '.join(tags)}, {got(value)}")
    sub = _SUBKEY.fullmatch(message)
    if sub and not message.startswith(("Expected", "Invalid")):
        # A __post_init__ rule: "<sub key>: <rule>", the value quoted by the rule itself.
        return ConfigError(source, _key([*prefix, *steps]) + "." + sub.group(1)
                           if steps or prefix else sub.group(1), sub.group(2))
    if not message.startswith(("Expected", "Invalid")):
        return ConfigError(source, _key([*prefix, *steps]) or "<top level>", message)
    rule = _rule(message, here, value)
    shown = f", {got(value)}" if value is not _NOTHING else ""
    return ConfigError(source, _key([*prefix, *steps]) or "<top level>", rule + shown)
