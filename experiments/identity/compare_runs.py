"""Compare two output folders of run_fixture.py: every JSON equal once the fields that differ between any two runs
are dropped (wall and compile times, device, creation time, working directory; the run folder's own path replaced),
every other file byte for byte except .md (timing columns) and .png; checkpoints and the dataset are inputs.

    python experiments/identity/compare_runs.py runs/identity/before runs/identity/after   # "N files compared, 0 differ"
"""
import sys, json, re
from pathlib import Path
TIMING = re.compile(r"(wall|_s$|_s_|time|compile|steady|device|chunk_s|per_s|sps|created_utc|^cwd$)")
def strip(x):
    if isinstance(x, dict):
        return {k: strip(v) for k, v in x.items() if not TIMING.search(k)}
    if isinstance(x, list):
        return [strip(v) for v in x]
    return x
a, b = Path(sys.argv[1]), Path(sys.argv[2])
bad = 0; n = 0
for f in sorted(a.rglob("*")):
    if f.is_dir() or "checkpoints" in f.parts or f.suffix in (".png", ".hdf5"): continue
    g = b / f.relative_to(a); n += 1
    if not g.exists(): print("missing", g); bad += 1; continue
    if f.suffix == ".json":
        ja, jb = strip(json.loads(f.read_text())), strip(json.loads(g.read_text()))
        # the config paths differ only by the folder
        sa, sb = json.dumps(ja, sort_keys=True).replace(str(a), "X"), json.dumps(jb, sort_keys=True).replace(str(b), "X")
        if sa != sb: print("DIFF", f.relative_to(a)); bad += 1
    elif f.suffix != ".md" and f.read_bytes() != g.read_bytes():
        print("DIFF bytes", f.relative_to(a)); bad += 1
print(f"{n} files compared, {bad} differ")
