"""The import layers written down in pyproject.toml ([tool.importlinter]) hold: `lint-imports` (import-linter,
function-local imports included) keeps every contract. A failure prints its report: which module imports
which, and on what line."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_import_contracts_are_kept():
    exe = Path(sys.executable).parent / "lint-imports"
    assert exe.is_file(), f"{exe} not found: install the test extra (pip install -e '.[test]')"
    proc = subprocess.run([str(exe), "--no-cache", "--no-logo"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"lint-imports failed (exit {proc.returncode}):\n{proc.stdout}\n{proc.stderr}"


def unexplained_local_imports(root: Path) -> list[str]:
    """Function-local imports of ple_jax under `root` without a reason: every such import must sit in a block of
    import lines that carries a comment, on one of its lines or on the comment line right above the block."""
    return sorted({where for where, explained in local_imports(root) if not explained})


def local_imports(root: Path) -> list[tuple[str, bool]]:
    """Every function-local import of ple_jax under `root`: ("path:line: text", whether a comment says why)."""
    import ast

    out = []
    for path in sorted(root.rglob("*.py")):
        lines = path.read_text().split("\n")
        for fn in ast.walk(ast.parse("\n".join(lines))):
            if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for node in ast.walk(fn):
                ours = (isinstance(node, ast.ImportFrom) and (node.module or "").startswith("ple_jax")) or (
                    isinstance(node, ast.Import) and any(a.name.startswith("ple_jax") for a in node.names))
                if not ours:
                    continue
                first = node.lineno - 1
                while first > 0 and (lines[first - 1].strip().startswith(("from ", "import ")) or not lines[first - 1].strip()):
                    first -= 1
                block = lines[first:node.lineno]
                above = lines[first - 1].strip() if first > 0 else ""
                explained = above.startswith("#") or any("#" in line for line in block if line.strip().startswith(("from ", "import ")))
                out.append((f"{path.relative_to(root.parent)}:{node.lineno}: {lines[node.lineno - 1].strip()}", explained))
    return sorted(set(out))


def test_function_local_imports_of_ple_jax_say_why():
    """A function-local `from ple_jax...` hides a dependency from the reader (import-linter still sees it): each one
    says why it is local (an import cycle, MuJoCo/MJX or jax kept out of `--help`, a backend chosen first, ...)."""
    bad = unexplained_local_imports(ROOT / "src" / "ple_jax")
    assert not bad, "function-local imports without a '# local: why' comment:\n" + "\n".join(bad)


def test_function_local_imports_of_ple_jax_only_keep_mujoco_out_of_the_task_records():
    """The one place left: tasks/ builds a task's env (MuJoCo, MJX) only when asked, so pretraining and `ple-jax
    pretrain` run where MuJoCo is not installed (a device image without it). Everywhere else, ple_jax imports sit at
    the top of their module, where a reader and import-linter see them (the CLI's dispatcher imports only the named
    command's module, so `ple-jax --help` still loads no library)."""
    elsewhere = [where for where, _ in local_imports(ROOT / "src" / "ple_jax") if not where.startswith("ple_jax/tasks/")]
    assert not elsewhere, "function-local imports of ple_jax outside tasks/:\n" + "\n".join(elsewhere)


def test_the_local_import_check_flags_an_unexplained_one(tmp_path):
    pkg = tmp_path / "ple_jax"
    pkg.mkdir()
    (pkg / "m.py").write_text("x = 1  # a comment elsewhere\n\ndef f():\n    from ple_jax.errors import require\n    return require\n\n"
                              "def g():\n    # local: an import cycle\n    from ple_jax.errors import require\n    return require\n")
    assert unexplained_local_imports(pkg) == ["ple_jax/m.py:4: from ple_jax.errors import require"]
