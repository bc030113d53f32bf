"""A saved configuration read back as strictly as the command line: one schema for both.

`decode(cls, data)` rebuilds a (nested) config dataclass from JSON. Every field is checked
against its default's type (a bool is not a number, a number is finite), a field its class
gives a physical range (`RANGES`: lowest, highest, why: a robot's lengths, masses, friction,
time steps) must lie in it, any other field with a positive default must stay positive and
within `SCALE_BAND` times of that default, and a field that has
a command-line flag is checked by that flag's own argparse type and choices (`FIELD_CHECKS`),
so `config.json` can hold nothing the flags would refuse. Errors name the field, one line.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import types
import typing


class SchemaError(ValueError):
  """A saved value the flags would refuse: the message names the field."""


# (dataclass name, field) -> check(value) raising ValueError / ArgumentTypeError; filled by
# `register` from the modules that own the fields (task, tabular, spec) and their flags.
FIELD_CHECKS: dict[tuple[str, str], typing.Callable] = {}
SCALE_BAND = 1000.0


def register(cls_name: str, field: str, check) -> None:
  FIELD_CHECKS[(cls_name, field)] = check


def one_of(choices):
  def check(v):
    if v not in choices:
      raise ValueError(f"must be one of {', '.join(map(str, choices))}, got {v!r}")
  return check


def by_flag_type(arg_type):
  """A check from an argparse type: the saved value must pass as the flag's text would."""
  def check(v):
    try:
      # A list is the text of a comma-separated flag (--member-temperatures 0.2,1).
      parsed = arg_type(",".join(map(str, v)) if isinstance(v, list) else str(v))
    except (argparse.ArgumentTypeError, ValueError, TypeError) as e:
      raise ValueError(str(e)) from None
    # The flag's text "8" is a count; the saved "8" is a string, which the code would compare
    # with numbers. JSON keeps the kind: an int where the flag makes one (a float may hold an
    # int), a list where it makes a list.
    if isinstance(parsed, (bool, int, float, list)) and not (
        type(v) is type(parsed) or (type(parsed) is float and type(v) is int)):
      kind = {"int": "an integer", "float": "a number", "bool": "true or false",
              "list": "a list"}[type(parsed).__name__]
      raise ValueError(f"expected {kind}, got {v!r}")
  return check


def _optional(annotation) -> tuple[bool, typing.Any]:
  args = typing.get_args(annotation)
  if typing.get_origin(annotation) in (typing.Union, types.UnionType) and type(None) in args:
    rest = [a for a in args if a is not type(None)]
    return True, rest[0] if rest else typing.Any
  return False, annotation


def _scalar(v, kind, where: str):
  if kind is bool:
    if not isinstance(v, bool):
      raise SchemaError(f"{where}: expected true or false, got {v!r}")
  elif kind is int:
    if isinstance(v, bool) or not isinstance(v, int):
      raise SchemaError(f"{where}: expected an integer, got {v!r}")
  elif kind is float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
      raise SchemaError(f"{where}: expected a finite number, got {v!r}")
    v = float(v)
  elif kind is str:
    if not isinstance(v, str):
      raise SchemaError(f"{where}: expected a string, got {v!r}")
  return v


def _kind(annotation, default):
  if annotation in (bool, int, float, str):
    return annotation
  return type(default) if default is not None else float


def _dataclass_kinds(annotation, default) -> list[type]:
  """The dataclasses a field may hold: its default's, then the others of a union
  (`WorldConfig.robot`: physics v4 or v3)."""
  others = [a for a in typing.get_args(annotation) if dataclasses.is_dataclass(a)]
  return [type(default)] + [a for a in others if a is not type(default)]


def _decode_one_of(kinds: list[type], data, where: str):
  """The first of `kinds` that decodes `data`; the default kind's error if none does."""
  first = None
  for kind in kinds:
    try:
      return decode(kind, data, where)
    except SchemaError as e:
      first = first or e
  raise first


def _in_range(v, physical: tuple[float, float, str], where: str) -> None:
  lo, hi, why = physical
  if not lo <= v <= hi:
    raise SchemaError(f"{where}: {v:g} is outside {lo:g} to {hi:g} ({why}); not a physical "
                      "value")


def decode(cls, data, where: str = ""):
  """An instance of dataclass `cls` from a JSON dict; missing fields take their defaults (runs
  saved before a field existed still load), unknown ones are refused."""
  if not isinstance(data, dict):
    raise SchemaError(f"{where or cls.__name__}: expected an object, got {type(data).__name__}")
  fields = {f.name: f for f in dataclasses.fields(cls)}
  unknown = sorted(set(data) - set(fields))
  if unknown:
    raise SchemaError(f"{where + '.' if where else ''}{unknown[0]}: unknown field")
  hints = typing.get_type_hints(cls)
  defaults = cls()
  values = {}
  for name, v in data.items():
    at = f"{where}.{name}" if where else name
    default = getattr(defaults, name)
    optional, annotation = _optional(hints[name])
    if dataclasses.is_dataclass(default):
      values[name] = _decode_one_of(_dataclass_kinds(hints[name], default), v, at)
      continue
    if v is None:
      if not optional:
        raise SchemaError(f"{at}: must not be null")
      values[name] = None
      continue
    physical = getattr(cls, "RANGES", {}).get(name)
    if isinstance(default, tuple) or typing.get_origin(annotation) is tuple:
      if not isinstance(v, (list, tuple)):
        raise SchemaError(f"{at}: expected a list, got {v!r}")
      elem = (typing.get_args(annotation) or (float,))[0]
      elem = _kind(elem, default[0] if default else None)
      v = tuple(_scalar(x, elem, f"{at}[{k}]") for k, x in enumerate(v))
      if physical:
        for k, x in enumerate(v):
          _in_range(x, physical, f"{at}[{k}]")
    else:
      v = _scalar(v, _kind(annotation, default), at)
      if physical:
        _in_range(v, physical, at)
      elif isinstance(default, (int, float)) and not isinstance(default, bool) and default > 0:
        if v <= 0:
          raise SchemaError(f"{at}: must be more than 0, got {v}")
        # A positive quantity (a mass, a length, a time step, a friction, a count) more than
        # SCALE_BAND times away from the robot's or the method's own figure is a typo, not
        # a robot: MuJoCo would step it into NaN or hang, and the run would look done.
        if not default / SCALE_BAND <= v <= default * SCALE_BAND:
          raise SchemaError(f"{at}: {v} is more than {SCALE_BAND:g} times from its default "
                            f"{default}; not a physical value")
    check = FIELD_CHECKS.get((cls.__name__, name))
    if check is not None:
      try:
        check(v)
      except (ValueError, argparse.ArgumentTypeError) as e:
        raise SchemaError(f"{at}: {e}") from None
    values[name] = v
  try:
    return cls(**values)
  except (TypeError, ValueError) as e:
    raise SchemaError(f"{where or cls.__name__}: {e}") from None
