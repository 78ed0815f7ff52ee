"""Configurations: declared defaults, merged with presets and user values, then frozen.

A localizer declares ``default_conf`` (plain data). Users change it with
``--set key=value``; a key that the defaults do not declare is an error, so a
misspelling never silently runs the default. A ``--set`` value stays text until the
merge types it by its option's declared type, the type of its default.
"""

from __future__ import annotations

import argparse
import ast
import hashlib
import json
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from types import MappingProxyType
from typing import Any

from locbench.errors import ConfigError


class OptionParser(argparse.ArgumentParser):
    """argparse whose usage errors are ConfigErrors (one line, exit 2, no usage dump).

    A value that starts with ``-`` and a digit (``--threshold -1,5``) is a value, not an
    option (argparse's own rule covers only ``-1`` and ``-1.5``): no option of locbench
    looks like a number, so the option's own check says what is wrong with it. The CLI
    and the benchmarks' own parsers share it, so no module below the CLI imports it.
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(r"^-\.?\d")

    def error(self, message: str):
        # The CLI prints "locbench: error: ..." itself: name the subcommand, not again
        # the program ("locbench: error: compare: argument --block: ...").
        command = self.prog.removeprefix("locbench").strip()
        raise ConfigError(f"{command}: {message}" if command else message)


def freeze(value: Any) -> Any:
    """Return an immutable copy: mappings become read-only, lists become tuples."""
    if isinstance(value, Mapping):
        return MappingProxyType({k: freeze(v) for k, v in value.items()})
    if isinstance(value, list | tuple):
        return tuple(freeze(v) for v in value)
    return value


def thaw(value: Any) -> Any:
    """Inverse of :func:`freeze`: plain dicts and lists (for JSON and for editing)."""
    if isinstance(value, Mapping):
        return {k: thaw(v) for k, v in value.items()}
    if isinstance(value, tuple | list):
        return [thaw(v) for v in value]
    return value


def parse_value(text: str) -> Any:
    """A ``--set`` text read without a declared type: a Python/JSON literal (``true``,
    ``none`` and ``null`` in any case too), or else the text itself."""
    lowered = text.strip().lower()
    if lowered in ("true", "false"):
        return lowered == "true"
    if lowered in ("none", "null"):
        return None
    try:
        return ast.literal_eval(text.strip())
    except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError):
        return text


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _finite(value: Any) -> bool:
    return _is_number(value) and math.isfinite(value)


def _words(text: str) -> list[str] | None:
    """The items of a ``[a, 'b c', d]`` text: bare words, or quoted strings (unquoted).
    None for another text, or for an item that holds a bracket or a stray quote, so
    that a bare-word list is never read two ways."""
    inner = text.strip()
    if not (inner.startswith("[") and inner.endswith("]")):
        return None
    inner = inner[1:-1].strip()
    words: list[str] = []
    for word in (w.strip() for w in inner.split(",")) if inner else ():
        if word[:1] in ("'", '"'):
            try:
                word = ast.literal_eval(word)
            except (ValueError, SyntaxError):
                return None
            if not isinstance(word, str):
                return None
        elif not word or any(c in word for c in "[]{}()'\""):
            return None
        words.append(word)
    return words


def _item_kind(default: Sequence[Any]) -> str:
    """What the items of a list option are, from its default's: ``str``, ``float``,
    ``number`` (int or float) or ``any`` (an empty or mixed default)."""
    if default and all(isinstance(v, str) for v in default):
        return "str"
    if default and all(isinstance(v, float) for v in default):
        return "float"
    if default and all(_is_number(v) for v in default):
        return "number"
    return "any"


def _typed_list(value: Any, kind: str) -> list[Any] | None:
    """``value`` (a list, or a ``--set`` text) as a list of ``kind``; None when it is not
    one. In a text, an item of a ``str`` list is the word as written (``[none, 12]``:
    two words), an item of a number list a literal."""
    items = value
    if isinstance(value, str):
        items = parse_value(value)
        if not isinstance(items, list | tuple) or (
            kind == "str" and not all(isinstance(v, str) for v in items)
        ):
            words = _words(value)
            items = words if words is None or kind == "str" else [parse_value(w) for w in words]
    if not isinstance(items, list | tuple):
        return None
    if kind == "str":
        return list(items) if all(isinstance(v, str) for v in items) else None
    if kind in ("float", "number"):
        if not all(_finite(v) for v in items):
            return None
        return [float(v) for v in items] if kind == "float" else list(items)
    return list(items)


def _coerce(key: str, default: Any, value: Any, where: str) -> Any:
    """``value`` typed by ``default``'s type, the option's declared type.

    A ``str`` given for an option whose default is not one is a ``--set`` text and is
    read as that type (``none`` / ``null`` is None, ``[a, b]`` a list of words); an int
    becomes a float where the default is one; numbers must be finite. An option
    declared None takes any literal (or the text); its localizer's ``validate_conf``
    checks it. Anything else is a ConfigError naming the option.
    """
    name = f"option {where}{key}"
    if isinstance(default, str):
        if isinstance(value, str):
            return value
        raise ConfigError(f"{name}: expected str like {default!r}, got {value!r}")
    text = value if isinstance(value, str) else None
    if isinstance(default, Mapping):
        given = parse_value(text) if text is not None else value
        if isinstance(given, Mapping):
            return merge(default, given, where=f"{where}{key}.")
        example = f"{key}.{next(iter(default), 'key')}=..."
        raise ConfigError(f"{name}: expected a mapping (set its keys: {example}), got {value!r}")
    if isinstance(default, list | tuple):
        kind = _item_kind(default)
        typed = _typed_list(value, kind)
        if typed is None:
            of = {"str": " of str", "float": " of finite numbers", "number": " of finite numbers"}
            raise ConfigError(
                f"{name}: expected a list{of.get(kind, '')} like {list(default)!r}, got {value!r}"
            )
        return typed
    given = parse_value(text) if text is not None else value
    if default is None:
        if _is_number(given) and not math.isfinite(given):
            raise ConfigError(f"{name}: expected a finite number, got {value!r}")
        return thaw(given)
    if isinstance(default, bool):
        if isinstance(given, bool):
            return given
        raise ConfigError(f"{name}: expected bool (true or false) like {default!r}, got {value!r}")
    if isinstance(default, float):
        if _finite(given):
            return float(given)
        raise ConfigError(f"{name}: expected a finite float like {default!r}, got {value!r}")
    if isinstance(default, int) and isinstance(given, int) and not isinstance(given, bool):
        return given
    raise ConfigError(f"{name}: expected {type(default).__name__} like {default!r}, got {value!r}")


def merge(
    defaults: Mapping, overrides: Mapping | None, where: str = "", *, strict: bool = True
) -> dict:
    """Merge ``overrides`` into ``defaults`` recursively (the one deep merge of locbench).

    Args:
        defaults: the declared configuration (every allowed key).
        overrides: user values; nested mappings merge into nested defaults.
        where: a prefix naming the option in error messages (e.g. ``"retrieval."``).
        strict: True (user values): a key ``defaults`` does not declare is an error, and
            a value must have its default's type (:func:`_coerce`: a ``--set`` text is
            read as that type, int -> float is converted). False
            (declarations, e.g. a subclass's ``default_conf`` over its parent's, a study's
            options): new keys are added and values replace defaults as given.
    """
    out = thaw(defaults)
    for key, value in (overrides or {}).items():
        if key not in defaults:
            if strict:
                known = ", ".join(sorted(defaults)) or "none"
                raise ConfigError(f"unknown option {where}{key} (known: {known})")
            out[key] = thaw(value)
        elif strict:
            out[key] = _coerce(key, defaults[key], thaw(value), where)
        elif isinstance(value, Mapping) and isinstance(defaults[key], Mapping):
            out[key] = merge(defaults[key], value, strict=False)
        else:
            out[key] = thaw(value)
    return out


def reset(conf: Mapping, defaults: Mapping, paths: Iterable[str]) -> dict:
    """``conf`` with each dotted option path in ``paths`` set back to its value in
    ``defaults`` (a path ``defaults`` does not declare is ignored)."""
    out = thaw(conf)
    for path in paths:
        *parents, leaf = path.split(".")
        node, default = out, defaults
        for part in parents:
            if not isinstance(node.get(part), dict) or not isinstance(default.get(part), Mapping):
                break
            node, default = node[part], default[part]
        else:
            if leaf in default:
                node[leaf] = thaw(default[leaf])
    return out


def drop(conf: Mapping, paths: Iterable[str]) -> dict:
    """``conf`` without the options at the dotted paths ``paths``."""
    out = thaw(conf)
    for path in paths:
        *parents, leaf = path.split(".")
        node = out
        for part in parents:
            node = node.get(part) if isinstance(node, dict) else None
        if isinstance(node, dict):
            node.pop(leaf, None)
    return out


def parse_assignments(items: list[str]) -> dict[str, Any]:
    """Turn ``["a.b=1", "c=x"]`` into ``{"a": {"b": "1"}, "c": "x"}``.

    The values stay text: :func:`merge` types each by its option's declared type (so
    ``none`` is None for a number option and the word for a text option).
    """
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"option --set {item!r}: expected key=value")
        node = out
        parts = key.strip().split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"option --set {item!r}: {part} is set twice")
        node[parts[-1]] = text
    return out


def canonical_json(value: Any) -> str:
    """A stable JSON text of a configuration (sorted keys), the basis of cache keys."""
    return json.dumps(thaw(value), sort_keys=True, separators=(",", ":"), default=str)


def digest(*parts: Any, length: int = 16) -> str:
    """A short hex SHA-256 of the canonical JSON of ``parts``."""
    return hashlib.sha256(canonical_json(list(parts)).encode()).hexdigest()[:length]
