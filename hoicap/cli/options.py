"""Typer options that set fields of a config dataclass: every default written once, in the dataclass.

A command declares which of its parameters set which config key (:class:`ConfigOptions`, attached with
:func:`config_options`) and takes each default from the config by name (``clip_fps: ClipFps = _C.fps``).
:func:`drifted_defaults` walks every command of an app and lists the options whose default differs from
the dataclass's (``tests/spine/test_cli_defaults.py`` runs it on ``hoicap``), so a literal that drifts fails.
:func:`expand` shares a block of options between commands (``hoicap scan`` and ``hoicap condition`` both
take the condition stage's): the block is written once, as a function that builds the config.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import json
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar, get_type_hints

from hoicap.config import format_size, from_dict, parse_size
from hoicap.errors import InputError

C = TypeVar("C")
F = TypeVar("F", bound=Callable[..., Any])
#: where a typed option came from when it overrides a config file's value
TYPED = ("COMMANDLINE", "ENVIRONMENT", "PROMPT")
#: the default of the placeholder parameter that :func:`expand` replaces by a block of options
EXPANDED: Any = None


@dataclass(frozen=True)
class ConfigOptions:
    """Parameters of a command that set fields of ``config``: ``{parameter: dotted key}``.

    A ``(width key, height key)`` pair maps a ``WxH`` text option (``--size 720x480``) onto two fields.
    ``config`` may also be a function whose keyword defaults are the configuration (a stage without a config
    dataclass, e.g. ``evaluate_dirs``). Either may be given as ``"module:Name"``, imported only when a default
    is asked for: a stage whose module is heavy to import keeps ``hoicap --help`` fast (its signature's
    defaults are then literals, checked by :func:`drifted_defaults`).
    """

    config: type | Callable[..., Any] | str
    keys: Mapping[str, str | tuple[str, str]]

    @property
    def cls(self) -> Any:
        """The config dataclass or function (imported now when given by name)."""
        if isinstance(self.config, str):
            import importlib

            module, _, name = self.config.partition(":")
            return getattr(importlib.import_module(module), name)
        return self.config

    @property
    def name(self) -> str:
        return self.config.rpartition(":")[2] if isinstance(self.config, str) else self.config.__name__

    def default(self, param: str) -> Any:
        """The dataclass default of the field(s) ``param`` sets (a pair as ``WxH`` text)."""
        key = self.keys[param]
        if not dataclasses.is_dataclass(self.cls):
            return inspect.signature(self.cls).parameters[str(key)].default
        cfg = self.cls()
        if isinstance(key, tuple):
            return format_size(*(_get(cfg, k) for k in key))
        return _get(cfg, key)

    def overrides(self, values: Mapping[str, Any], ctx: Any = None, from_file: bool = False) -> dict[str, Any]:
        """Dotted config overrides from the parameters' ``values``.

        Without a config file every option applies (its default included). With one (``from_file``), only the
        options typed on the command line (or set through the environment) override the file; the others keep
        the file's values. ``ctx``: the command's ``typer.Context`` (None, e.g. from Python: every option
        applies). A ``WxH`` option is parsed into its two fields.
        """
        out: dict[str, Any] = {}
        for param, key in self.keys.items():
            if from_file and ctx is not None and getattr(ctx.get_parameter_source(param), "name", None) not in TYPED:
                continue
            if isinstance(key, tuple):
                out.update(zip(key, parse_size(values[param], "--" + param.replace("_", "-")), strict=True))
            else:
                out[key] = values[param]
        return out


def _get(cfg: Any, key: str) -> Any:
    for part in key.split("."):
        cfg = getattr(cfg, part)
    return cfg


def config_options(*options: ConfigOptions) -> Callable[[F], F]:
    """Record on a command which of its parameters set config fields (what :func:`drifted_defaults` checks)."""
    def mark(command: F) -> F:
        command.config_options = (*getattr(command, "config_options", ()), *options)  # type: ignore[attr-defined]
        return command
    return mark


def config_file(cls: type[C], path: Path | None) -> C:
    """The config ``cls`` from a JSON file (unknown keys are an error naming the file), or the defaults."""
    if path is None:
        return cls()
    try:
        return from_dict(cls, json.loads(Path(path).read_text()))
    except (InputError, json.JSONDecodeError) as e:
        raise InputError(f"{path}: {e}") from None


def expand(param: str, block: Callable[..., Any]) -> Callable[[F], F]:
    """Replace the parameter ``param`` of a typer command by the options of ``block``, in its place.

    ``block(ctx, **options)`` builds a value from them (e.g. a stage config); the command receives it as
    ``param``. The command needs a ``typer.Context`` parameter; ``block``'s first parameter takes it.
    """
    def wrap(command: F) -> F:
        import typer

        hints = get_type_hints(command, include_extras=True)
        ctx_name = next((n for n, h in hints.items() if h is typer.Context), None)
        if ctx_name is None:
            raise TypeError(f"{command.__name__} needs a typer.Context parameter to take {block.__name__}'s options")
        block_hints = get_type_hints(block, include_extras=True)
        shared = [p.replace(annotation=block_hints[p.name])
                  for p in list(inspect.signature(block).parameters.values())[1:]]
        own = [p.replace(annotation=hints.get(p.name, p.annotation))
               for p in inspect.signature(command).parameters.values()]
        at = [p.name for p in own].index(param)
        params = [*own[:at], *shared, *own[at + 1:]]
        names = [p.name for p in shared]

        @functools.wraps(command)
        def wrapper(**kwargs: Any) -> Any:
            values = {n: kwargs.pop(n) for n in names}
            return command(**kwargs, **{param: block(kwargs[ctx_name], **values)})

        wrapper.__signature__ = inspect.Signature(params)  # type: ignore[attr-defined]
        wrapper.__annotations__ = {p.name: p.annotation for p in params}
        wrapper.config_options = (*getattr(command, "config_options", ()),  # type: ignore[attr-defined]
                                  *getattr(block, "config_options", ()))
        return wrapper  # type: ignore[return-value]
    return wrap


def _commands(app: Any, path: tuple[str, ...] = ()) -> Iterator[tuple[str, Callable[..., Any]]]:
    """(``hoicap capture synthetic``-style name, callback) of every command of a typer app, sub-apps included."""
    for info in app.registered_commands:
        name = info.name or info.callback.__name__.replace("_", "-")
        yield " ".join((*path, name)), info.callback
    for group in app.registered_groups:
        yield from _commands(group.typer_instance, (*path, group.name))


def click_params(app: Any) -> dict[str, dict[str, Any]]:
    """Per command name (``capture synthetic``): its click parameters by name, as typer builds them."""
    import typer.main

    out: dict[str, dict[str, Any]] = {}

    def walk(cmd: Any, path: tuple[str, ...]) -> None:
        subs = getattr(cmd, "commands", None)
        if subs is None:
            out[" ".join(path)] = {p.name: p for p in cmd.params}
        for name, sub in (subs or {}).items():
            walk(sub, (*path, name))

    root = typer.main.get_command(app)
    walk(root, () if hasattr(root, "commands") else (root.name,))
    return out


def drifted_defaults(app: Any) -> list[str]:
    """Every option of ``app`` whose default differs from its config field's default, as one line each;
    also a mapped parameter the command does not have."""
    by_name = click_params(app)
    bad = []
    for name, callback in _commands(app):
        params = by_name[name]
        for opts in getattr(callback, "config_options", ()):
            for param in opts.keys:
                if param not in params:
                    bad.append(f"{name}: no parameter {param!r} (mapped to {opts.name}.{opts.keys[param]})")
                elif params[param].default != opts.default(param):
                    bad.append(f"{name} --{param.replace('_', '-')}: default {params[param].default!r}, "
                               f"{opts.name}.{opts.keys[param]} = {opts.default(param)!r}")
    return bad
