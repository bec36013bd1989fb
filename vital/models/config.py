"""Profiles and command-line overrides shared by every training stage.

Each stage has a config dataclass and a ``PROFILES`` dict {"paper": ..., "cpu": ...}. Any field can
be overridden as ``key=value`` (``--set lr_encoder=3e-5 --set cameras=wrist,front``); values are
parsed by the field's type and the dataclass validates them.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import types
import typing
from pathlib import Path


def with_overrides(config, overrides: list[str] | tuple[str, ...] | None, allowed: tuple[str, ...] | None = None,
                   refusal: str = "cannot be changed here"):
    """A copy of dataclass ``config`` with ``key=value`` overrides applied. With ``allowed``, a key
    outside it is refused as "<key> <refusal> (allowed: ...)"."""
    if not overrides:
        return config
    fields = {f.name: f for f in dataclasses.fields(config)}
    hints = typing.get_type_hints(type(config))
    changes = {}
    for item in overrides:
        key, sep, text = item.partition("=")
        key = key.strip().replace("-", "_")
        if not sep or key not in fields:
            raise ValueError(f"override {item!r}: expected key=value with key one of {', '.join(fields)}")
        if allowed is not None and key not in allowed:
            raise ValueError(f"{key} {refusal} (allowed: {', '.join(allowed) or 'none'})")
        changes[key] = _parse(text.strip(), hints[key], key)
    return dataclasses.replace(config, **changes)


def _parse(text: str, hint, key: str):
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if text.lower() in ("none", "null", ""):
            return None
        return _parse(text, next(a for a in args if a is not type(None)), key)
    try:
        if hint is bool:
            if text.lower() not in ("true", "false", "1", "0", "yes", "no"):
                raise ValueError(text)
            return text.lower() in ("true", "1", "yes")
        if hint in (int, float, str):
            return hint(text)
        if origin is tuple:  # "a,b,c"; sizes also as "48x64"
            element = args[0] if args else str
            separators = text.replace("x", ",") if element is int else text
            return tuple(element(item) for item in separators.split(",") if item)
    except ValueError:
        raise ValueError(f"override {key}={text!r}: not a valid {getattr(hint, '__name__', hint)}") from None
    raise ValueError(f"override {key}: fields of type {hint} cannot be set from the command line")


def to_json(config) -> str:
    return json.dumps(dataclasses.asdict(config), sort_keys=True)


def from_json(cls, text: str):
    """Rebuild a config dataclass from ``to_json`` output (lists become tuples again)."""
    try:
        values = json.loads(text)
    except json.JSONDecodeError as error:
        raise ValueError(f"its config is not JSON ({error})") from None
    if not isinstance(values, dict):
        raise ValueError(f"its config is not a JSON object: {text[:60]!r}")
    hints = typing.get_type_hints(cls)
    unknown = sorted(set(values) - set(hints))
    if unknown:
        raise ValueError(f"its config has fields {cls.__name__} does not know: {', '.join(unknown)} "
                         "(made by another version of vital?)")
    for key, value in values.items():
        if isinstance(value, list) and typing.get_origin(hints.get(key)) is tuple:
            values[key] = tuple(value)
        elif not _json_fits(value, hints[key]):
            raise ValueError(f"its config field {key} should be {getattr(hints[key], '__name__', hints[key])}, "
                             f"not {value!r}"[:200])
    return cls(**values)


def _json_fits(value, hint) -> bool:
    """Whether a JSON value can be a field of type ``hint`` (plain int, float, str, bool; others unchecked)."""
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint is str:
        return isinstance(value, str)
    return True


RUN_FIELDS = ("steps", "val_every", "threads")  # may differ between a run and its resumption


def resumable(config_json: str) -> dict:
    """The parts of a config that a resumed run must share: all but how long, how often it
    validates and how many threads it uses."""
    return {k: v for k, v in json.loads(config_json).items() if k not in RUN_FIELDS}


@contextlib.contextmanager
def contents_of(path: Path, what: str):
    """Within it, what goes wrong making use of a saved file's contents (a key missing, a config key
    this version does not know, weights of other shapes, a value of the wrong type) becomes one
    ValueError line naming the file, not a traceback from deep in torch or a dataclass."""
    try:
        yield
    except json.JSONDecodeError as error:  # statistics or metrics
        raise ValueError(f"{what} {path} holds text that is not JSON ({error})") from None
    except ValueError as error:
        if str(path) in str(error):
            raise
        raise ValueError(f"{what} {path}: {_first_lines(error)}") from None
    except (KeyError, TypeError, RuntimeError, AttributeError, IndexError) as error:
        raise ValueError(f"{what} {path} does not fit this version of vital (damaged, or made by another): "
                         f"{type(error).__name__}: {_first_lines(error)}") from None


def _first_lines(error: BaseException, limit: int = 240) -> str:
    """An exception's text on one line: torch's state-dict errors list every mismatch on a line of its own."""
    lines = [line.strip() for line in str(error).splitlines() if line.strip()]
    text = "; ".join(lines[:3]) + (f"; and {len(lines) - 3} more" if len(lines) > 3 else "")
    return text if len(text) <= limit else text[:limit - 3] + "..."


def save_atomically(obj, path: Path) -> None:
    """``torch.save(obj, path)`` that never leaves a partial file at ``path``: written beside it,
    flushed to disk, then renamed over it. On a full or read-only disk the OSError propagates, the
    partial copy is removed and the file that was at ``path`` (the last good checkpoint) stays."""
    import os

    import torch

    path = Path(path)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as error:
        tmp.unlink(missing_ok=True)
        cause = error
        while cause is not None and not isinstance(cause, OSError):  # torch's zip writer wraps the OSError
            cause = cause.__context__
        if cause is not None and cause is not error:
            raise OSError(cause.errno, f"cannot write {path}: {cause.strerror or cause}") from None
        raise


def load_saved(path: Path, kind: str, what: str, command: str) -> dict:
    """The dict that ``command`` saved at ``path`` with ``"kind": kind``; a one-line ValueError naming
    the file if it is missing, unreadable or of another kind."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{what} {path} does not exist")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # truncated, not a torch file, or holding objects weights_only refuses
        if path.stat().st_size == 0:
            raise ValueError(f"{what} {path} is empty (a write cut short?)") from None
        raise ValueError(f"{what} {path} cannot be read (truncated, or not a torch file): {type(err).__name__}: "
                         f"{_first_lines(err, 160)}") from None
    if not isinstance(blob, dict) or blob.get("kind") != kind:
        raise ValueError(f"{path} is not a `{command}` {what}")
    return blob


def load_resume_state(path: Path, config) -> dict | None:
    """The state an interrupted run saved at ``path`` (None if there is none); refuses a state saved
    under another configuration, since resuming it would silently mix two runs."""
    if not path.is_file():
        return None
    import torch

    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # noqa: BLE001 - cut short by a kill mid-write, or not a torch file
        raise ValueError(f"resume state {path} cannot be read ({type(err).__name__}: {_first_lines(err, 160)}); "
                         "delete it to start the run afresh") from None
    if not isinstance(state, dict) or not isinstance(state.get("config"), str):
        raise ValueError(f"{path} is not the resume state of an interrupted run; delete it to start afresh")
    if resumable(state["config"]) != resumable(to_json(config)):
        raise ValueError(f"{path} was made with another configuration (only {', '.join(RUN_FIELDS)} may change); "
                         "delete it or use the same one")
    saved_steps = json.loads(state["config"]).get("steps")
    schedule = getattr(config, "lr_schedule", "constant")
    if schedule != "constant" and saved_steps != config.steps:  # its learning rates were laid out over the old length
        raise ValueError(f"{path} was made for steps={saved_steps} and its {schedule} learning-rate schedule decays "
                         f"over them; resume with steps={saved_steps} (or lr_schedule=constant from the start)")
    return state
