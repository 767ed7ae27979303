"""Typed configs: plain dataclasses with a YAML file form and ``key=value`` overrides.

A config is a dataclass (fields may be other dataclasses, tuples, lists, dicts, ``Literal``
choices and ``X | None``); its defaults are the library's. The file form is YAML because it has
``null`` for the optional fields (TOML has none), it is what KISS-ICP's configs use, and PyYAML is
already a dependency. A file may set only some keys: the rest keep their defaults.

    cfg = load("configs/loops.yaml", LoopsConfig)         # defaults <- file
    cfg = override(cfg, ["detect.top_k=6", "keyframes.sweeps=10"])
    save(cfg, "run/config.yaml")                          # load(...) of it gives cfg again

A bad key or value raises :class:`~superlidar.errors.InputError` naming it (one line, exit 2).
"""

from __future__ import annotations

import dataclasses
import math
import textwrap
import types
import typing
from pathlib import Path

import yaml

from superlidar.errors import InputError

_MISSING = object()


def knob(default=_MISSING, help: str = "", *, factory=None, low=None, high=None,  # noqa: A002
         above=None):
    """A config field with a one-line ``help`` shown in the command's ``--help``; a number (or
    each number of a tuple) must lie in ``[low, high]`` and above ``above`` where given."""
    meta = {"help": help} if help else {}
    meta.update({k: v for k, v in (("low", low), ("high", high), ("above", above)) if v is not None})
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def to_dict(cfg) -> dict:
    """The config as plain YAML-ready values: nested dicts, tuples as lists."""
    return {f.name: _plain(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)}


def _plain(v):
    if type(v).__module__ == "numpy" and hasattr(v, "item"):   # a numpy scalar default
        return v.item()
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return to_dict(v)
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    return v


def from_dict(cls, data, base=None, where: str = ""):
    """``cls`` (or ``base``, an instance) with the keys of ``data`` set, each type-checked."""
    cfg = cls() if base is None else base
    if not isinstance(data, dict):
        raise InputError(f"config key {where!r}: expected a mapping of keys, got {_show(data)}" if where
                         else f"config: expected a mapping of keys, got {_show(data)}")
    hints = typing.get_type_hints(type(cfg))
    names = [f.name for f in dataclasses.fields(cfg)]
    changes = {}
    for key, value in data.items():
        full = f"{where}.{key}" if where else str(key)
        if key not in names:
            raise InputError(f"unknown config key {full!r}; {_known(names, where)}")
        changes[key] = _in_range(_field(cfg, key), _coerce(value, hints[key], full, getattr(cfg, key)),
                                 full)
    return dataclasses.replace(cfg, **changes)


def load(path, cls, base=None):
    """``cls``'s defaults (or ``base``) with the values of the YAML file ``path``, which may set
    only some keys."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"config file not found: {path}")
    try:
        data = yaml.safe_load(p.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not a YAML config ({str(exc).splitlines()[0]})") from None
    try:
        return from_dict(cls, {} if data is None else data, base=base)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None


def override(cfg, items: list[str]):
    """A copy of ``cfg`` with each ``KEY=VALUE`` of ``items`` applied in order (dotted keys reach
    nested configs; VALUE is read as YAML: ``true``, ``3``, ``null``, ``[5, 11]``; a list may also
    be written ``5,11``)."""
    for item in items or ():
        key, sep, text = str(item).partition("=")
        key = key.strip()
        if not sep or not key:
            raise InputError(f"override {item!r}: expected KEY=VALUE")
        cfg = _set(cfg, key.split("."), text.strip(), key)
    return cfg


def _set(cfg, parts: list[str], text: str, key: str):
    names = [f.name for f in dataclasses.fields(cfg)]
    head = parts[0]
    where = key[: len(key) - len(".".join(parts))].rstrip(".")
    if head not in names:
        raise InputError(f"unknown config key {key!r}; {_known(names, where)}")
    tp = typing.get_type_hints(type(cfg))[head]
    current = getattr(cfg, head)
    if len(parts) > 1:
        if dataclasses.is_dataclass(current):
            return dataclasses.replace(cfg, **{head: _set(current, parts[1:], text, key)})
        if isinstance(current, dict):
            inner = dict(current)
            inner[".".join(parts[1:])] = _parse(text, typing.Any)
            return dataclasses.replace(cfg, **{head: _coerce(inner, tp, key, current)})
        raise InputError(f"config key {'.'.join(key.split('.')[:-len(parts) + 1])!r} has no keys "
                         f"(it is a {_name(tp)})")
    value = _in_range(_field(cfg, head), _coerce(_parse(text, tp), tp, key, current), key)
    return dataclasses.replace(cfg, **{head: value})


def _field(cfg, name: str) -> dataclasses.Field:
    return next(f for f in dataclasses.fields(cfg) if f.name == name)


def _in_range(f: dataclasses.Field, value, key: str):
    """``value`` if every number in it lies in the field's range, else InputError."""
    low, high, above = (f.metadata.get(k) for k in ("low", "high", "above"))
    for v in (value if isinstance(value, (list, tuple)) else [value]):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            continue
        if (low is not None and v < low) or (high is not None and v > high) \
                or (above is not None and v <= above):
            rng = " and ".join(t for t in (f"> {above:g}" if above is not None else "",
                                          f">= {low:g}" if low is not None else "",
                                          f"<= {high:g}" if high is not None else "") if t)
            raise InputError(f"config key {key!r}: {v:g} is out of range (must be {rng})")
    return value


def _parse(text: str, tp):
    """VALUE text as YAML; kept as text where the field wants a string."""
    try:
        value = yaml.safe_load(text) if text else ""
    except yaml.YAMLError:
        value = text
    options = _options(tp)
    texts = str in options or any(typing.get_origin(o) is typing.Literal
                                  and all(isinstance(a, str) for a in typing.get_args(o)) for o in options)
    if texts and not (value is None and type(None) in options):
        return text
    if isinstance(value, str) and _origin(tp) in (list, tuple):
        seq = next(o for o in options if _origin(o) in (list, tuple))
        elems = typing.get_args(seq) or (typing.Any,)
        parts = [v.strip() for v in value.split(",") if v.strip()]
        return [_parse(v, elems[min(i, len(elems) - 1)] if elems[-1] is not Ellipsis else elems[0])
                for i, v in enumerate(parts)]
    return value


def _options(tp) -> tuple:
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        return typing.get_args(tp)
    return (tp,)


def _origin(tp):
    o = typing.get_origin(tp)
    if o in (typing.Union, types.UnionType):
        non_none = [a for a in typing.get_args(tp) if a is not type(None)]
        return typing.get_origin(non_none[0]) or non_none[0] if len(non_none) == 1 else o
    return o or tp


def save(cfg, path, header: str = "") -> None:
    """Write ``cfg`` (every key) as YAML to ``path``, atomically; ``header``: comment lines."""
    from superlidar.io.atomic import write_text

    write_text(path, dump(cfg, header))


class _Dumper(yaml.SafeDumper):
    """Mappings as blocks, lists on one line."""


_Dumper.add_representer(list, lambda d, v: d.represent_sequence("tag:yaml.org,2002:seq", v,
                                                                 flow_style=True))


def dump(cfg, header: str = "") -> str:
    """``cfg`` as the YAML text :func:`save` writes (``header`` as ``#`` comment lines first)."""
    text = yaml.dump(to_dict(cfg), Dumper=_Dumper, sort_keys=False, default_flow_style=False,
                     width=100)
    return "".join(f"# {line}\n".replace("# \n", "#\n") for line in header.splitlines()) + text


def resolve(cls, path=None, items=None, base=None):
    """What a command runs with: ``cls``'s defaults (or ``base``, a preset), then the file
    ``path``, then the ``KEY=VALUE`` ``items``."""
    cfg = (cls() if base is None else base) if path is None else load(path, cls, base)
    return override(cfg, items or [])


RECORD_NAME = "config.yaml"
"""The file in a run's output folder that records the config it ran with."""


def record(cfg, folder) -> Path:
    """Write ``cfg`` to ``folder/config.yaml`` (the run's record of its config); returns the path."""
    path = Path(folder) / RECORD_NAME
    save(cfg, path)
    return path


def describe(cfg, width: int = 100) -> str:
    """One line per key (dotted for nested configs) with its value and help: a ``--help`` epilog."""
    rows = list(_rows(cfg, ""))
    key_w = min(36, max(len(f"{k} = {v}") for k, v, _ in rows))
    lines = []
    for k, v, h in rows:
        left = f"  {k} = {v}"
        if not h:
            lines.append(left)
            continue
        pad = max(len(left), key_w + 4) + 2
        wrapped = textwrap.wrap(h, max(30, width - pad)) or [""]
        lines.append(f"{left:<{pad}}{wrapped[0]}")
        lines += [" " * pad + w for w in wrapped[1:]]
    return "\n".join(lines)


def _rows(cfg, prefix: str):
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        key = prefix + f.name
        if dataclasses.is_dataclass(v):
            yield from _rows(v, key + ".")
        else:
            yield key, _flow(v), f.metadata.get("help", "")


def _flow(v) -> str:
    text = yaml.safe_dump(_plain(v), default_flow_style=True, width=10 ** 6, sort_keys=False).strip()
    return text[:-4].strip() if text.endswith("\n...") else text.removesuffix("...").strip()


def _coerce(value, tp, key: str, current=None):
    """``value`` as type ``tp``, or an InputError naming ``key``."""
    if tp is typing.Any:
        return value
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        for option in (a for a in args if a is not type(None)):
            try:
                return _coerce(value, option, key, current)
            except InputError:
                continue
        raise _bad(key, tp, value)
    if origin is typing.Literal:
        if value in args and not isinstance(value, bool):
            return value
        raise InputError(f"config key {key!r}: {_show(value)} is not one of "
                         f"{', '.join(map(str, args))}")
    if dataclasses.is_dataclass(tp):
        if dataclasses.is_dataclass(value) and isinstance(value, tp):
            return value
        return from_dict(tp, value, base=current if isinstance(current, tp) else None, where=key)
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise _bad(key, tp, value)
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        raise _bad(key, tp, value)
    if tp is float:
        number = None
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            number = float(value)
        elif isinstance(value, str):    # YAML 1.1 reads 1e-3, nan and inf as text
            try:
                number = float(value)
            except ValueError:
                pass
        if number is None:
            raise _bad(key, tp, value)
        if not math.isfinite(number):
            raise InputError(f"config key {key!r}: {value} is not a finite number")
        return number
    if tp is str:
        if isinstance(value, str):
            return value
        raise _bad(key, tp, value)
    if origin in (list, tuple) or tp in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise _bad(key, tp, value)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise InputError(f"config key {key!r}: expected {len(args)} values, got {_show(value)}")
            items = [_coerce(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args))]
        else:
            elem = args[0] if args else _element_type(current)
            items = [_coerce(v, elem, f"{key}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if (origin or tp) is tuple else list(items)
    if origin is dict or tp is dict:
        if not isinstance(value, dict):
            raise _bad(key, tp, value)
        kt, vt = args if args else (typing.Any, _element_type(list(current.values())
                                                            if isinstance(current, dict) else None))
        return {_coerce(k, kt, key): _coerce(v, vt, f"{key}.{k}") for k, v in value.items()}
    if isinstance(tp, type) and isinstance(value, tp):
        return value
    raise _bad(key, tp, value)


def _element_type(current):
    """The one scalar type of a bare ``tuple``/``list``/``dict`` field's default items (so that
    ``(2.0, 1.0)`` keeps floats), else ``Any``."""
    kinds = {type(v) for v in (current or ())}
    return kinds.pop() if len(kinds) == 1 and kinds <= {bool, int, float, str} else typing.Any


def _bad(key, tp, value) -> InputError:
    return InputError(f"config key {key!r}: expected {_name(tp)}, got {_show(value)}")


def _name(tp) -> str:
    if isinstance(tp, type) and typing.get_origin(tp) is None:
        return tp.__name__
    return str(tp).replace("typing.", "")


def _show(value) -> str:
    return "nothing" if value is None or value == "" else repr(value)


def _known(names, where: str) -> str:
    return f"the keys{' of ' + repr(where) if where else ''} are: {', '.join(names)}"


def changes(cfg, base=None) -> list[str]:
    """The ``KEY=VALUE`` items (dotted keys, values in YAML flow form) that turn ``base`` (default:
    ``type(cfg)()``) into ``cfg``: the ``--set`` options that reproduce it."""
    base = type(cfg)() if base is None else base
    old = {k: v for k, v, _ in _rows(base, "")}
    return [f"{k}={v}" for k, v, _ in _rows(cfg, "") if old.get(k) != v]
