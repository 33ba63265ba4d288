"""The one serialisation of every config dataclass: :class:`ConfigMixin` gives
``replace``, ``to_dict`` (JSON-able: nested configs as dicts, tuples as lists) and
``from_dict`` (the inverse, typed from the field annotations; unknown keys are an
error), and :func:`field_docs` reads each field's docstring (the ``--set`` help).
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import textwrap
import types
import typing
from typing import Any, ClassVar, TypeVar

from pipspose.errors import InputError

__all__ = ["ConfigMixin", "field_docs", "field_types"]

C = TypeVar("C", bound="ConfigMixin")


def _plain(v: Any) -> Any:
    if isinstance(v, ConfigMixin):
        return v.to_dict()
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {f.name: _plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
    if isinstance(v, tuple | list):
        return [_plain(x) for x in v]
    return v


def _typed(hint: Any, v: Any) -> Any:
    """``v`` (from JSON) as the annotated type: nested configs rebuilt, lists as tuples."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        kinds = [a for a in typing.get_args(hint) if a is not type(None)]
        return v if v is None or len(kinds) != 1 else _typed(kinds[0], v)
    if isinstance(hint, type) and dataclasses.is_dataclass(hint) and isinstance(v, dict):
        if issubclass(hint, ConfigMixin):
            return hint.from_dict(v)
        return hint(**v)
    if origin is tuple and isinstance(v, list | tuple):
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_typed(args[0], x) for x in v)
        return tuple(v)
    return v


_TYPES: dict[type, dict[str, Any]] = {}
_DOCS: dict[type, dict[str, str]] = {}


def field_types(cls: type) -> dict[str, Any]:
    """``{field name: resolved annotation}`` of a config dataclass (cached)."""
    if cls not in _TYPES:
        _TYPES[cls] = typing.get_type_hints(cls)
    return _TYPES[cls]


class ConfigMixin:
    """``replace`` / ``to_dict`` / ``from_dict`` for a (frozen) config dataclass.

    ``LATER_KEYS`` (a class attribute) lists settings added after checkpoints were
    first written, with their defaults: ``to_dict`` leaves them out where they are at
    that default, so older checkpoints and run folders still compare equal.
    """

    LATER_KEYS: ClassVar[dict[str, Any]] = {}

    def replace(self: C, **changes: Any) -> C:
        """A copy with some fields changed (validated again by ``__post_init__``)."""
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (nested configs as dicts, tuples as lists)."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            v = getattr(self, f.name)
            if f.name in self.LATER_KEYS and v == self.LATER_KEYS[f.name]:
                continue
            out[f.name] = _plain(v)
        return out

    @classmethod
    def from_dict(cls: type[C], d: dict[str, Any]) -> C:
        """Inverse of :meth:`to_dict`; unknown keys are an error, not ignored."""
        if not isinstance(d, dict):
            raise InputError(f"{cls.__name__} must be read from a dict, got {type(d).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
        unknown = sorted(set(d) - names)
        if unknown:
            raise InputError(
                f"unknown {cls.__name__} keys {unknown}; expected a subset of {sorted(names)}"
            )
        hints = field_types(cls)
        return cls(**{k: _typed(hints[k], v) for k, v in d.items()})


def field_docs(cls: type) -> dict[str, str]:
    """``{field name: its docstring}`` (the string literal under the field in the class
    body, joined to one line); fields without one are left out.

    >>> from pipspose.configs.field_presets import FieldConfig
    >>> field_docs(FieldConfig)["neighbors"][:20]
    'K, the kNN receptive'
    """
    if cls in _DOCS:
        return _DOCS[cls]
    try:
        src = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):
        return {}
    body = ast.parse(src).body[0]
    out: dict[str, str] = {}
    stmts = getattr(body, "body", [])
    for a, b in zip(stmts, stmts[1:]):
        if (
            isinstance(a, ast.AnnAssign)
            and isinstance(a.target, ast.Name)
            and isinstance(b, ast.Expr)
            and isinstance(b.value, ast.Constant)
            and isinstance(b.value.value, str)
        ):
            out[a.target.id] = " ".join(b.value.value.split())
    _DOCS[cls] = out
    return out
