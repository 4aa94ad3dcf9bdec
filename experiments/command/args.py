"""``key=value`` words, read by OmegaConf against typed, documented keys.

A key is a field of a config class (a dataclass or a NamedTuple): its type, its default
and its help text (the class's ``Attributes:`` docs, read by :func:`field_docs`) come
from there. OmegaConf reads each value (ints, floats such as ``1e-3``,
``true``/``false``, strings, ``null``, lists ``[a,b]``) and converts it to the field's
type; our rules come on top: one line per error naming the key, the bad value and what
is allowed, integral floats (``1e5``) as integers, finite numbers only, no nested
lists, lists only where the key's group allows them, and booleans written ``true`` or
``false`` (nothing else reads as one).
"""

from __future__ import annotations

import dataclasses
import difflib
import re
import textwrap
import typing
from collections.abc import Mapping, Sequence
from typing import Any

import yaml
from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException, ValidationError

RUN, STATIC, HPARAM = "run", "static", "hparam"
_KINDS = {int: "an integer", float: "a number", bool: "true or false", str: "text"}


@dataclasses.dataclass(frozen=True)
class Key:
    """One command-line key: a field of a config dataclass."""

    name: str
    group: str  # RUN (one value), STATIC (a list: one run each), HPARAM (a sweep)
    type: type  # int, float, bool or str
    default: Any
    help: str


def field_docs(cls) -> dict[str, str]:
    """Each field's text from a Google-style ``Attributes:`` docstring, on one line."""
    docs: dict[str, str] = {}
    name = None
    lines = (cls.__doc__ or "").split("Attributes:", 1)[-1].splitlines()
    for line in lines:
        text = line.strip()
        head, sep, rest = text.partition(": ")
        if sep and line.startswith(" " * 8) and not line.startswith(" " * 12):
            name = head
            docs[name] = rest
        elif text and name:
            docs[name] += " " + text
    return docs


def keys_of(cls, group: str, skip: Sequence[str] = (), rename=None) -> list[Key]:
    """The keys of a config class's fields, typed and documented by the class (the
    type hints are read in the class's own module)."""
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    if hasattr(cls, "_fields"):  # a NamedTuple
        defaults = cls._field_defaults
    else:
        defaults = {f.name: f.default for f in dataclasses.fields(cls)}
    keys = []
    for name, hint in hints.items():
        if name in skip:
            continue
        kinds = typing.get_args(hint) or (hint,)
        kind = next(t for t in (bool, int, float, str) if t in kinds)
        keys.append(
            Key((rename or {}).get(name, name), group, kind, defaults[name], docs[name])
        )
    return keys


class HelpRequested(Exception):
    """``--help`` or ``-h`` was given."""


def parse_words(argv: Sequence[str], keys: Mapping[str, Key]) -> dict[str, Any]:
    """``key=value`` words into values of each key's type; a list becomes a tuple."""
    if any(word in ("-h", "--help") for word in argv):
        raise HelpRequested
    values: dict[str, Any] = {}
    for word in argv:
        name, sep, text = word.partition("=")
        name = name.strip()
        if not sep or not name:
            raise ValueError(
                f"expected key=value, got {word!r} (run with --help for keys)"
            )
        if name not in keys:
            raise ValueError(_unknown_key(name, keys))
        if name in values:
            raise ValueError(f"{name} is given twice")
        values[name] = _typed(keys[name], text)
    return values


def _typed(key: Key, text: str) -> Any:
    """One key's value: OmegaConf reads and converts it; our checks come on top."""
    name = key.name
    try:
        parsed = OmegaConf.from_dotlist([f"v={text}"])
        value = OmegaConf.to_container(parsed, resolve=True)["v"]
    except (OmegaConfBaseException, ValueError, yaml.YAMLError) as error:
        raise ValueError(
            f"{name}: cannot read {text!r} ({_first_line(error)})"
        ) from None
    if key.type is bool:
        _check_bool_text(name, text)
    if isinstance(value, list):
        _check_list(key, value, text)
    items = value if isinstance(value, list) else [value]
    converted = [_typed_item(key, item, value, text) for item in items]
    unique = tuple(dict.fromkeys(converted))
    return unique if isinstance(value, list) else unique[0]


def _check_list(key: Key, value: list, text: str) -> None:
    """A list is allowed on a sweep or a static key, flat and not empty."""
    if key.group == RUN:
        raise ValueError(
            f"{key.name} takes one value, not a list {text}; lists are allowed on "
            "hyperparameters (a sweep) and static fields (one run each)"
        )
    if not value or any(isinstance(item, (list, dict)) for item in value):
        raise ValueError(f"{key.name}: a list must look like [a,b,c], got {text!r}")


def _typed_item(key: Key, item: Any, value: Any, text: str) -> Any:
    """One read item converted to the key's type, checked."""
    name = key.name
    schema = dataclasses.make_dataclass("Value", [("v", key.type | None)])
    if key.type is int and isinstance(item, float) and item.is_integer():
        item = int(item)  # 1e5 is an integer too, 1.5 is not
    try:
        merged = OmegaConf.merge(schema, {"v": item})
        item = OmegaConf.to_container(merged)["v"]
    except ValidationError:
        shown = str(item) if isinstance(value, list) else text.strip()
        raise ValueError(f"{name} must be {_KINDS[key.type]}, got {shown!r}") from None
    if item is None and key.default is not None:
        raise ValueError(f"{name} has no value")
    if key.type is float and item is not None and not abs(item) < float("inf"):
        raise ValueError(f"{name} must be a finite number, got {text.strip()!r}")
    return item


_BOOL_ITEM = r"\s*(?:true|false)\s*"
_BOOL_TEXT = re.compile(
    rf"{_BOOL_ITEM}|\s*\[{_BOOL_ITEM}(?:,{_BOOL_ITEM})*\]\s*", re.IGNORECASE
)


def _check_bool_text(name: str, text: str) -> None:
    """A boolean is written ``true`` or ``false`` (or a list of them): YAML's other
    spellings (``yes``, ``on``) and numbers (``2``) are refused."""
    if not _BOOL_TEXT.fullmatch(text):
        raise ValueError(f"{name} must be true or false, got {text.strip()!r}")


# Names a newcomer may try first, from other libraries and the paper's symbols.
_SYNONYMS = {
    "learning_rate": "lr",
    "discount": "gamma",
    "env_id": "env",
    "num_seeds": "seeds",
    "total_steps": "steps",
    "num_episodes": "episodes",
    "D": "feature_dim",
    "M": "blr_size",
    "output": "out",
}


def _unknown_key(name: str, keys: Mapping[str, Key]) -> str:
    close = difflib.get_close_matches(name, list(keys), n=1, cutoff=0.6)
    if not close and _SYNONYMS.get(name) in keys:
        close = [_SYNONYMS[name]]
    if close:
        return (
            f"unknown key {name!r}; did you mean {close[0]!r}? (--help lists every key)"
        )
    return f"unknown key {name!r}; allowed: {', '.join(keys)}"


def fmt(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _first_line(error: BaseException) -> str:
    lines = str(error).strip().splitlines()
    return lines[0] if lines else type(error).__name__


TITLES = {
    RUN: "run keys (one value each)",
    STATIC: "static fields (compiled in; a list makes one run per combination)",
    HPARAM: "hyperparameters (traced; a list makes a sweep in one compiled call)",
}


def help_text(
    program: str,
    keys: Mapping[str, Key],
    intro: str = "",
    defaults: Mapping[str, str] | None = None,
    notes: Sequence[str] = (),
    sections: Sequence[tuple[str, Sequence[Key], Mapping[str, str]]] | None = None,
) -> str:
    """Every key with its default and its meaning; ``defaults`` overrides the shown
    default of a key (e.g. with each agent's own). ``sections``: the keys under
    titles of their own, ``(title, keys, shown defaults)`` each (a key may be in
    several, with the text of each); else one section per group (:data:`TITLES`)."""
    if sections is None:
        sections = [
            (title, [key for key in keys.values() if key.group == group], {})
            for group, title in TITLES.items()
        ]
    lines = [f"usage: python -m {program} key=value ...", ""]
    lines += intro.strip().splitlines()
    for title, section_keys, shown in sections:
        if section_keys:
            lines += ["", f"{title}:"]
        for key in section_keys:
            default = {**(defaults or {}), **shown}.get(key.name, fmt(key.default))
            setting = f"{key.name}={default}"
            wrapped = textwrap.wrap(key.help.replace("``", ""), 56) or [""]
            if len(setting) > 28:  # a long default: the meaning on lines of its own
                lines.append(f"  {setting}")
                setting = ""
            lines.append(f"  {setting:28s}  {wrapped[0]}")
            lines += [f"  {'':28s}  {line}" for line in wrapped[1:]]
    for note in notes:
        lines += ["", *textwrap.wrap(note, 86)]
    return "\n".join(lines)
