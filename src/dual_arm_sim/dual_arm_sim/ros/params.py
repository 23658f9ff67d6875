"""The suite's one way to declare, document and check node parameters.

Each node lists its parameters once, as a table of `ParamSpec` (name, default, range, description,
read-only). From that table come the ROS declaration (a `ParameterDescriptor` with its
`FloatingPointRange` / `IntegerRange`, read-only where a change cannot apply), the `--help` text,
and one validator that runs on every set, at start-up and at run time. An override aimed at this
node that names no declared parameter is refused (`refuse_undeclared`): a typo such as
`n_taskz:=5` would otherwise be silently ignored. Start-up problems surface as one `ValueError`
line, which `run_node` prints before exiting with code 2.
"""
from __future__ import annotations

import math
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Collection, Sequence

import yaml
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                              ParameterUninitializedException)
from rclpy.node import Node
from rclpy.parameter import Parameter

HELP_FLAGS = ('-h', '--help')
# rclpy declares these on every node itself
BUILTIN_PARAMETERS = ('use_sim_time', 'start_type_description_service')


@dataclass(frozen=True)
class ParamSpec:
    """One node parameter.

    default: its value when not overridden; `list` for a string array (may be empty).
    minimum / maximum: inclusive bounds of a number (None = unbounded); `above_minimum` makes the
        lower bound exclusive ("> 0"), which a ROS range cannot say, so the validator adds it.
    choices: the accepted values of a string ('' choices = any string).
    read_only: read at start-up only (a change could not apply); run-time sets are refused.
    """

    name: str
    default: Any
    description: str
    minimum: float | None = None
    maximum: float | None = None
    above_minimum: bool = False
    choices: tuple[str, ...] = ()
    read_only: bool = False

    @property
    def is_float(self) -> bool:
        return isinstance(self.default, float)

    @property
    def is_int(self) -> bool:
        return isinstance(self.default, int) and not isinstance(self.default, bool)

    def range_text(self) -> str:
        """The valid values in interval notation, e.g. '(0, 100]'; '' when any value goes."""
        if self.choices:
            return '{' + ', '.join(self.choices) + '}'
        if self.minimum is None and self.maximum is None:
            return ''
        low = '-inf' if self.minimum is None else _number(self.minimum)
        high = 'inf' if self.maximum is None else _number(self.maximum)
        opening = '(' if self.above_minimum or self.minimum is None else '['
        closing = ')' if self.maximum is None else ']'
        return f'{opening}{low}, {high}{closing}'

    def check(self, value: Any) -> str:
        """'' when `value` is acceptable, else the reason (one line naming the parameter)."""
        if self.is_float or self.is_int:
            return self._check_number(value)
        if self.choices and value not in self.choices:
            return f'{self.name} must be one of {", ".join(self.choices)}, got {value!r}'
        return ''

    def _check_number(self, value: Any) -> str:
        wanted = (int, float) if self.is_float else (int,)
        if isinstance(value, bool) or not isinstance(value, wanted):
            kind = 'a number' if self.is_float else 'an integer'
            return f'{self.name} must be {kind}, got {value!r}'
        if self.is_float and not math.isfinite(value):
            return f'{self.name} must be finite, got {value}'
        too_low = self.minimum is not None and (value < self.minimum or
                                                (self.above_minimum and value == self.minimum))
        too_high = self.maximum is not None and value > self.maximum
        if too_low or too_high:
            return f'{self.name} must be in {self.range_text()}, got {value}'
        return ''

    def descriptor(self) -> ParameterDescriptor:
        """The ROS descriptor: ranges for tools (rqt, `ros2 param describe`) and rclpy's own checks.

        Floats are dynamically typed so that `-p time_scale:=2` (an integer) is accepted; the
        validator then checks the number and the range, which rclpy applies to doubles only.
        """
        text = self.description + (f' (range {self.range_text()})' if self.range_text() else '')
        descriptor = ParameterDescriptor(description=text, read_only=self.read_only,
                                         dynamic_typing=self.is_float)
        if self.is_float and (self.minimum is not None or self.maximum is not None):
            descriptor.floating_point_range = [FloatingPointRange(
                from_value=float(-math.inf if self.minimum is None else self.minimum),
                to_value=float(math.inf if self.maximum is None else self.maximum))]
        elif self.is_int and (self.minimum is not None or self.maximum is not None):
            descriptor.integer_range = [IntegerRange(
                from_value=int(-2**63 if self.minimum is None else self.minimum),
                to_value=int(2**63 - 1 if self.maximum is None else self.maximum))]
        return descriptor

    def ros_default(self) -> Any:
        """What `declare_parameter` takes: an empty list has no type of its own."""
        if isinstance(self.default, list) and not self.default:
            return Parameter.Type.STRING_ARRAY
        return self.default


def _number(value: float) -> str:
    return f'{value:g}'


def validator(specs: Sequence[ParamSpec]) -> Callable[[list[Parameter]], SetParametersResult]:
    """An on-set callback checking every parameter of the table, at declaration and at run time."""
    by_name = {spec.name: spec for spec in specs}

    def validate(params: list[Parameter]) -> SetParametersResult:
        for param in params:
            spec = by_name.get(param.name)
            reason = spec.check(param.value) if spec is not None else ''
            if reason:
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)
    return validate


def declare(node: Node, specs: Sequence[ParamSpec], argv: Sequence[str] | None = None,
            passed_on: Collection[str] = ()) -> dict[str, Any]:
    """Declare the table on `node` and return the values; ValueError (one line) when one is bad.

    The validator is added here, so it runs before any on-set callback the node added earlier
    (rclpy calls the last-added first). Nodes apply accepted changes in a post-set callback.
    `passed_on`: override names this node hands to others (bringup), so not refused here.
    """
    node.add_on_set_parameters_callback(validator(specs))
    for spec in specs:
        try:
            node.declare_parameter(spec.name, spec.ros_default(), spec.descriptor())
        except InvalidParameterValueException as error:
            raise ValueError(_one_line(error, spec)) from None
        except InvalidParameterTypeException as error:
            raise ValueError(str(error).rsplit(':', 1)[0]) from None
    refuse_undeclared(node, sys.argv if argv is None else argv, passed_on)
    return values(node, specs)


def _one_line(error: InvalidParameterValueException, spec: ParamSpec) -> str:
    """rclpy's "Invalid parameter value (V) for parameter. Reason: R: NAME" as R, naming NAME;
    rclpy's own range message (bounds as the descriptor stores them) in the table's words."""
    text, name = str(error), spec.name
    reason = text.split('Reason: ', 1)[-1]
    if reason.endswith(f': {name}'):
        reason = reason[:-len(name) - 2]
    out_of_range = re.search(r'out of range.*value: (\S+)$', reason)
    if out_of_range:
        value = (float if spec.is_float else int)(out_of_range.group(1))
        return spec.check(value) or reason
    return reason if name in reason else f'{name}: {reason}'


def values(node: Node, specs: Sequence[ParamSpec]) -> dict[str, Any]:
    """The current value of each parameter of the table (an unset string array is [])."""
    result = {}
    for spec in specs:
        try:
            result[spec.name] = node.get_parameter(spec.name).value
        except ParameterUninitializedException:
            result[spec.name] = []
        if result[spec.name] is None:
            result[spec.name] = []
    return result


# ---------------------------------------------------------------------- undeclared overrides
def ros_arguments(argv: Sequence[str]) -> list[str]:
    """The tokens inside `--ros-args ... [--]` sections of a command line."""
    tokens, inside = [], False
    for token in argv:
        if token == '--ros-args':
            inside = True
        elif token == '--' and inside:
            inside = False
        elif inside:
            tokens.append(token)
    return tokens


def command_line_overrides(argv: Sequence[str]) -> list[tuple[str, str]]:
    """(name, value as typed) of every `-p name:=value` of a command line's ROS arguments."""
    tokens = ros_arguments(argv)
    return [tuple(value.split(':=', 1)) for flag, value in zip(tokens, tokens[1:])
            if flag in ('-p', '--param') and ':=' in value]


def targeted_overrides(argv: Sequence[str], node_name: str) -> list[tuple[str, str]]:
    """(parameter name, where it came from) of every override aimed at this node by name.

    `-p name:=value` on the command line targets the process's node; a params-file section whose
    key names the node (`simulator`, `/simulator`, `/**/simulator`, `/cell1/simulator`) targets it.
    `/**` sections are shared by every node of the suite, so a name there that this node does not
    declare belongs to another node and is not refused.
    """
    found = [(name, f'-p {name}:={value}') for name, value in command_line_overrides(argv)]
    tokens = ros_arguments(argv)
    for flag, value in zip(tokens, tokens[1:]):
        if flag == '--params-file':
            found += [(name, value) for name in _file_parameters(Path(value), node_name)]
    return found


def _file_parameters(path: Path, node_name: str) -> list[str]:
    try:
        document = yaml.safe_load(path.read_text()) or {}
    except (OSError, yaml.YAMLError) as error:
        raise ValueError(f'params file {path}: {error}'.replace('\n', ' ')) from None
    names = []
    for key, section in document.items():
        if str(key).rstrip('/').split('/')[-1] == node_name and isinstance(section, dict):
            names += _flat_names(section.get('ros__parameters') or {})
    return names


def _flat_names(tree: dict, prefix: str = '') -> list[str]:
    names = []
    for key, value in tree.items():
        name = f'{prefix}{key}'
        names += _flat_names(value, name + '.') if isinstance(value, dict) else [name]
    return names


def refuse_undeclared(node: Node, argv: Sequence[str], passed_on: Collection[str] = ()) -> None:
    """ValueError naming the first override aimed at `node` that it does not declare."""
    for name, source in targeted_overrides(argv, node.get_name()):
        if not node.has_parameter(name) and name not in passed_on:
            raise ValueError(f'undeclared parameter {name!r} ({source}); {node.get_name()} '
                             f'declares: {", ".join(_declared(node))}')


def _declared(node: Node) -> list[str]:
    names = node.list_parameters([], 0).names
    return sorted(name for name in names if name not in BUILTIN_PARAMETERS)


# ---------------------------------------------------------------------- --help
def help_requested(argv: Sequence[str]) -> bool:
    """Whether -h / --help is among the program's own arguments (before any --ros-args)."""
    own = list(argv[1:])
    if '--ros-args' in own:
        own = own[:own.index('--ros-args')]
    return any(flag in own for flag in HELP_FLAGS)


def purpose_of(docstring: str | None) -> str:
    """A module docstring's first paragraph: what the executable is for."""
    return (docstring or '').strip().split('\n\n')[0].strip()


def help_text(executable: str, purpose: str, specs: Sequence[ParamSpec]) -> str:
    """--help: the purpose, how to set parameters, and the table with defaults and ranges."""
    lines = [f'usage: {executable} [--help] [--ros-args [-p NAME:=VALUE ...] [--params-file FILE] '
             '[-r __ns:=/NAMESPACE]]', '', purpose, '', 'parameters (name, default, valid values):']
    width = max((len(spec.name) for spec in specs), default=0)
    for spec in specs:
        flags = ' [read-only]' if spec.read_only else ''
        valid = spec.range_text() or 'any'
        lines.append(f'  {spec.name:<{width}}  {spec.default!r:<10}  {valid}{flags}')
        lines.append(f'  {"":<{width}}  {spec.description}')
    lines += ['', 'exit codes: 0 stopped cleanly (Ctrl-C, SIGTERM), 2 a bad parameter or configuration '
              '(one line on stderr)']
    return '\n'.join(lines)


def print_help_if_asked(argv: Sequence[str] | None, executable: str, purpose: str,
                        specs: Sequence[ParamSpec]) -> bool:
    """Print --help and return True when it was asked for (the caller then exits 0, starting nothing)."""
    if not help_requested(sys.argv if argv is None else argv):
        return False
    print(help_text(executable, purpose, specs))
    return True
