"""Bit-for-bit regression check: run scenes, hash their results, compare with stored hashes.

A refactor or a speed-up that keeps the arithmetic must keep every result bit for bit. This
script runs a fixed set of scenes through ``keyhole run`` (the coupled ones with the real ray
tracer on loopback), and hashes

* every array of the final ``checkpoint.npz`` (the whole simulation state: positions,
  velocities, densities, enthalpies, phases, ... and the run's counters), one SHA-256 each,
  but for the neighbour list itself (``nbr_*``) and the count of neighbour builds — the
  search's working state, which a partial rebuild may change while every result stays, and
  the checkpoint's JSON metadata (run counters, scene identity; the results it books — energy,
  keyhole, exchanges — are in ``summary.json``);
* ``summary.json`` with the keys that measure wall-clock time removed (``wall_time_s``,
  ``trace_s``, ``exchange_wait_s``, ...), canonical JSON.

``record`` writes them to ``tests/regression/bitwise_hashes.json`` together with the platform
they were made on (CPU model, machine, numpy/numba/llvmlite versions); ``check`` reruns and
compares. Floating-point results may differ between CPUs and library versions, so on another
platform ``check`` says so and compares nothing (exit 0); on the same platform any difference
is a failure that names the scene and the arrays that moved.

Hashes are rewritten (``record``) only by a change that moves results on purpose — a physics
change — and that commit says which results moved and by how much.

    python benchmarks/bitwise.py check                 # the default (fast) set
    python benchmarks/bitwise.py check --set all       # with the quick welds (minutes)
    python benchmarks/bitwise.py record --set all      # after a physics change only

On another platform, record a local reference from a commit you trust and check against it
(``--hashes FILE``, default ``tests/regression/bitwise_hashes.json``):

    python benchmarks/bitwise.py record --set all --hashes /tmp/here.json   # on main
    python benchmarks/bitwise.py check --set all --hashes /tmp/here.json    # on the branch

A scene entry ``path@end_time`` runs the scene cut at ``end_time`` seconds (a copy of the TOML
whose relative material path is made absolute).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
HASH_FILE = ROOT / "tests" / "regression" / "bitwise_hashes.json"

#: the default set: seconds each on the 2-core development machine
FAST = [
    "tests/data/tiny_spot_weld.toml",
    "scenes/heat_conduction_slab.toml@0.004",
    "scenes/stefan_1d.toml@5e-4",
    "scenes/dam_break_2d.toml@0.02",
    "scenes/thermal_expansion_block.toml@1e-6",
]
#: with the quick welds cut short (a few minutes in all)
ALL = FAST + [
    "scenes/quick_spot_weld.toml@1e-4",
    "scenes/quick_seam_weld.toml@1e-4",
]
SETS = {"fast": FAST, "all": ALL}

#: summary keys that measure wall-clock time or the solver's bookkeeping, not results
_TIMING_KEY = re.compile(r"(wall|_s$|seconds|elapsed|checkpoint$|neighbour_builds|evaluations)")
#: checkpoint arrays that are the neighbour search's working state (a partial rebuild or another
#: cell order may change them while every particle result stays bit for bit)
_NOT_RESULTS = re.compile(r"^nbr_|^meta_json$")
_KEEP = {"sim_time_s", "exchange_interval_s"}


def platform_id() -> dict:
    """What a floating-point result may depend on besides the code: CPU, machine, libraries."""
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:  # no /proc (not Linux): platform.processor() names the CPU
        cpu = cpu or "unknown"
    import llvmlite
    import numba

    return {"cpu": cpu, "machine": platform.machine(), "system": platform.system(),
            "python": platform.python_version(), "numpy": np.__version__,
            "numba": numba.__version__, "llvmlite": llvmlite.__version__}


def _strip_timing(obj):
    if isinstance(obj, dict):
        return {k: _strip_timing(v) for k, v in obj.items()
                if k in _KEEP or not _TIMING_KEY.search(k)}
    if isinstance(obj, list):
        return [_strip_timing(v) for v in obj]
    return obj


def _scene_copy(entry: str, tmp: Path) -> Path:
    """The scene file of ``entry`` (``path`` or ``path@end_time``), cut short in a copy."""
    path, _, end = entry.partition("@")
    src = (ROOT / path).resolve()
    if not end:
        return src
    text = src.read_text()
    text, n = re.subn(r"(?m)^end_time\s*=\s*[^\n#]+", f"end_time = {float(end)!r}", text)
    if n != 1:
        raise SystemExit(f"{src}: no single top-level end_time to cut")

    def absolute(m):
        ref = m.group(2)
        p = src.parent / ref
        return f'{m.group(1)}"{p.as_posix()}"' if p.exists() else m.group(0)

    text = re.sub(r'(?m)^(material\s*=\s*)"([^"]+)"', absolute, text)
    dst = tmp / f"{src.stem}.toml"
    dst.write_text(text)
    return dst


def run_and_hash(entry: str, work: Path) -> dict:
    """Run one scene with ``keyhole run`` and hash its checkpoint arrays and its summary."""
    work.mkdir(parents=True, exist_ok=True)
    scene = _scene_copy(entry, work)
    out = work / "out"
    env = dict(os.environ, PYTHONHASHSEED="0")
    cmd = [sys.executable, "-c", "import sys; from sph_server.cli import keyhole_main; "
           "sys.exit(keyhole_main(sys.argv[1:]))", "run", str(scene), "--out", str(out),
           "--no-progress"]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
    if proc.returncode != 0:
        raise RuntimeError(f"{entry}: keyhole run failed ({proc.returncode}):\n"
                           f"{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}")
    arrays = {}
    with np.load(out / "checkpoint.npz") as z:
        for k in sorted(z.files):
            if k == "checksum" or _NOT_RESULTS.match(k):
                continue
            a = z[k]
            arrays[k] = hashlib.sha256(np.ascontiguousarray(a).tobytes()
                                       + str(a.dtype).encode() + str(a.shape).encode()).hexdigest()
    summary = _strip_timing(json.loads((out / "summary.json").read_text()))
    return {"arrays": arrays,
            "summary": hashlib.sha256(json.dumps(summary, sort_keys=True).encode()).hexdigest()}


def compare(entry: str, stored: dict, got: dict) -> list[str]:
    """Names of what differs between two hash records of one scene (empty: bit for bit)."""
    diffs = [f"array {k}" for k in sorted(set(stored["arrays"]) | set(got["arrays"]))
             if stored["arrays"].get(k) != got["arrays"].get(k)]
    if stored["summary"] != got["summary"]:
        diffs.append("summary.json")
    return [f"{entry}: {d}" for d in diffs]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("action", choices=["record", "check"])
    ap.add_argument("--set", choices=sorted(SETS), default="fast")
    ap.add_argument("--scene", action="append", help="only these entries of the set")
    ap.add_argument("--hashes", type=Path, default=HASH_FILE,
                    help=f"the hash file to record into / check against (default {HASH_FILE})")
    args = ap.parse_args(argv)
    hash_file = args.hashes
    entries = [e for e in SETS[args.set] if not args.scene or e in args.scene]
    stored = json.loads(hash_file.read_text()) if hash_file.exists() else {"scenes": {}}
    here = platform_id()
    if args.action == "check" and stored.get("platform") != here:
        print(f"bitwise: hashes were made on {stored.get('platform')}, this is {here}: "
              "results may differ in the last bits between platforms, nothing compared")
        return 0
    failures = []
    with tempfile.TemporaryDirectory(prefix="keyhole-bitwise-") as tmp:
        for i, entry in enumerate(entries):
            got = run_and_hash(entry, Path(tmp) / f"{i:02d}")
            if args.action == "record":
                stored["scenes"][entry] = got
                print(f"recorded {entry}")
            elif entry not in stored["scenes"]:
                failures.append(f"{entry}: no stored hashes (run record)")
            else:
                d = compare(entry, stored["scenes"][entry], got)
                failures += d
                print(f"{'bit for bit' if not d else 'DIFFERS'}: {entry}")
    if args.action == "record":
        stored["platform"] = here
        hash_file.parent.mkdir(parents=True, exist_ok=True)
        hash_file.write_text(json.dumps(stored, indent=1, sort_keys=True) + "\n")
        return 0
    for f in failures:
        print("bitwise:", f)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
