"""`ple-jax`: every stage from the command line (tyro: typed, nested configs, e.g.
`--model.d-e 8 --pretrain.n-steps 100000`).

Each module of this package adds its subcommands through `COMMANDS = {name: (ConfigType, run)}`, where
ConfigType is a frozen dataclass (or a tyro Union of them, for nested subcommands such as `data build`) and
`run(config)` does the work. `main` finds every such module (pkgutil), listing those of `_ORDER` first.

Files:
  dataset      D4RL-layout HDF5 (observations, actions, rewards, terminals, timeouts[, infos/qpos, infos/qvel])
  run dir      <run>/checkpoints/<step>/ (Orbax; configs in its JSON meta) and <run>/metrics.jsonl
  labels       JSON `ple_jax.labels/1` (data/labels.py): per user, query pairs of (episode, start) segments,
               and the dataset they index (episode count, content SHA-256), refused on another --dataset
  PLE file     JSON `ple_jax.ple/1` (adapt/io.py): per user z_w, z_l [d_e] and the final inversion loss, and the dataset
  plans        .npz with observations [U, n, H, S] (and actions [U, n, H, A]) in the dataset's units

Bad input stops with one line `error: ...` naming the file or field, exit status 2, before any work.

Config files: every command takes `--config-file FILE.toml` (or `.json`): the command's fields as keys (as the flags
spell them, `obs_dim` or `obs-dim`), a table for each nested config (`[model]`, `[adapt]`), paths relative to the
working directory as on the command line; flags override the file. A file for a nested subcommand (`data build`)
holds that subcommand's fields. A command's own derived defaults come next below the file (`ple-jax pretrain`: the
model sizes from the dataset, everything from the run being resumed): a config type may define
`derived_defaults(self) -> dict`, called on a first parse, whose nested dict of field values becomes the defaults of
a second parse under the file and the flags, so whatever either gives wins. Once a command has run (or failed other
than on bad input), its resolved config, every field as it ran, is written as `config.json` into its output folder:
the field `run_dir`, `out` or `out_dir` (at any depth) that is a folder then, or those a config type names in
`OUTPUT_FIELDS`; `ple-jax CMD --config-file DIR/config.json` runs it again (its "ple-jax" entry records the command
and the working directory). Commands whose output is one file (adapt, sample, evaluate, ...) record their config
inside it instead.
"""

from __future__ import annotations

import ast
import contextlib
import dataclasses
import importlib
import inspect
import io
import json
import os
import pkgutil
import re
import sys
import types
import typing
from pathlib import Path, PurePath
from typing import Annotated, Any, Callable, Literal, Union

import tyro

from ple_jax.errors import PleInputError, require

# Modules listed first in `ple-jax --help`, in this order; any other module with COMMANDS follows.
_ORDER = ("core", "data", "evaluate", "compare", "label", "demo")

# Third-party modules that print to stdout when imported: mujoco.mjx.warp prints "Failed to import warp: ..."
# and "Failed to import mujoco_warp: ..." without the optional `warp` package. Their import-time output goes
# to stderr while a command runs, so a command's stdout is only its own output (`data info FILE > info.json`),
# except lines of IMPORT_NOTICES_DROPPED: they only say that an optional package ple_jax never uses is not
# installed, and on stderr they would break the one-line `error: ...` of bad input.
CHATTY_IMPORTS = ("mujoco.mjx.warp",)
IMPORT_NOTICES_DROPPED = re.compile(r"Failed to import (warp|mujoco_warp): No module named 'warp'")


def commands() -> dict[str, tuple[Any, Callable[[Any], None]]]:
    """{name: (config type, run)} of every subcommand (imports every CLI module)."""
    return {name: (tp, run) for name, (tp, run, _) in _commands().items()}


def _modules() -> list[str]:
    """The CLI modules, in `--help` order."""
    found = [m.name for m in pkgutil.iter_modules(__path__) if not m.name.startswith("_")]
    return sorted(found, key=lambda m: (_ORDER.index(m) if m in _ORDER else len(_ORDER), m))


def _describe(doc: str | None, name: str) -> str:
    """The first paragraph of a docstring on one line."""
    return " ".join(inspect.cleandoc(doc or name).split("\n\n")[0].split())


def _commands() -> dict[str, tuple[Any, Callable[[Any], None], str]]:
    """{name: (config type, run, one-line description)}; a Union type (nested subcommands) is described
    by its module's docstring."""
    out: dict[str, tuple[Any, Callable[[Any], None], str]] = {}
    for mod in _modules():
        module = importlib.import_module(f"{__name__}.{mod}")
        for name, (tp, run) in getattr(module, "COMMANDS", {}).items():
            assert name not in out, f"subcommand {name!r} defined twice"
            doc = tp.__doc__ if isinstance(tp, type) and tp.__doc__ else module.__doc__
            out[name] = (tp, run, _describe(doc, name))
    return out


def _index() -> dict[str, tuple[str, str]]:
    """{subcommand: (module, one-line description)} read from the CLI modules' source, without importing
    them: `COMMANDS = {"name": (ConfigType, run), ...}` and ConfigType's docstring (the module's for a Union
    alias). A module whose COMMANDS is not such a literal is imported instead. Equal to `_commands()`'s
    names and descriptions (tests/test_cli.py checks it)."""
    out: dict[str, tuple[str, str]] = {}
    for mod in _modules():
        tree = ast.parse((Path(__file__).parent / f"{mod}.py").read_text())
        classes = {n.name: ast.get_docstring(n) for n in tree.body if isinstance(n, ast.ClassDef)}
        table = next((n.value for n in tree.body if isinstance(n, ast.Assign) and [getattr(t, "id", None) for t in n.targets] == ["COMMANDS"]), None)
        literal = isinstance(table, ast.Dict) and all(
            isinstance(k, ast.Constant) and isinstance(k.value, str) and isinstance(v, ast.Tuple) and v.elts and isinstance(v.elts[0], ast.Name)
            for k, v in zip(table.keys, table.values))
        if literal:
            entries = {k.value: classes.get(v.elts[0].id) or ast.get_docstring(tree) for k, v in zip(table.keys, table.values)}
        elif table is None:
            entries = {}
        else:  # not a literal: ask the module itself
            module = importlib.import_module(f"{__name__}.{mod}")
            entries = {name: tp.__doc__ if isinstance(tp, type) and tp.__doc__ else module.__doc__ for name, (tp, _) in module.COMMANDS.items()}
        for name, doc in entries.items():
            assert name not in out, f"subcommand {name!r} defined twice"
            out[name] = (mod, _describe(doc, name))
    return out


def _members(tp: Any) -> tuple[type, ...]:
    """The dataclasses a (possibly nested, Annotated) Union type can parse to."""
    if typing.get_origin(tp) is Annotated:
        return _members(typing.get_args(tp)[0])
    if typing.get_origin(tp) is Union:
        return tuple(m for a in typing.get_args(tp) for m in _members(a))
    return (tp,)


class _StdoutToStderr:
    """A module loader that runs the wrapped loader's module code with its stdout sent to stderr, less the
    lines that match IMPORT_NOTICES_DROPPED."""

    def __init__(self, loader):
        self._loader = loader

    def create_module(self, spec):
        return self._loader.create_module(spec)

    def exec_module(self, module) -> None:
        out = io.StringIO()
        try:
            with contextlib.redirect_stdout(out):
                self._loader.exec_module(module)
        finally:
            kept = [line for line in out.getvalue().splitlines() if not IMPORT_NOTICES_DROPPED.fullmatch(line.strip())]
            if kept:
                print("\n".join(kept), file=sys.stderr)

    def __getattr__(self, name: str):  # get_resource_reader, is_package, get_filename, ...
        return getattr(self._loader, name)


class _ChattyImportFinder:
    """A sys.meta_path finder for `names` only: finds them as the other finders would, with the loader
    wrapped in _StdoutToStderr."""

    def __init__(self, names: tuple[str, ...]):
        self.names = frozenset(names)

    def find_spec(self, name: str, path=None, target=None):
        if name not in self.names:
            return None
        for finder in sys.meta_path:
            if finder is self or not hasattr(finder, "find_spec"):
                continue
            spec = finder.find_spec(name, path, target)
            if spec is not None:
                if spec.loader is not None:
                    spec.loader = _StdoutToStderr(spec.loader)
                return spec
        return None


@contextlib.contextmanager
def import_chatter_to_stderr(names: tuple[str, ...] = CHATTY_IMPORTS):
    """While inside, importing one of `names` (for the first time) prints what it prints on stderr, not stdout
    (less IMPORT_NOTICES_DROPPED). Costs nothing for a command that never imports them (mujoco.mjx is not
    imported eagerly)."""
    finder = _ChattyImportFinder(names)
    sys.meta_path.insert(0, finder)
    try:
        yield
    finally:
        sys.meta_path.remove(finder)


CONFIG_FLAG = "--config-file"
RESOLVED_CONFIG = "config.json"  # written into a command's output folder
OUTPUT_FIELDS = ("run_dir", "out", "out_dir")  # the fields that name an output folder, unless a type says otherwise
HEADER = "ple-jax"  # the resolved config's entry about the run (command, working directory): not a field
CONFIG_HELP = (f"Any field can also come from {CONFIG_FLAG} FILE.toml (or .json: a table per nested config); flags override "
               f"it. The resolved config is written to <output folder>/{RESOLVED_CONFIG}.")


def main(argv: list[str] | None = None) -> int:
    """`ple-jax ARGS`: only the module of the named subcommand is imported (`ple-jax --help` imports none,
    so it needs neither jax nor mujoco); every other subcommand is a field-less stand-in that only carries
    its name and description to the parser. --config-file and derived defaults: the package docstring."""
    argv = sys.argv[1:] if argv is None else list(argv)
    with import_chatter_to_stderr():
        index = _index()
        chosen = argv[0] if argv and argv[0] in index else None
        real = importlib.import_module(f"{__name__}.{index[chosen][0]}").COMMANDS[chosen] if chosen else None
        try:
            argv, config_file = _pop_config_file(argv)
            require(config_file is None or real is not None, f"{CONFIG_FLAG} goes after a command: ple-jax COMMAND {CONFIG_FLAG} FILE ...")
            leaf, path = _leaf(real[0], argv[1:], config_file is not None) if real is not None else (None, [])
            table = _read_config(config_file, " ".join([chosen, *path])) if config_file is not None else {}
            default = _instance(leaf, table, str(config_file)) if table else None
            cmd = _parse(index, chosen, real, argv, default)
            derived = cmd.derived_defaults() if hasattr(cmd, "derived_defaults") else {}
            if derived:  # a second parse: the derived values under the file's and the flags'
                leaf = type(cmd)
                base = _instance(leaf, derived, f"ple-jax {chosen} (defaults derived from its inputs)")
                cmd = _parse(index, chosen, real, argv, _instance(leaf, table, str(config_file), base=base))
        except PleInputError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        assert real is not None and isinstance(cmd, _members(real[0])), f"parsed {type(cmd).__name__} for {argv[:1]}"
        try:
            real[1](cmd)
        except PleInputError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        except BaseException:  # a crash or Ctrl-C after work began: its folder still says what ran
            _record(cmd, " ".join([chosen, *path]))
            raise
        _record(cmd, " ".join([chosen, *path]))
    return 0


def _parse(index: dict, chosen: str | None, real, argv: list[str], default: Any = None) -> Any:
    """tyro over every subcommand (the chosen one real, the others stand-ins), `default` the chosen leaf's defaults."""
    kinds = {name: real[0] if name == chosen else _stand_in(name) for name in index}
    members = []
    for name, tp in kinds.items():
        description = index[name][1] + ("\n\n" + CONFIG_HELP if name == chosen else "")
        top = default if default is not None and name == chosen and isinstance(tp, type) else dataclasses.MISSING
        if default is not None and name == chosen and not isinstance(tp, type):
            tp = _with_default(tp, default)
        marker = tyro.conf.subcommand(name, description=description) if top is dataclasses.MISSING else \
            tyro.conf.subcommand(name, description=description, default=top)
        members.append(Annotated[tp, marker])
    return tyro.cli(Union[tuple(members)], args=argv, prog="ple-jax", description=__doc__.split("\n\n")[0] + "\n\n" + CONFIG_HELP)  # type: ignore[valid-type]


# -- config files -----------------------------------------------------------------------------------------------


def _pop_config_file(argv: list[str]) -> tuple[list[str], Path | None]:
    """argv less `--config-file FILE` (or `--config-file=FILE`), and FILE."""
    rest, files, i = [], [], 0
    while i < len(argv):
        if argv[i] == CONFIG_FLAG:
            require(i + 1 < len(argv), f"{CONFIG_FLAG} needs a file name")
            files.append(argv[i + 1])
            i += 2
            continue
        if argv[i].startswith(CONFIG_FLAG + "="):
            files.append(argv[i].split("=", 1)[1])
        else:
            rest.append(argv[i])
        i += 1
    require(len(files) <= 1, f"{CONFIG_FLAG} given {len(files)} times ({', '.join(files)}); give one file")
    return rest, Path(files[0]) if files else None


_SUBCOMMAND = type(tyro.conf.subcommand())


def _subcommands(tp: Any) -> dict[str, Any]:
    """{name: member type} of a Union of Annotated subcommands ({} for a dataclass)."""
    if typing.get_origin(tp) is Annotated:
        tp = typing.get_args(tp)[0]
    if typing.get_origin(tp) is not Union:
        return {}
    out = {}
    for arg in typing.get_args(tp):
        base, *markers = typing.get_args(arg) if typing.get_origin(arg) is Annotated else (arg,)
        for m in markers:
            if isinstance(m, _SUBCOMMAND) and m.name:
                out[m.name] = base
    return out


def _leaf(tp: Any, tokens: list[str], needed: bool) -> tuple[Any, list[str]]:
    """The dataclass a command line parses to (following nested subcommands such as `data build` along the
    tokens) and the names of those subcommands; (None, []) when no subcommand is named and none is `needed`."""
    members = _subcommands(tp)
    if not members:
        return tp, []
    name = next((t for t in tokens if t in members), None)
    if name is None:
        require(not needed, f"{CONFIG_FLAG} needs the subcommand it configures: one of {' | '.join(members)}")
        return None, []
    leaf, path = _leaf(members[name], tokens[tokens.index(name) + 1:], needed)
    return leaf, [name, *path]


def _with_default(tp: Any, default: Any) -> Any:
    """A Union of Annotated subcommands with `default` as the default of the one whose class it is (at any depth)."""
    args = []
    for arg in typing.get_args(tp):
        base, *markers = typing.get_args(arg)
        if base is type(default):
            markers = [dataclasses.replace(m, default=default) if isinstance(m, _SUBCOMMAND) else m for m in markers]
        elif _subcommands(base):
            base = _with_default(base, default)
        args.append(Annotated[(base, *markers)])
    return Union[tuple(args)]  # type: ignore[valid-type]


def _read_config(path: Path, command: str) -> dict:
    """The table of a TOML or JSON config file, less its HEADER entry (which must name `command` if it names one)."""
    import tomllib

    require(path.is_file(), f"{path}: config file not found")
    require(path.suffix in (".toml", ".json"), f"{path}: a config file is .toml or .json")
    try:
        table = tomllib.loads(path.read_text()) if path.suffix == ".toml" else json.loads(path.read_text())
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as e:
        raise PleInputError(f"{path}: not valid {path.suffix[1:].upper()} ({' '.join(str(e).split())})") from None
    require(isinstance(table, dict), f"{path}: must hold a table of fields")
    header = table.pop(HEADER, None)
    recorded = header.get("command") if isinstance(header, dict) else None
    require(recorded in (None, command), f"{path}: a config of `ple-jax {recorded}`, not of `ple-jax {command}`")
    return table


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return tyro.MISSING


def _instance(cls: type, table: dict, source: str, base: Any = None, prefix: str = "") -> Any:
    """An instance of dataclass `cls`: the values of `table` (a nested dict of fields, as a config file holds them)
    converted to the fields' types, over `base`'s values (default: the fields' defaults); a field neither gives is
    tyro.MISSING (still required on the command line). Unknown keys and wrong types are PleInputError naming
    `source` and the field (`prefix`: the dotted path of `cls` in the command's fields)."""
    hints = typing.get_type_hints(cls, include_extras=True)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    require(isinstance(table, dict), f"{source}: {prefix.rstrip('.') or 'the file'} must be a table of {cls.__name__}'s fields, got {table!r}")
    table = {str(k).replace("-", "_"): v for k, v in table.items()}
    unknown = sorted(set(table) - set(fields))
    require(not unknown, f"{source}: unknown field(s) {', '.join(prefix + k for k in unknown)} (fields of {prefix.rstrip('.') or cls.__name__}: "
            f"{', '.join(fields)})")
    kwargs = {}
    for name, f in fields.items():
        current = getattr(base, name) if base is not None else _default(f)
        tp = _strip(hints[name])
        if name not in table:
            kwargs[name] = current
        elif dataclasses.is_dataclass(tp):
            kwargs[name] = _instance(tp, table[name], source, None if current is tyro.MISSING else current, f"{prefix}{name}.")
        else:
            kwargs[name] = _convert(table[name], hints[name], f"{source}: {prefix}{name}")
    return cls(**kwargs)


def _strip(tp: Any) -> Any:
    return typing.get_args(tp)[0] if typing.get_origin(tp) is Annotated else tp


def _convert(value: Any, tp: Any, where: str) -> Any:
    """A config file's value as type `tp` (bool, int, float, str, Path, Literal, X | None, tuple[X, ...])."""
    tp = _strip(tp)
    origin = typing.get_origin(tp)
    if origin in (Union, types.UnionType):
        options = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None and len(options) < len(typing.get_args(tp)):
            return None
        for option in options:
            try:
                return _convert(value, option, where)
            except PleInputError:
                pass
        raise PleInputError(f"{where}: expected {_type_name(tp)}, got {value!r}")
    if origin is Literal:
        require(value in typing.get_args(tp), f"{where}: must be one of {'|'.join(map(str, typing.get_args(tp)))}, got {value!r}")
        return value
    if origin is tuple:
        args = typing.get_args(tp)
        require(isinstance(value, list), f"{where}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        require(len(value) == len(args), f"{where}: expected {len(args)} values, got {len(value)}")
        return tuple(_convert(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    ok = {bool: lambda v: isinstance(v, bool), int: lambda v: isinstance(v, int) and not isinstance(v, bool),
          float: lambda v: isinstance(v, (int, float)) and not isinstance(v, bool), str: lambda v: isinstance(v, str)}
    if tp in ok:
        require(ok[tp](value), f"{where}: expected {tp.__name__}, got {value!r}")
        return float(value) if tp is float else value
    if isinstance(tp, type) and issubclass(tp, PurePath):
        require(isinstance(value, str), f"{where}: expected a path (a string), got {value!r}")
        return tp(value)
    raise PleInputError(f"{where}: a field of type {_type_name(tp)} cannot be set from a config file")


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def resolved_config(cmd: Any, command: str) -> dict:
    """`cmd` as a config file holds it: every field (paths as strings, tuples as lists, None as null) and the
    HEADER entry (the command and the working directory its relative paths are relative to)."""
    doc = json.loads(json.dumps(dataclasses.asdict(cmd), default=str))
    return {HEADER: {"command": command, "cwd": os.getcwd()}, **doc}


def output_dirs(cmd: Any) -> list[Path]:
    """The folders `cmd` wrote into: its fields named in OUTPUT_FIELDS (or in its type's OUTPUT_FIELDS), at any
    depth, that are folders now."""
    found = []
    names = getattr(type(cmd), "OUTPUT_FIELDS", OUTPUT_FIELDS)
    for f in dataclasses.fields(cmd):
        value = getattr(cmd, f.name)
        if dataclasses.is_dataclass(value):
            found += output_dirs(value)
        elif f.name in names and isinstance(value, (str, PurePath)) and Path(value).is_dir():
            found.append(Path(value))
    return list(dict.fromkeys(found))


def _record(cmd: Any, command: str) -> None:
    """Write the resolved config into every output folder of `cmd` (atomically: a temp file, then a rename)."""
    doc = json.dumps(resolved_config(cmd, command), indent=1, sort_keys=True)
    for folder in output_dirs(cmd):
        tmp = folder / f".{RESOLVED_CONFIG}.tmp"
        tmp.write_text(doc + "\n")
        os.replace(tmp, folder / RESOLVED_CONFIG)


def _stand_in(name: str) -> type:
    """A field-less dataclass standing for subcommand `name` in the parser (never run)."""
    return dataclasses.make_dataclass(f"_{name.replace('-', '_')}_stand_in", [], frozen=True)


if __name__ == "__main__":
    sys.exit(main())
