"""``--set KEY=VALUE``: any setting of a run config, nested ones by a dotted path
(``field.group=O``, ``student.max_steps=4000``, ``sampler.rho=0.2``,
``occlusion_prob=0.4``), parsed by the field's annotated type; the fields' docstrings
are the help (``pipspose train settings``).
"""

from __future__ import annotations

import dataclasses
import difflib
import typing
from typing import Any

from pipspose.configs.serial import ConfigMixin, field_docs, field_types
from pipspose.errors import InputError

__all__ = ["apply_overrides", "parse_settings", "parse_value", "setting_rows"]

_TRUE, _FALSE = ("true", "yes", "on", "1"), ("false", "no", "off", "0")


def _type_name(hint: Any) -> str:
    if isinstance(hint, type):
        return hint.__name__
    return str(hint).replace("typing.", "")


def parse_value(hint: Any, text: str, key: str) -> Any:
    """``text`` as a value of the annotated type ``hint`` (``int``, ``float``, ``bool``,
    ``str``, ``tuple[...]`` written ``a,b,c``, ``X | None`` with ``none``).

    >>> parse_value(tuple[int, ...], "16,32", "field.channels"), parse_value(bool, "no", "k")
    ((16, 32), False)
    """
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin is not None and type(None) in args:
        if text.strip().lower() in ("none", "null", ""):
            return None
        rest = [a for a in args if a is not type(None)]
        return parse_value(rest[0], text, key) if len(rest) == 1 else text
    try:
        if hint is bool:
            low = text.strip().lower()
            if low not in _TRUE + _FALSE:
                raise ValueError(text)
            return low in _TRUE
        if hint is int:
            return int(text)
        if hint is float:
            return float(text)
        if hint is str:
            return text
        if origin is tuple:
            parts = [p for p in text.split(",") if p.strip()]
            if len(args) == 2 and args[1] is Ellipsis:
                return tuple(parse_value(args[0], p, key) for p in parts)
            if len(parts) != len(args):
                raise ValueError(text)
            return tuple(parse_value(a, p, key) for a, p in zip(args, parts))
    except ValueError:
        raise InputError(
            f"--set {key}={text}: expected a value of type {_type_name(hint)}"
        ) from None
    raise InputError(f"--set {key}: settings of type {_type_name(hint)} cannot be set")


def _leaves(cfg: ConfigMixin, prefix: str = "") -> dict[str, tuple[Any, Any, str]]:
    """``{dotted key: (type, value, doc)}`` of every non-config field, recursively."""
    out: dict[str, tuple[Any, Any, str]] = {}
    docs, hints = field_docs(type(cfg)), field_types(type(cfg))
    for f in dataclasses.fields(cfg):  # type: ignore[arg-type]
        v = getattr(cfg, f.name)
        if isinstance(v, ConfigMixin):
            out.update(_leaves(v, f"{prefix}{f.name}."))
        else:
            out[prefix + f.name] = (hints[f.name], v, docs.get(f.name, ""))
    return out


def setting_rows(cfg: ConfigMixin) -> list[tuple[str, str, str, str]]:
    """``(key, type, current value, doc)`` of every setting ``--set`` can change."""
    return [(k, _type_name(t), repr(v), d) for k, (t, v, d) in _leaves(cfg).items()]


def _set(cfg: Any, path: list[str], value: Any) -> Any:
    if len(path) == 1:
        return cfg.replace(**{path[0]: value})
    return cfg.replace(**{path[0]: _set(getattr(cfg, path[0]), path[1:], value)})


def _key_value(item: str, keys: list[str], listing: str) -> tuple[str, str]:
    """``(key, text)`` of one ``KEY=VALUE`` item whose key is one of ``keys``."""
    key, sep, text = item.partition("=")
    key = key.strip()
    if not sep or not key:
        raise InputError(f"--set expects KEY=VALUE, got {item!r}")
    if key not in keys:
        near = difflib.get_close_matches(key, keys, n=3)
        hint = f"; did you mean {', '.join(near)}?" if near else ""
        raise InputError(f"--set {key}: no such setting{hint} ({listing} lists them)")
    return key, text


def apply_overrides(cfg: ConfigMixin, items: list[str]) -> Any:
    """``cfg`` with every ``KEY=VALUE`` of ``items`` applied in order (each validated by
    the config's own checks).

    >>> from pipspose.configs.run_presets import run_preset
    >>> cfg = apply_overrides(run_preset("tiny"), ["field.group=O", "student.max_steps=9"])
    >>> cfg.field.group, cfg.student.max_steps
    ('O', 9)
    """
    leaves = _leaves(cfg)
    for item in items:
        key, text = _key_value(item, list(leaves), "`pipspose train settings`")
        cfg = _set(cfg, key.split("."), parse_value(leaves[key][0], text, key))
    return cfg


def parse_settings(cls: type, items: list[str], listing: str) -> dict[str, Any]:
    """``{field: value}`` of a flat settings dataclass ``cls`` from ``KEY=VALUE`` items
    (later items win), each parsed by the field's annotated type; ``listing`` names
    where the keys are listed (for the error on an unknown key).

    >>> from dataclasses import dataclass
    >>> @dataclass
    ... class S:
    ...     k: int = 1
    ...     mode: str = "a"
    >>> parse_settings(S, ["k=3", "mode=b"], "S")
    {'k': 3, 'mode': 'b'}
    """
    hints = field_types(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    out: dict[str, Any] = {}
    for item in items:
        key, text = _key_value(item, names, listing)
        out[key] = parse_value(hints[key], text, key)
    return out
