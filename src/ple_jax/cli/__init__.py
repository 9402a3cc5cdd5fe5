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
"""

from __future__ import annotations

import ast
import contextlib
import dataclasses
import importlib
import inspect
import io
import pkgutil
import re
import sys
import typing
from pathlib import Path
from typing import Annotated, Any, Callable, Union

import tyro

from ple_jax.errors import PleInputError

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


def main(argv: list[str] | None = None) -> int:
    """`ple-jax ARGS`: only the module of the named subcommand is imported (`ple-jax --help` imports none,
    so it needs neither jax nor mujoco); every other subcommand is a field-less stand-in that only carries
    its name and description to the parser."""
    argv = sys.argv[1:] if argv is None else list(argv)
    with import_chatter_to_stderr():
        index = _index()
        chosen = argv[0] if argv and argv[0] in index else None
        real = importlib.import_module(f"{__name__}.{index[chosen][0]}").COMMANDS[chosen] if chosen else None
        types = {name: real[0] if name == chosen else _stand_in(name) for name in index}
        command = Union[tuple(Annotated[tp, tyro.conf.subcommand(name, description=index[name][1])] for name, tp in types.items())]  # type: ignore[valid-type]
        cmd = tyro.cli(command, args=argv, prog="ple-jax", description=__doc__.split("\n\n")[0])
        assert real is not None and isinstance(cmd, _members(real[0])), f"parsed {type(cmd).__name__} for {argv[:1]}"
        try:
            real[1](cmd)
        except PleInputError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
    return 0


def _stand_in(name: str) -> type:
    """A field-less dataclass standing for subcommand `name` in the parser (never run)."""
    return dataclasses.make_dataclass(f"_{name.replace('-', '_')}_stand_in", [], frozen=True)


if __name__ == "__main__":
    sys.exit(main())
