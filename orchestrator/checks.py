"""The checks of a value a user gives, written once for every way of giving it: a flag of ``cdl-cosim`` (text), a
value of ``cdl-cosim sweep --set`` (text) and a keyword or key of the Python API (a Python value).

Each check raises :class:`BadValue` with the words the CLI prints after a flag's name (``must be >= 1 (got 0)``,
``'2.5' is not an integer``); the caller names the value in its own words (argparse: ``argument --vehicles: ...``;
the API: ``vehicles: ...``, ``set('simulation.step'): ...``). Text is parsed first (``'abc' is not a number``); a
Python value must already be a number (a ``str`` or a ``bool`` is not one), and is shown as Python writes it.
The domain of the scenario's numbers (``simulation.step > 0``, ``t_learn >= 0``, ...) is the pydantic schema's
(:class:`orchestrator.scenario.Simulation`); a test holds :data:`SIMULATION` to it. Imports nothing heavy: the CLI's
parser uses it.
"""
from __future__ import annotations

import math
import numbers
from typing import Callable, Sequence

__all__ = ["BadValue", "count", "positive", "nonnegative", "finite", "whole", "choice", "SIMULATION", "key_check",
           "from_text", "integer_from_text"]


class BadValue(ValueError):
    """A value outside its domain or of the wrong kind; the message does not name it (its caller does)."""


def _number(value, shown: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise BadValue(f"{shown} is not a number")
    return float(value)


def count(value, shown: str = None) -> int:
    """An integer >= 1 (a fleet's size, a vehicle, a number of jobs)."""
    shown = repr(value) if shown is None else shown
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise BadValue(f"{shown} is not an integer")
    if value < 1:
        raise BadValue(f"must be >= 1 (got {shown})")
    return int(value)


def positive(value, shown: str = None) -> float:
    """A finite number > 0."""
    shown = repr(value) if shown is None else shown
    v = _number(value, shown)
    if not (v > 0 and math.isfinite(v)):
        raise BadValue(f"must be a finite number > 0 (got {shown})")
    return v


def nonnegative(value, shown: str = None) -> float:
    """A finite number >= 0."""
    shown = repr(value) if shown is None else shown
    v = _number(value, shown)
    if not (v >= 0 and math.isfinite(v)):
        raise BadValue(f"must be a finite number >= 0 (got {shown})")
    return v


def finite(value, shown: str = None) -> float:
    """Any finite number (an FMU parameter: its own domain is checked when the scenario is resolved)."""
    shown = repr(value) if shown is None else shown
    v = _number(value, shown)
    if not math.isfinite(v):
        raise BadValue(f"must be a finite number (got {shown})")
    return v


def whole(value, shown: str = None) -> int:
    """A whole number >= 0 (an Integer parameter of the sensor; 2.0 is 2, as a sweep's values are numbers)."""
    shown = repr(value) if shown is None else shown
    v = _number(value, shown)
    if not (math.isfinite(v) and v >= 0 and v == int(v)):
        raise BadValue(f"must be a whole number >= 0 (got {shown})")
    return int(v)


def choice(value, choices: Sequence, shown: str = None):
    """One of ``choices`` (argparse's words)."""
    shown = repr(value) if shown is None else shown
    kind = str if isinstance(choices[0], str) else numbers.Integral
    if isinstance(value, bool) or not isinstance(value, kind) or value not in choices:
        raise BadValue(f"invalid choice: {shown} (choose from {', '.join(repr(c) for c in choices)})")
    return value


#: the domain of each number of ``[simulation]`` that a flag, a sweep's ``--set`` and ``Scenario.set`` give
SIMULATION = {"step": positive, "t_learn": nonnegative, "t_exp": nonnegative, "wbar_window": positive,
              "output_interval": positive, "checkpoint_every": positive}


def key_check(key: str) -> Callable:
    """The check of a value of a sweep's key (``simulation.<s>``, ``sensor.<s>``, ``plant.<p>``, ...; the key itself
    checked by :func:`orchestrator.sweep.check_key`)."""
    group, _, name = key.partition(".")
    if group == "simulation":
        return SIMULATION[name]
    if group == "sensor":
        from cdl_fmu.slaves.interface import SENSOR_INTEGERS

        return whole if name in SENSOR_INTEGERS else nonnegative
    return finite


def from_text(check: Callable, text: str):
    """``check`` of a number given as text (a flag, a ``--set`` value): ``'abc' is not a number`` when it is none."""
    try:
        value = float(text)
    except ValueError:
        raise BadValue(f"'{text.strip()}' is not a number") from None
    return check(value, text.strip())


def integer_from_text(check: Callable, text: str):
    """``check`` of an integer given as text: ``'2.5' is not an integer`` when it is none."""
    try:
        value = int(text)
    except ValueError:
        raise BadValue(f"'{text}' is not an integer") from None
    return check(value, text)
