"""The configuration and command-line layer shared by every ``vitas`` subcommand.

* One ``key=value`` grammar for method, env and policy options: ``parse_kv``.
* One set of validators: ``check`` (raise a ValueError that names the field, its bad value and
  what is allowed) and the range helpers built on it.
* One way to turn a typed dataclass into a command line: ``parse_cli`` (tyro; each field's
  docstring is its ``--help`` text).
* One set of exit codes for every command (listed in the README): ``EXIT_OK`` 0,
  ``EXIT_BAD_INPUT`` 2 (bad flags, bad config values, missing or corrupt files),
  ``EXIT_NON_FINITE`` 3 (training stopped on a non-finite loss), ``EXIT_INTERRUPTED`` 130
  (Ctrl-C; the run folder can be resumed). ``run_command`` maps exceptions to them.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from collections.abc import Callable, Iterable
from typing import Any, TypeVar

EXIT_OK = 0
EXIT_BAD_INPUT = 2
EXIT_NON_FINITE = 3
EXIT_INTERRUPTED = 130

T = TypeVar("T")


class NonFiniteLoss(RuntimeError):
    """Training stopped because a loss or gradient became non-finite (exit code 3)."""


# ---------------------------------------------------------------------------------------------
# key=value options
# ---------------------------------------------------------------------------------------------
_LITERALS = {"True": True, "False": False, "None": None, "true": True, "false": False, "null": None}


def parse_value(text: str) -> Any:
    """One option value: JSON (numbers, true/false/null, lists, objects), ``True``/``False``/
    ``None``, else the plain string."""
    if text in _LITERALS:
        return _LITERALS[text]
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def split_names(value: Any, all_names: tuple[str, ...] | None = None) -> Any:
    """A list-of-names option in its ``key=value`` text form as a tuple: ``"a,b"`` or
    ``"[a, b]"`` -> ``("a", "b")`` (blanks dropped); ``"all"`` -> ``all_names`` when given.
    Any other value (a list from JSON, a tuple, a bad type) is returned unchanged for the
    caller's own check."""
    if not isinstance(value, str):
        return value
    if all_names is not None and value == "all":
        return tuple(all_names)
    return tuple(n.strip() for n in value.strip("[]").split(",") if n.strip())


def format_value(value: Any) -> str:
    """The text ``parse_value`` reads back as ``value`` (the right side of ``k=<this>``): a
    string as itself unless it would read back as something else ("5", "true"), then quoted
    JSON; anything else as JSON (tuples become lists)."""
    if isinstance(value, str) and parse_value(value) == value:
        return value
    return json.dumps(value)


def parse_kv(items: Iterable[str], what: str) -> dict[str, Any]:
    """``("k=5", "tau=0.1", "variant=paper")`` -> ``{"k": 5, "tau": 0.1, "variant": "paper"}``.

    ``what`` names the flag in error messages. A later entry overrides an earlier one.
    Raises ValueError on an item without ``=`` or with a key that is not an identifier.
    """
    out: dict[str, Any] = {}
    for item in items:
        if not isinstance(item, str) or "=" not in item:
            raise ValueError(f"{what}: {item!r} is not of the form key=value")
        k, v = item.split("=", 1)
        k = k.strip()
        if not k.isidentifier():
            raise ValueError(f"{what}: {k!r} is not a valid option name")
        out[k] = parse_value(v)
    return out


# ---------------------------------------------------------------------------------------------
# config dataclasses <-> JSON (config.json of a run folder)
# ---------------------------------------------------------------------------------------------
def config_to_dict(cfg: Any) -> dict[str, Any]:
    """A config dataclass as JSON-ready values (tuples become lists)."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(cfg).items()}


def config_from_dict(cls: type[T], d: dict[str, Any], what: str = "config") -> T:
    """Inverse of ``config_to_dict``: ``cls(**d)`` with lists turned back into tuples for the
    fields whose default is a tuple; an unknown field is a ValueError listing the valid ones.

    A field the class once had is listed in its ``REMOVED_FIELDS`` (name -> (the value that
    meant today's behaviour, why it went)): a stored config holding that value loads (the field
    is dropped: same behaviour), any other value is a ValueError saying this version cannot
    rebuild that run. So run folders written before a removal stay evaluable and resumable.
    """
    flds = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    d = dict(d)
    for name, (neutral, why) in getattr(cls, "REMOVED_FIELDS", {}).items():
        if name in d and name not in flds:
            v = d.pop(name)
            if v != neutral:
                raise ValueError(
                    f"{what} field {name}={v!r} was removed from vitas ({why}); this version "
                    f"cannot rebuild that run: only {name}={neutral!r} (the behaviour it kept) loads"
                )
    unknown = sorted(set(d) - set(flds))
    if unknown:
        raise ValueError(f"unknown {what} field(s) {unknown}; valid: {sorted(flds)}")
    out = dict(d)
    for k, v in out.items():
        if isinstance(flds[k].default, tuple) and isinstance(v, list):
            out[k] = tuple(v)
    return cls(**out)


# ---------------------------------------------------------------------------------------------
# validators
# ---------------------------------------------------------------------------------------------
def check(cond: bool, name: str, value: Any, allowed: str) -> None:
    """Raise ``ValueError("name=value is invalid; allowed: ...")`` unless ``cond``."""
    if not cond:
        raise ValueError(f"{name}={value!r} is invalid; allowed: {allowed}")


def is_int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def is_real(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def check_int(name: str, value: Any, lo: int | None = None, hi: int | None = None) -> int:
    """An integer in ``[lo, hi]`` (either bound may be None)."""
    ok = is_int(value) and (lo is None or value >= lo) and (hi is None or value <= hi)
    check(ok, name, value, _range("an integer", lo, hi))
    return int(value)


def check_float(
    name: str, value: Any, lo: float | None = None, hi: float | None = None,
    lo_open: bool = False, hi_open: bool = False,
) -> float:
    """A finite real in the range given by ``lo``/``hi`` (open ends with ``*_open``)."""
    ok = is_real(value)
    if ok and lo is not None:
        ok = value > lo if lo_open else value >= lo
    if ok and hi is not None:
        ok = value < hi if hi_open else value <= hi
    check(ok, name, value, _range("a finite number", lo, hi, lo_open, hi_open))
    return float(value)


def check_choice(name: str, value: Any, choices: Iterable[Any]) -> Any:
    choices = tuple(choices)
    check(value in choices, name, value, " | ".join(map(str, choices)))
    return value


def _range(kind: str, lo: Any, hi: Any, lo_open: bool = False, hi_open: bool = False) -> str:
    if lo is not None and hi is not None:
        return f"{kind} in {'(' if lo_open else '['}{lo}, {hi}{')' if hi_open else ']'}"
    if lo is not None:
        return f"{kind} {'>' if lo_open else '>='} {lo}"
    if hi is not None:
        return f"{kind} {'<' if hi_open else '<='} {hi}"
    return kind


# ---------------------------------------------------------------------------------------------
# command lines
# ---------------------------------------------------------------------------------------------
def parse_cli(cls: type[T], argv: list[str], prog: str, description: str, default: T | None = None) -> T:
    """Parse ``argv`` into dataclass ``cls`` with tyro (flags ``--field-name``; the field
    docstrings are the help). ``default`` is an instance whose values are the flags' defaults.
    A bad flag exits with code 2 (tyro / argparse)."""
    import tyro

    kw = {} if default is None else {"default": default}
    return tyro.cli(cls, args=argv, prog=prog, description=description, **kw)


def run_command(prog: str, fn: Callable[[], int | None], resume_hint: str | None = None) -> int:
    """Run a command's body and map failures to the shared exit codes.

    ValueError (bad input, including vitas.checkpoint.CheckpointError) -> 2 with
    ``"{prog}: error: ..."`` on stderr; NonFiniteLoss -> 3; KeyboardInterrupt -> 130 (with
    ``resume_hint`` when given). Other exceptions propagate (a bug should show its traceback).
    """
    try:
        return int(fn() or 0)
    except NonFiniteLoss as e:
        print(f"{prog}: stopped: {e}", file=sys.stderr)
        return EXIT_NON_FINITE
    except (ValueError, FileNotFoundError, NotADirectoryError, IsADirectoryError) as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"{prog}: interrupted" + (f"; {resume_hint}" if resume_hint else ""), file=sys.stderr)
        return EXIT_INTERRUPTED
