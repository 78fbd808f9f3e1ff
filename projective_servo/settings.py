"""Settings declared once: a dataclass field carries its name, description, range and default.

The idea of generate_parameter_library (moveit_servo's parameter schema), written as dataclass field
metadata since that library has no wheel. A settings dataclass (the core's
:class:`~projective_servo.servo.ServoConfig`, or a node's own settings class under
:mod:`projective_servo.nodes`) declares each field with :func:`setting`; from that one declaration

* the node declares its ROS parameter (name, description, range, read-only; :mod:`.nodes.parameters`),
* the node builds the typed config from the parameter values (:func:`build`),
* ``config/<executable>.yaml`` is checked against the declared defaults (test/nodes/test_parameters.py),
* the Python API has the same default as the node.

How to add a setting: add one field with :func:`setting` to the dataclass the code that uses it
reads (``ServoConfig`` for the controller, the node's ``*Settings`` class for a node-only one), and
its line (with the default, or a comment saying why it differs) to the node's YAML. Nothing else.

"None" has one spelling per kind of value, on the ROS side: ``''`` for a string, ``[]`` for an
array, ``0`` for a number; a field declared ``optional`` maps it to ``None`` in Python (and a
``None`` default to it). Values are taken as users type them: an integer where a float is
expected (``gain:=4``), integer arrays (rclpy hands them as ``array.array``) where float arrays
are expected.

Pure Python: no rclpy here, so the core may use it.

>>> @dataclass(frozen=True)
... class Example:
...     gain: float = setting(4.0, 'the gain, 1/s', range=(0.0, 10.0))
...     limits: tuple | None = setting(None, 'limits, rad; [] = none', kind='float[]')
>>> build(Example, {'gain': 2, 'limits': []})
Example(gain=2.0, limits=None)
>>> build(Example, {'gain': 11.0})
Traceback (most recent call last):
    ...
projective_servo.settings.SettingError: gain: 11.0 is out of its range [0, 10]
"""
from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from .errors import InputError

__all__ = ['KINDS', 'Setting', 'SettingError', 'build', 'default_of', 'rename_fields', 'setting', 'settings_of']

#: the kinds of value a setting holds, and what a ROS parameter of that kind holds
KINDS = ('bool', 'int', 'float', 'str', 'int[]', 'float[]', 'str[]')
_EMPTY = {'bool': False, 'int': 0, 'float': 0.0, 'str': '', 'int[]': (), 'float[]': (), 'str[]': ()}
_KEY = 'projective_servo.setting'


class SettingError(InputError):
    """A setting's value is of the wrong kind or out of its range; the message names the setting."""


@dataclass(frozen=True)
class Setting:
    """One declared setting (read from a field's metadata by :func:`settings_of`).

    Attributes
    ----------
    field : str
        The dataclass field.
    name : str
        The ROS parameter name (the field's unless declared otherwise): what the user types.
    kind : str
        One of :data:`KINDS`.
    default : object
        The Python default (``None`` for an optional setting that is off by default).
    description : str
    range : tuple (lo, hi) or None
        Inclusive bounds of the value (of each element for an array).
    read_only : bool
        Fixed after start-up (a change needs a restart).
    optional : bool
        The kind's empty value (``''``, ``[]``, ``0``) means ``None``.
    """

    field: str
    name: str
    kind: str
    default: Any
    description: str
    range: tuple | None = None
    read_only: bool = False
    optional: bool = False

    @property
    def ros_default(self):
        """The default as a ROS parameter value (lists for arrays, the empty value for None)."""
        value = _EMPTY[self.kind] if self.default is None else self.default
        return list(value) if self.kind.endswith('[]') else value

    def parse(self, value):
        """The Python value of a ROS parameter value; SettingError naming :attr:`name`."""
        kind = self.kind
        if kind.endswith('[]'):
            if value is None:           # rcl reads `[]` in a YAML file as a parameter not set
                value = ()
            if isinstance(value, (str, bytes)) or not hasattr(value, '__iter__'):
                raise SettingError(f'{self.name}: expected a list of {kind[:-2]} values, got {value!r}')
            items = tuple(self._check(_coerce(self.name, kind[:-2], v)) for v in value)
            return None if self.optional and not items else items
        out = _coerce(self.name, kind, value)
        return None if self.optional and out == _EMPTY[kind] else self._check(out)

    def _check(self, v):
        if self.range is not None and not self.range[0] <= v <= self.range[1]:
            raise SettingError(f'{self.name}: {v!r} is out of its range [{self.range[0]:g}, {self.range[1]:g}]')
        return v


def _coerce(name: str, kind: str, v):
    """``v`` as a value of ``kind`` (an integer is a float too); SettingError naming ``name``."""
    if kind == 'bool':
        if not isinstance(v, bool):
            raise SettingError(f'{name}: expected true or false, got {v!r}')
        return v
    if kind == 'str':
        if not isinstance(v, str):
            raise SettingError(f'{name}: expected a string, got {v!r}')
        return v
    if isinstance(v, bool) or not isinstance(v, (int, float)) or (kind == 'int' and not isinstance(v, int)):
        raise SettingError(f'{name}: expected {"an integer" if kind == "int" else "a number"}, got {v!r}')
    if kind == 'int':
        return int(v)
    if math.isnan(v):
        raise SettingError(f'{name}: expected a number, got nan')
    return float(v)


def setting(default=dataclasses.MISSING, description: str = '', *, range: tuple | None = None,  # noqa: A002
            kind: str | None = None, name: str | None = None, read_only: bool = False, optional: bool = False,
            ros_default=dataclasses.MISSING):
    """A dataclass field declaring a setting (see the module docstring).

    Parameters
    ----------
    default : object
        The default; a tuple for an array (dataclass defaults must be immutable); ``None`` for an
        optional setting that is off by default. Omitted for a field the Python API requires
        (then ``ros_default`` is the node's default).
    description : str
        What it does, its unit, and what its empty value means if it has one.
    range : (lo, hi), optional
        Inclusive bounds (of each element for an array).
    kind : str, optional
        One of :data:`KINDS`; inferred from the default when it is not None.
    name : str, optional
        The ROS parameter name when it differs from the field's.
    read_only, optional : bool
        See :class:`Setting`.
    """
    sample = ros_default if default is dataclasses.MISSING else default
    if kind is None:
        kind = _kind_of(sample)
    if kind not in KINDS:
        raise ValueError(f'setting kind {kind!r} is not one of {KINDS}')
    meta = {_KEY: {'kind': kind, 'description': description, 'range': range, 'name': name,
                   'read_only': read_only, 'optional': optional or default is None,
                   'ros_default': sample}}
    if default is dataclasses.MISSING:
        return dataclasses.field(metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _kind_of(value) -> str:
    if isinstance(value, (tuple, list)):
        if not value:
            raise ValueError('an empty array default needs an explicit kind')
        return _kind_of(value[0]) + '[]'
    for t, k in ((bool, 'bool'), (int, 'int'), (float, 'float'), (str, 'str')):
        if isinstance(value, t):
            return k
    raise ValueError(f'cannot infer the kind of a setting from {value!r}; give kind=')


def default_of(cls, name: str):
    """The default of field ``name`` of dataclass ``cls``: a node's setting that configures a core
    dataclass without setting metadata takes its default from there, so that it is written once."""
    for f in dataclasses.fields(cls):
        if f.name == name:
            if f.default is dataclasses.MISSING:
                raise ValueError(f'{cls.__name__}.{name} has no default')
            return f.default
    raise ValueError(f'{cls.__name__} has no field {name}')


def settings_of(cls) -> tuple[Setting, ...]:
    """The settings a dataclass (class or instance) declares, in field order."""
    out = []
    for f in dataclasses.fields(cls):
        meta = f.metadata.get(_KEY)
        if meta is None:
            continue
        default = meta['ros_default'] if f.default is dataclasses.MISSING else f.default
        out.append(Setting(field=f.name, name=meta['name'] or f.name, kind=meta['kind'], default=default,
                           description=meta['description'], range=meta['range'], read_only=meta['read_only'],
                           optional=meta['optional']))
    return tuple(out)


def build(cls, values: Mapping[str, Any], **fixed):
    """An instance of the settings dataclass ``cls`` from ROS parameter values keyed by ROS name.

    Settings missing from ``values`` take their default; ``fixed`` gives fields directly. An
    invalid value raises :class:`SettingError` naming the parameter as the user typed it (an error
    of the dataclass's own validation that names a field is renamed to the parameter).
    """
    kwargs = dict(fixed)
    decl = settings_of(cls)
    for s in decl:
        if s.name in values:
            kwargs[s.field] = s.parse(values[s.name])
    try:
        return cls(**kwargs)
    except SettingError:
        raise
    except (InputError, TypeError, ValueError) as exc:
        raise SettingError(rename_fields(str(exc), decl)) from None


def rename_fields(text: str, decl) -> str:
    """``text`` with every field name of a renamed setting replaced by its ROS name."""
    for s in decl:
        if s.name != s.field:
            text = re.sub(rf'\b{re.escape(s.field)}\b', s.name, text)
    return text
