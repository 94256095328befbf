"""Typed dataclass configs: built from JSON-like dicts, documented per field, and turned into CLI flags.

- ``config_from_dict``: the one place unknown keys are refused.
- ``check_field_types``: each field's value against its annotation (for a config's ``__post_init__``).
- ``field_docs``: the docstring under each field (CleanRL style)::

      lr: float = 3e-4
      '''Adam learning rate.'''   (written with double quotes in the configs)

  They are read from the class source with :mod:`ast` (as tyro does), not kept in
  ``field(metadata=...)``: a docstring under the field is what a reader of the config sees, and it
  needs no ``field()`` call around plain defaults. A field that a subclass re-declares (to change its
  default) keeps the docstring of the class that documents it.
- ``read_config_file``: the object in a ``--config FILE.json|yaml`` (errors name the file and the field).
- ``add_config_flags``: one argparse flag per field, with the docstring as ``--help``. The CLI
  commands build their flags from the configs with it instead of copying them by hand.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import inspect
import json
import math
import numbers
import textwrap
import types
import typing
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

_NP_BOOL = np.bool_  # numpy booleans (not a subclass of bool)

T = TypeVar("T")


def json_object(text: str | None, what: str) -> dict[str, Any]:
    """The JSON object given to option ``what`` ({} when ``text`` is empty); ``ValueError`` naming ``what``
    when it is not valid JSON or not an object."""
    if not text:
        return {}
    try:
        value = json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"{what}: not valid JSON ({e})") from e
    if not isinstance(value, dict):
        raise ValueError(f"{what}: expected a JSON object, got {type(value).__name__}")
    return value

CONFIG_SUFFIXES = (".json", ".yaml", ".yml")
"""Config files that ``--config`` reads: JSON, or YAML (PyYAML's ``safe_load``, when PyYAML is installed)."""


def read_config_file(path: str | Path, what: str = "--config") -> dict[str, Any]:
    """The object in config file ``path``: JSON, or YAML for a ``.yaml``/``.yml`` name. ``ValueError`` naming
    ``what`` and the file when it is missing, unreadable, malformed or not an object, or when it holds a NaN or
    infinite number (naming the field, dotted for nested ones: ``ppo.lr``)."""
    path = Path(path)
    where = f"{what} {path}"
    if not path.is_file():
        raise ValueError(f"{where}: {'is a folder, not a config file' if path.is_dir() else 'no such file'}")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"{where}: unreadable ({e})") from e
    if path.suffix.lower() in (".yaml", ".yml"):
        try:
            import yaml
        except ImportError as e:  # pragma: no cover - PyYAML is in the environment the tests run in
            raise ValueError(f"{where}: reading YAML needs PyYAML (pip install pyyaml); or give a JSON file") from e
        try:
            value = yaml.safe_load(text)
        except yaml.YAMLError as e:
            raise ValueError(f"{where}: not valid YAML ({' '.join(str(e).split())})") from e
    else:
        try:
            value = json.loads(text)
        except json.JSONDecodeError as e:
            raise ValueError(f"{where}: not valid JSON ({e})") from e
    if not isinstance(value, dict):
        raise ValueError(f"{where}: expected an object of config fields, got {type(value).__name__}")
    bad = _non_finite_field(value)
    if bad is not None:
        raise ValueError(f"{where}: field '{bad[0]}' must be a finite number, got {bad[1]}")
    return value


def config_text_or_file(text: str | None, what: str = "--config") -> tuple[dict[str, Any], str]:
    """The object of an option that takes a JSON object or a config file: text starting with ``{`` is JSON,
    anything else a file's path (:func:`read_config_file`). Returns it and how errors name its source
    (``--config`` or ``--config FILE``); ``({}, what)`` when ``text`` is empty."""
    if not text:
        return {}, what
    if text.lstrip().startswith("{"):
        return json_object(text, what), what
    return read_config_file(text, what), f"{what} {text}"


def _non_finite_field(data: dict[str, Any], prefix: str = "") -> tuple[str, float] | None:
    """(dotted key, value) of the first NaN or infinite number in a nested dict, else None."""
    for k, v in data.items():
        if isinstance(v, dict):
            found = _non_finite_field(v, f"{prefix}{k}.")
            if found is not None:
                return found
        else:
            bad = non_finite(v)
            if bad is not None:
                return f"{prefix}{k}", bad
    return None


def _tuples(v: Any) -> Any:
    """JSON gives lists where the frozen configs hold tuples."""
    return tuple(_tuples(x) for x in v) if isinstance(v, list | tuple) else v


def config_from_dict(cls: type[T], data: dict[str, Any], what: str | None = None) -> T:
    """Build dataclass ``cls`` from ``data``; unknown keys raise ``ValueError`` naming them and the
    valid ones (``what`` prefixes the message, default the class name). Lists become tuples."""
    valid = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - valid)
    if unknown:
        raise ValueError(f"{what or cls.__name__}: unknown config key(s) {unknown}; valid keys: {sorted(valid)}")
    for k, v in data.items():  # NaN/inf pass most range checks (nan < 0 is False) and are not strict JSON
        bad = non_finite(v)
        if bad is not None:
            raise ValueError(f"{what or cls.__name__}: field '{k}' must be a finite number, got {bad}")
    return cls(**{k: _tuples(v) for k, v in data.items()})


def non_finite(v: Any) -> float | None:
    """The first NaN or infinite float in ``v`` (a number, or nested lists/tuples/dicts of them), else None."""
    if isinstance(v, float) and not math.isfinite(v):
        return v
    if isinstance(v, list | tuple):
        return next((b for b in map(non_finite, v) if b is not None), None)
    if isinstance(v, dict):
        return next((b for b in map(non_finite, v.values()) if b is not None), None)
    return None


_TYPE_NAMES = {bool: ("a bool", "bools"), int: ("an int", "ints"), float: ("a number", "numbers"),
               str: ("a string", "strings"), type(None): ("null", "nulls")}


def _type_name(hint: Any, plural: bool = False) -> str:
    """How an error names type ``hint``: "an int", "a list of ints", "a number or null"..."""
    if typing.get_origin(hint) is tuple:
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return ("lists of " if plural else "a list of ") + _type_name(args[0], True)
        return f"a list of {len(args)} ({', '.join(_type_name(a) for a in args)})"
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        return " or ".join(_type_name(a, plural) for a in typing.get_args(hint))
    names = _TYPE_NAMES.get(hint)
    return names[plural] if names else getattr(hint, "__name__", str(hint))


def _matches(value: Any, hint: Any) -> bool:
    """Whether ``value`` has type ``hint`` as JSON gives it; True for hints this does not check (dicts,
    nested configs, Literal...). bool is not a number here, and an int is a float (JSON writes 1.0 as 1)."""
    if hint is Any:
        return True
    if hint is type(None):
        return value is None
    if hint is bool:
        return isinstance(value, bool | _NP_BOOL)
    if hint is int:
        return isinstance(value, numbers.Integral) and not isinstance(value, bool | _NP_BOOL)
    if hint is float:
        return isinstance(value, numbers.Real) and not isinstance(value, bool | _NP_BOOL)
    if hint is str:
        return isinstance(value, str)
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        return any(_matches(value, a) for a in typing.get_args(hint))
    if typing.get_origin(hint) is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, list | tuple):
            return False
        if len(args) == 2 and args[1] is Ellipsis:
            return all(_matches(v, args[0]) for v in value)
        return len(value) == len(args) and all(_matches(v, a) for v, a in zip(value, args))
    return True


def check_field_types(config: Any) -> None:
    """Refuse a field of dataclass instance ``config`` whose value does not have the field's annotated type
    (ints, floats, bools, strs, optionals and tuples of them; lists stand for tuples): ``ValueError`` naming
    the class, the field, what it expected and what it got. Other annotations are not checked."""
    cls = type(config)
    hints = _type_hints(cls)
    for f in dataclasses.fields(cls):
        value = getattr(config, f.name)
        hint = hints.get(f.name, Any)
        if not _matches(value, hint):
            raise ValueError(f"{cls.__name__}.{f.name} must be {_type_name(hint)}, got {value!r} "
                             f"({type(value).__name__})")


def check_dict_types(cls: type, data: Mapping[str, Any], what: str) -> None:
    """:func:`check_field_types` for the fields in ``data`` before dataclass ``cls`` is built from it (so that a
    string where a number belongs is named, not compared in ``__post_init__``): ``ValueError`` "{what}: field 'f'
    must be ..."; keys that are not fields are left to :func:`config_from_dict`."""
    hints = _type_hints(cls)
    for k, value in data.items():
        if k in hints and not _matches(value, hints[k]):
            raise ValueError(f"{what}: field '{k}' must be {_type_name(hints[k])}, got {json.dumps(value)}")


@functools.cache
def _type_hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _own_field_docs(cls: type) -> dict[str, str]:
    """Docstrings directly under the annotated fields in ``cls``'s own class body."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError, SyntaxError):  # no source (frozen app): the flags then have no help text
        return {}
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    docs = {}
    for node, nxt in zip(body, body[1:]):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant) and isinstance(nxt.value.value, str)):
            docs[node.target.id] = inspect.cleandoc(nxt.value.value)
    return docs


def field_docs(cls: type) -> dict[str, str]:
    """Field name -> docstring for every documented field of dataclass ``cls`` (bases included)."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):  # subclasses last: their own docstrings win
        if dataclasses.is_dataclass(klass):
            docs.update(_own_field_docs(klass))
    return {f.name: docs[f.name] for f in dataclasses.fields(cls) if f.name in docs}


class ConfigFlagError(ValueError):
    """A flag that the chosen config class does not have."""


_UNSET = object()
_TRUE, _FALSE = ("on", "true", "yes", "1"), ("off", "false", "no", "0")


def _bool(text: str) -> bool:
    t = text.lower()
    if t in _TRUE or t in _FALSE:
        return t in _TRUE
    raise argparse.ArgumentTypeError(f"expected on/off (or true/false), got '{text}'")


def _optional(cast):
    def parse(text: str):
        return None if text.lower() in ("none", "null") else cast(text)

    parse.__name__ = getattr(cast, "__name__", "value")  # argparse names the type in its errors
    return parse


def _argparse_kwargs(hint: Any) -> dict[str, Any] | None:
    """How argparse reads a value of type ``hint``; None for fields that have no flag (dicts, nested configs)."""
    optional = False
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(args) != 1:
            return None
        optional, hint = True, args[0]
    if hint is bool:
        return {"nargs": "?", "const": True, "type": _bool, "metavar": "on|off"}
    if hint in (int, float, str):
        return {"type": _optional(hint) if optional else hint, "metavar": hint.__name__.upper()
                + ("|none" if optional else "")}
    if typing.get_origin(hint) is tuple:
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis and args[0] in (int, float, str):
            return {"nargs": "+", "type": args[0], "metavar": args[0].__name__.upper()}
        if args and all(a in (int, float, str) for a in args) and len(set(args)) == 1:
            return {"nargs": len(args), "type": args[0], "metavar": args[0].__name__.upper()}
    return None


class ConfigFlags:
    """The flags ``add_config_flags`` added; ``values`` reads back the ones given on the command line."""

    def __init__(self, option: str | None, classes: Mapping[str, type], prefix: str = ""):
        self.option, self.classes, self.prefix = option, dict(classes), prefix
        self.fields: dict[str, str] = {}  # field name -> its flag

    def dest(self, name: str) -> str:
        """The argparse destination of field ``name`` (unique: it follows the flag, and flags cannot repeat)."""
        return (self.prefix + name).replace("-", "_")

    def values(self, args: argparse.Namespace, choice: str | None = None) -> dict[str, Any]:
        """{field: value} of the flags given; with several classes, ``choice`` names the chosen one and a
        flag that it does not have raises ``ConfigFlagError`` naming the classes that have it."""
        out = {}
        for name, flag in self.fields.items():
            value = getattr(args, self.dest(name))
            if value is _UNSET:
                continue
            if choice is not None:
                valid = {f.name for f in dataclasses.fields(self.classes[choice])}
                if name not in valid:
                    owners = [k for k, c in self.classes.items() if name in {f.name for f in dataclasses.fields(c)}]
                    raise ConfigFlagError(f"{flag} applies to --{self.option} {', '.join(owners)} only")
            out[name] = tuple(value) if isinstance(value, list) else value
        return out


def add_config_flags(parser: argparse.ArgumentParser, classes: type | Mapping[str, type], *,
                     title: str | None = None, option: str | None = None, exclude: Iterable[str] = (),
                     extra: Mapping[str, Mapping[str, Any]] | None = None, default_note: str | None = None,
                     prefix: str = "", defaults: bool = False) -> ConfigFlags:
    """Add ``--{prefix}field-name`` for every field of dataclass ``classes`` (or of several, keyed by the
    value of CLI option ``--{option}`` that selects one) that argparse can read: numbers, strings,
    booleans (``--flag``, ``--flag off``), optionals (``none``) and tuples (space-separated values).
    Dict and nested-config fields get no flag. The help is the field's docstring and its default (or
    ``default_note`` when the real default comes from elsewhere, e.g. a preset). ``extra`` adds or
    replaces argparse arguments per field (``choices``, ``required``...). A flag name used twice in one
    parser is argparse's conflict error, so two configs can never silently share a flag.

    ``defaults`` (one class only): a flag left out parses to its field's default (tuples as lists), as a
    hand-written ``add_argument(default=...)`` does, so the namespace holds every field and ``values``
    returns them all (the bench commands, whose namespace is the whole config); by default a flag left out
    is left out of ``values`` (the trainers, whose defaults come from presets and config files)."""
    if isinstance(classes, type):
        classes = {classes.__name__: classes}
    exclude, extra = set(exclude), extra or {}
    group = parser.add_argument_group(title) if title else parser
    seen: dict[str, tuple[dataclasses.Field, Any, str, list[str]]] = {}
    for key, cls in classes.items():
        hints = typing.get_type_hints(cls)
        docs = field_docs(cls)
        for f in dataclasses.fields(cls):
            if f.name in exclude:
                continue
            if f.name in seen:
                seen[f.name][3].append(key)
                continue
            seen[f.name] = (f, hints[f.name], docs.get(f.name, ""), [key])
    flags = ConfigFlags(option, classes, prefix)
    for name, (f, hint, doc, owners) in seen.items():
        kwargs = _argparse_kwargs(hint)
        if kwargs is None and name not in extra:
            continue
        kwargs = dict(kwargs or {})
        has_default = f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
        help_text = doc.replace("\n", " ")
        if option and len(owners) < len(classes):
            help_text += f" [--{option} {', '.join(owners)}]"
        if default_note:
            help_text += f" (default: {default_note})"
        elif has_default and len(classes) == 1 and f.default is not dataclasses.MISSING:
            help_text += f" (default: {f.default})"
        default = _UNSET
        if defaults and len(classes) == 1 and has_default:
            default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
            default = list(default) if isinstance(default, tuple) else default  # as argparse gives nargs values
        kwargs.update(help=help_text.replace("%", "%%"), default=default, dest=flags.dest(name))
        if not has_default and len(classes) == 1:
            kwargs["required"] = True
        if "choices" in extra.get(name, {}):
            kwargs.pop("metavar", None)  # argparse shows the choices
        kwargs.update(extra.get(name, {}))
        if kwargs.get("required"):
            kwargs.pop("default")
        flag = "--" + prefix + name.replace("_", "-")
        group.add_argument(flag, **kwargs)
        flags.fields[name] = flag
    return flags


def positive_int(text: str) -> int:
    """Argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def json_plain(value: Any) -> Any:
    """JSON-comparable form of a config value: tuples and lists alike, recursively (dicts too)."""
    if isinstance(value, list | tuple):
        return [json_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: json_plain(v) for k, v in value.items()}
    return value


def json_show(value: Any) -> str:
    """A config value as a message shows it: its JSON form (``[16, 16]``, not ``(16, 16)``)."""
    return json.dumps(json_plain(value))
