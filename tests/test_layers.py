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
