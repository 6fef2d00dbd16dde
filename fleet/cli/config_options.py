"""Typer options derived from a config dataclass: one default and one help text per field.

A command's settings live in a dataclass (SchedulerConfig, TrainConfig, ...), each field with its
default and, in the comment above it, what it means. Declared a second time by hand beside the
command, the copies drifted (a help that said data-loading processes where the field set threads).
Here, as LeRobot's config parser (draccus) does, each option is made from its field: the flag is the
field's name with dashes (or the name a `Flag` gives it), the default is the field's, and the help
is the field's comment (the `#` lines directly above it, or else a comment at the end of its line).
A command names a keyword-only parameter where the options belong and is handed the built config:

    SCHEDULER = ConfigOptions("fleet.coordinator.scheduler:SchedulerConfig", "session_s", "max_active")

    @with_configs(scheduler=SCHEDULER)
    def up(*, verbose: bool = False, scheduler: SchedulerConfig) -> None: ...

The fields are read from the dataclass's source (ast, tokenize), not from the class: several configs
live beside torch or SQLAlchemy (learner/train.py, fleet/coordinator/retraining.py), which every
`fleet` command, a robot's agent included, would otherwise load to list its options (the whole CLI
loads in half a second; torch alone takes two). So a derived field's annotation may use only the
types a command line parses (`_TYPES`), and its default must be a literal, `Path("...")`,
`field(default_factory=lambda: <literal>)` or `field(default_factory=list)`; anything else is
refused when the CLI loads. The class itself is imported when the command runs, to build the config.

A field whose value has another form on the command line (`--shard 1/4` for a Shard) takes a
`Convert`: its type need not be one a command line parses, and its default_factory may be a class
the module imports from another (`field(default_factory=Shard)`), which is then imported from there
when the CLI loads, so it must be as light as the CLI (shards.py is). A value a converter or the
config refuses (a ValueError) is the user's bad parameter.

tyro would derive such options too, but from the imported class, and as an argparse parser of its
own rather than options of a typer command: the `fleet` CLI is typer throughout.
"""

from __future__ import annotations

import ast
import functools
import importlib
import importlib.util
import inspect
import io
import shlex
import tokenize
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.markup import escape

# The names a derived field's annotation may use: the types typer parses from a command line.
_TYPES: dict[str, Any] = {
    "int": int,
    "float": float,
    "str": str,
    "bool": bool,
    "list": list,
    "tuple": tuple,
    "Path": Path,
}


@dataclass(frozen=True)
class Convert:
    """A command-line value that stands for the field's value in another form: the type the command
    line parses, the way from it to the field's value, and the way from the field's default to the
    option's."""

    cli_type: Any
    to_field: Callable[[Any], Any]
    to_cli: Callable[[Any], Any]


def _zero_to_none(value: int) -> int | None:
    return value or None


def _none_to_zero(value: int | None) -> int:
    return 0 if value is None else value


def _text_or_none(value: Path | None) -> str | None:
    return None if value is None else str(value)


def _path_or_none(value: str | None) -> Path | None:
    return None if value is None else Path(value)


# A field whose None means "never" (RetrainConfig.after_episodes): a command line has no None to
# type, so there 0 says it (`--retrain-after 0`).
ZERO_IS_NONE = Convert(int, _zero_to_none, _none_to_zero)
# A list of arguments typed as one shell-quoted string (`--train-args "--stage1-epochs 5"`).
SHELL_WORDS = Convert(str, shlex.split, shlex.join)
# A file the field keeps as text (it goes into a JSON manifest): the command line parses a path.
PATH_TEXT = Convert(Path | None, _text_or_none, _path_or_none)


@dataclass(frozen=True)
class Flag:
    """A field's option where its flag is not the field's name with dashes (`name`, e.g.
    "--retrain-after"), where the command-line value is not the field's own (`convert`), or where
    its help must say more or other than the field's comment (`help`)."""

    field: str
    name: str | None = None
    convert: Convert | None = None
    # The option's own help, where the command line needs other words than the field's comment
    # (a value the user types, not the one the field holds; no source paths).
    help: str | None = None

    @property
    def param(self) -> str:
        """The command's parameter: typer makes the flag of its name (`--x-y`, `--x/--no-x`)."""
        return (self.name or self.field).lstrip("-").replace("-", "_")


@dataclass(frozen=True)
class _SourceField:
    """A field as its class's source declares it, evaluated only where an option is made of it."""

    annotation: ast.expr
    value: ast.expr | None
    help: str | None
    module: str


def _comments(text: str) -> dict[int, tuple[str, bool]]:
    """Each comment's line, its text without the `#`, and whether it stands alone on its line."""
    lines = text.splitlines()
    comments = {}
    for token in tokenize.generate_tokens(io.StringIO(text).readline):
        if token.type == tokenize.COMMENT:
            row, col = token.start
            comments[row] = (token.string.lstrip("#").strip(), not lines[row - 1][:col].strip())
    return comments


def _help(node: ast.AnnAssign, comments: Mapping[int, tuple[str, bool]]) -> str | None:
    """The comment lines directly above the field, joined; else the comment at the end of it."""
    above: list[str] = []
    row = node.lineno - 1
    while row in comments and comments[row][1]:
        above.insert(0, comments[row][0])
        row -= 1
    if above:
        return " ".join(above)
    text, alone = comments.get(node.end_lineno or node.lineno, ("", True))
    return None if alone or text.startswith(_PRAGMAS) else text


# Comments for tools, not people: never a help text.
_PRAGMAS = ("noqa", "type:", "pragma", "fmt:")


def _plain(help: str | None) -> str | None:
    """A help text shown as written: typer renders rich markup, which would swallow `[...]`."""
    return None if help is None else escape(help)


@functools.cache
def _source(module: str) -> tuple[str, ast.Module]:
    """A module's text and syntax tree, read from its file without running it."""
    spec = importlib.util.find_spec(module)
    if spec is None or spec.origin is None or not spec.origin.endswith(".py"):
        raise LookupError(f"no source file for module {module}")
    with tokenize.open(spec.origin) as source_file:  # in the encoding the file declares
        text = source_file.read()
    return text, ast.parse(text)


@functools.cache
def source_fields(source: str) -> dict[str, _SourceField]:
    """The annotated fields of class `module:Class`, read from the module's source without running it."""
    module, _, class_name = source.partition(":")
    text, tree = _source(module)
    found = [n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == class_name]
    if not found:
        raise LookupError(f"no class {class_name} in {module}")
    comments = _comments(text)
    return {
        node.target.id: _SourceField(node.annotation, node.value, _help(node, comments), module)
        for node in found[0].body
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
    }


def _imported_from(module: str, name: str) -> str | None:
    """The module that `module` imports `name` from at its top level (`from M import name`), if any."""
    for node in _source(module)[1].body:
        if isinstance(node, ast.ImportFrom) and node.module and not node.level:
            if any((alias.asname or alias.name) == name for alias in node.names):
                return node.module
    return None


def _factory(name: str, module: str) -> Callable[[], Any]:
    """A default_factory the source names: a command-line type (`list`), or a class the module
    imports from another (`Shard`), imported from there: it loads with the CLI, so it must be light."""
    if name in _TYPES:
        return _TYPES[name]
    origin = _imported_from(module, name)
    if origin is None:
        raise TypeError(f"its default_factory {name} is not imported from another module")
    return getattr(importlib.import_module(origin), name)


def _type(node: ast.expr) -> Any:
    """An annotation as a type, from the names of `_TYPES`, `|`, `[...]` and None."""
    match node:
        case ast.Constant(value=None):
            return None
        case ast.Name(id=name) if name in _TYPES:
            return _TYPES[name]
        case ast.BinOp(left=left, op=ast.BitOr(), right=right):
            return _type(left) | _type(right)
        case ast.Subscript(value=generic, slice=ast.Tuple(elts=args)):
            return _type(generic)[tuple(_type(a) for a in args)]
        case ast.Subscript(value=generic, slice=arg):
            return _type(generic)[_type(arg)]
    raise TypeError(f"{ast.unparse(node)} is not a command-line type")


def _literal(node: ast.expr) -> Any:
    """A literal's value, or a path's (`Path("...")`): what a default can be without running code."""
    match node:
        case ast.Call(func=ast.Name(id="Path"), args=[arg], keywords=[]):
            return Path(ast.literal_eval(arg))
    try:
        return ast.literal_eval(node)
    except ValueError:
        raise TypeError(f"its default {ast.unparse(node)} is not a literal") from None


def _default(node: ast.expr | None, module: str) -> Any:
    """The field's default (or what its default_factory makes); `inspect.Parameter.empty` if none."""
    match node:
        case None | ast.Call(func=ast.Name(id="field"), keywords=[]):
            return inspect.Parameter.empty
        case ast.Call(func=ast.Name(id="field"), keywords=[ast.keyword(arg="default", value=value)]):
            return _literal(value)
        case ast.Call(
            func=ast.Name(id="field"),
            keywords=[ast.keyword(arg="default_factory", value=ast.Lambda(body=body))],
        ):
            return _literal(body)
        case ast.Call(
            func=ast.Name(id="field"),
            keywords=[ast.keyword(arg="default_factory", value=ast.Name(id=name))],
        ):
            return _factory(name, module)()
    return _literal(node)


def _declared(source: str, name: str) -> _SourceField:
    """Field `name` of class `source` as its source declares it."""
    declared = source_fields(source).get(name)
    if declared is None:
        raise LookupError(f"{source}.{name}: no such field")
    return declared


class ConfigOptions:
    """The options of some fields of one config dataclass (`module:Class`), in the order given,
    and the config built from their values; with `value`, a single field's value instead."""

    def __init__(self, source: str, *flags: str | Flag, value: bool = False) -> None:
        self.source = source
        self.flags = tuple(f if isinstance(f, Flag) else Flag(f) for f in flags)
        if value and len(self.flags) != 1:
            raise ValueError("value=True hands the command one field's value: give one field")
        self.value = value
        self.parameters = [self._parameter(f) for f in self.flags]

    def _parameter(self, flag: Flag) -> inspect.Parameter:
        where = f"{self.source}.{flag.field}"
        declared = _declared(self.source, flag.field)
        try:
            cli_type = flag.convert.cli_type if flag.convert else _type(declared.annotation)
            default = _default(declared.value, declared.module)
        except TypeError as exc:
            raise TypeError(f"{where}: {exc}, so no option can be made of it") from None
        if flag.convert is not None and default is not inspect.Parameter.empty:
            default = flag.convert.to_cli(default)
        return inspect.Parameter(
            flag.param,
            inspect.Parameter.KEYWORD_ONLY,
            default=default,
            annotation=Annotated[cli_type, typer.Option(help=_plain(flag.help or declared.help))],
        )

    def build(self, values: Mapping[str, Any]) -> Any:
        """The config of the options' values (the command-line values converted back to the
        fields'); a value its converter cannot read (`--shard 1-4`) or the config refuses (its
        __post_init__) is the user's bad parameter."""
        module, _, class_name = self.source.partition(":")
        config_class = None if self.value else getattr(importlib.import_module(module), class_name)
        try:
            fields = {
                f.field: f.convert.to_field(values[f.param]) if f.convert else values[f.param]
                for f in self.flags
            }
            return next(iter(fields.values())) if config_class is None else config_class(**fields)
        except ValueError as exc:
            raise typer.BadParameter(str(exc)) from None


def field_default(source: str, name: str) -> Any:
    """A field's default read from its class's source, for a constant that commands beyond the
    class's own share (options.py's DEFAULT_DATA_DIR is CoordinatorConfig's data_dir)."""
    declared = _declared(source, name)
    return _default(declared.value, declared.module)


def field_option(source: str, flag: str | Flag) -> ConfigOptions:
    """One field's option, its value handed to the command as the field holds it (where the command
    builds no config of it: `fleet sim up` passes it on)."""
    return ConfigOptions(source, flag, value=True)


def _resolved(annotation: Any, command: Callable[..., Any]) -> Any:
    """A string annotation (`from __future__ import annotations`) evaluated as inspect does."""
    return eval(annotation, command.__globals__) if isinstance(annotation, str) else annotation


def with_configs(**groups: ConfigOptions) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Put each group's options into the command's signature in place of the keyword-only
    parameter of the same name, and hand that parameter the built config.

    Typer reads a command's options from `inspect.signature` and its annotations, so the wrapper
    gets a `__signature__` (all keyword-only: typer passes everything by name) and matching
    `__annotations__`; the command itself keeps a plain, typed signature."""

    def decorate(command: Callable[..., Any]) -> Callable[..., Any]:
        signature = inspect.signature(command)
        missing = groups.keys() - signature.parameters.keys()
        if missing:
            raise TypeError(f"{command.__name__} has no parameter {', '.join(sorted(missing))}")
        parameters: list[inspect.Parameter] = []
        for p in signature.parameters.values():
            if p.name in groups:
                parameters += groups[p.name].parameters
            else:
                parameters.append(
                    p.replace(
                        kind=inspect.Parameter.KEYWORD_ONLY, annotation=_resolved(p.annotation, command)
                    )
                )
        names = [p.name for p in parameters]
        if len(set(names)) != len(names):
            raise TypeError(
                f"{command.__name__}: options named twice: {sorted({n for n in names if names.count(n) > 1})}"
            )

        @functools.wraps(command)
        def run(**values: Any) -> Any:
            for name, group in groups.items():
                values[name] = group.build({p.name: values.pop(p.name) for p in group.parameters})
            return command(**values)

        run.__signature__ = signature.replace(parameters=parameters)  # type: ignore[attr-defined]
        run.__annotations__ = {p.name: p.annotation for p in parameters}
        return run

    return decorate
