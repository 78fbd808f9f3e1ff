"""A node's ROS parameters from its settings dataclasses (:mod:`projective_servo.settings`).

Each setting is declared once, as a dataclass field with :func:`projective_servo.settings.setting`
(ROS name, description, range, default). A node hands its settings classes to
:class:`NodeParameters`, which

* declares one parameter per setting, with a ParameterDescriptor holding the description, the
  range and read-only flag (dynamically typed, so that values are taken as users type them: ``4``
  for a float, integer arrays for float arrays, ``[]`` for an array's "none"; the settings module
  checks the kind and range itself, with a message naming the parameter);
* builds the typed settings objects (:meth:`NodeParameters.get`); an invalid start-up value raises
  :class:`~projective_servo.settings.SettingError` naming the parameter, which
  :func:`projective_servo.nodes.running.run_node` turns into one log line and exit code 2;
* validates a change in the on-set callback (every settings object it touches is built, and the
  node's ``check`` callback sees them: a refusal changes nothing) and applies it in the post-set
  callback (the node's ``apply`` callback receives the rebuilt objects), the ros2/demos (jazzy)
  ``set_parameters_callback`` pattern: a refused change never leaves a node half-changed.

Adding a parameter: one field in the settings class (see :mod:`projective_servo.settings`) and its
line in ``config/<executable>.yaml``; nothing here changes.
"""
from __future__ import annotations

from collections.abc import Callable, Iterable

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.parameter import Parameter

from ..errors import ProjectiveServoError
from ..settings import Setting, SettingError, build, rename_fields, settings_of

__all__ = ['NONE_SPELLING', 'NodeParameters', 'descriptor', 'descriptor_of']

#: how a user says "none" for a setting of each kind (the settings module's one spelling per kind)
NONE_SPELLING = {'bool': 'false', 'int': '0', 'float': '0', 'str': "''", 'int[]': '[]', 'float[]': '[]', 'str[]': '[]'}


def descriptor(description: str, value_range=None, read_only: bool = False, **kwargs) -> ParameterDescriptor:
    """A ParameterDescriptor with a description and, given ``(lo, hi)``, an integer or float range."""
    d = ParameterDescriptor(description=description, read_only=read_only, **kwargs)
    if value_range is not None:
        lo, hi = value_range
        if isinstance(lo, int) and isinstance(hi, int) and not isinstance(lo, bool):
            d.integer_range = [IntegerRange(from_value=lo, to_value=hi, step=1)]
        else:
            d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
    return d


def descriptor_of(s: Setting) -> ParameterDescriptor:
    """The ParameterDescriptor of a declared setting (its kind and range also in ``additional_constraints``)."""
    scalar_range = s.range if s.range is not None and not s.kind.endswith('[]') else None
    if scalar_range is not None and s.optional:         # 0 = none is a value too
        scalar_range = (min(scalar_range[0], 0), max(scalar_range[1], 0))
    if scalar_range is not None and s.kind == 'float':
        scalar_range = tuple(float(v) for v in scalar_range)
    d = descriptor(s.description, scalar_range, read_only=s.read_only, dynamic_typing=True)
    constraints = [s.kind]
    if s.range is not None:
        each = 'each value ' if s.kind.endswith('[]') else ''
        constraints.append(f'{each}in [{s.range[0]:g}, {s.range[1]:g}]')
    if s.optional:
        constraints.append(f'{NONE_SPELLING[s.kind]} = none')
    d.additional_constraints = '; '.join(constraints)
    return d


class NodeParameters:
    """The parameters of ``node`` declared from ``schemas`` (settings dataclasses), built and kept current.

    Parameters
    ----------
    node : rclpy.node.Node
    schemas : iterable of dataclass types
        Their settings' ROS names must be distinct.
    fixed : dict, optional
        ``{schema: {field: value}}`` for fields given by the node rather than by a parameter.
    check : callable, optional
        ``check(values) -> None`` with ``values`` ``{schema: candidate object}``; raises
        ProjectiveServoError (or ValueError) to refuse a start-up value or a change.
    apply : callable, optional
        ``apply(values, changed)`` after a change was accepted: ``values`` as for ``check``,
        ``changed`` ``{schema: set of its parameter names that changed}``.
    """

    def __init__(self, node, schemas: Iterable[type], fixed: dict | None = None,
                 check: Callable | None = None, apply: Callable | None = None):
        self._node = node
        self._schemas = tuple(schemas)
        self._fixed = fixed or {}
        self._check = check
        self._apply = apply
        self._owner: dict[str, type] = {}
        self._declared = [s for schema in self._schemas for s in settings_of(schema)]
        for schema in self._schemas:
            for s in settings_of(schema):
                if s.name in self._owner:
                    raise ValueError(f'parameter {s.name} declared twice ({self._owner[s.name].__name__}, '
                                     f'{schema.__name__})')
                self._owner[s.name] = schema
                node.declare_parameter(s.name, s.ros_default, descriptor_of(s))
        self._values = self._build_all({})      # SettingError naming the parameter: no node
        if check is not None:
            self._run_check(self._values)
        node.add_on_set_parameters_callback(self._on_set)
        node.add_post_set_parameters_callback(self._on_post_set)

    @property
    def names(self) -> tuple:
        """Every declared parameter name."""
        return tuple(self._owner)

    def get(self, schema: type):
        """The current settings object of ``schema``."""
        return self._values[schema]

    def _build(self, schema: type, overrides: dict):
        values = {s.name: overrides[s.name] if s.name in overrides else self._node.get_parameter(s.name).value
                  for s in settings_of(schema)}
        return build(schema, values, **self._fixed.get(schema, {}))

    def _build_all(self, overrides: dict) -> dict:
        return {schema: self._build(schema, overrides) for schema in self._schemas}

    def _run_check(self, values: dict) -> None:
        try:
            self._check(values)
        except SettingError:
            raise
        except (ProjectiveServoError, ValueError, TypeError) as exc:
            raise SettingError(rename_fields(str(exc), self._declared)) from None

    def _on_set(self, params) -> SetParametersResult:
        changes = {p.name: p.value for p in params if p.name in self._owner}
        if not changes:
            return SetParametersResult(successful=True)
        unset = sorted(p.name for p in params if p.name in self._owner and p.type_ == Parameter.Type.NOT_SET)
        if unset:       # a dynamically typed parameter set to "not set" would be undeclared
            return SetParametersResult(successful=False, reason=f'{", ".join(unset)}: cannot be unset; '
                                                                'give a value (an empty list [] for none)')
        try:
            candidate = dict(self._values)
            for schema in {self._owner[n] for n in changes}:
                candidate[schema] = self._build(schema, changes)
            if self._check is not None:
                self._run_check(candidate)
        except SettingError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _on_post_set(self, params) -> None:
        changed: dict = {}
        for p in params:
            if p.name in self._owner:
                changed.setdefault(self._owner[p.name], set()).add(p.name)
        if not changed:
            return
        for schema in changed:
            self._values[schema] = self._build(schema, {})
        if self._apply is not None:
            self._apply(dict(self._values), changed)
