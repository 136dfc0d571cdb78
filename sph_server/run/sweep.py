"""Parameter sweeps on Dask distributed (``keyhole sweep``, contract in DESIGN.md).

A sweep file names a base scene and the scene keys to vary::

    base = "../quick_spot_weld.toml"          # a scene, relative to this file
    cores_per_point = 1                       # numba threads of one point (default 1)
    [set]                                     # optional: the same override for every point
    "output.checkpoint_interval" = 1.0e-4
    [grid]                                    # every combination, the last key fastest ...
    "laser.power_W" = [1500.0, 3000.0, 4500.0]
    "laser.spot_diameter_m" = [2.0e-4, 3.0e-4]
    # ... or a list of points instead:  [[points]]  "laser.power_W" = 1500.0
    [report]                                  # optional: depth and AR also at these times
    times_s = [2.0e-4, 4.0e-4]

Keys are dotted scene keys (``end_time``, ``laser.power_W``, ``box[0].temperature``). Every
point's scene is the base with the overrides applied and is loaded by the strict scene loader
before anything runs, so an unknown key or an impossible value is refused by name. Relative
paths inside the scene (``material``, ``laser.optics``) stay relative to the base scene.

Each point is one independent co-simulation, exactly as ``keyhole run`` does it (SPH server
and ray tracer as two processes on the worker's loopback), run as one Dask task in its own
folder::

    DIR/sweep.json              the sweep's points (which scene each folder holds)
    DIR/sweep.csv, sweep.png    one row per point / the plots, rewritten as points finish
    DIR/points/NNNN/scene.toml  the point's scene (the base with its overrides)
    DIR/points/NNNN/point.json  its state (running, done, failed, interrupted) and its row
    DIR/points/NNNN/keyhole.log the launcher's messages
    DIR/points/NNNN/run/        the run folder of ``keyhole run scene.toml --out run``

A rerun of the same command skips the points that are done, resumes the others from their
checkpoint (``keyhole run --resume``) where the run has one and starts them afresh where it
has none. A point that fails is a row with its error; the sweep goes on.

Without ``--scheduler`` the sweep starts a ``LocalCluster`` of worker processes with one
thread each, ``cores // cores_per_point`` of them, and gives every point's processes
``NUMBA_NUM_THREADS = cores_per_point``, so the workers' numba threads never outnumber the
cores. With ``--scheduler ADDRESS`` it connects to a running ``dask scheduler`` whose workers
(``dask worker ADDRESS --nthreads 1``) see ``DIR`` at the same path (a shared file system).
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

from sph_server.run.output import CHECKPOINT_NAME, _atomic_write_text
from sph_server.base.scene import SceneError, scene_from_dict

#: columns of sweep.csv after the varied keys (the time columns follow aspect_ratio)
RESULT_COLUMNS = ("status", "depth_m", "aspect_ratio", "absorbed_fraction", "evaporated_kg",
                  "wall_time_s", "error")
_SWEEP_KEYS = {"base", "cores_per_point", "set", "grid", "points", "report", "name"}
_LAUNCH = "import sys; from sph_server.cli import keyhole_main; sys.exit(keyhole_main())"


class SweepError(ValueError):
    """A sweep file or a sweep folder is unusable (the message names the key and the file)."""


@dataclass(frozen=True)
class Point:
    """One point of a sweep: its number, the varied keys' values and its scene (TOML text)."""

    index: int
    values: dict
    scene_toml: str

    @property
    def folder_name(self) -> str:
        return f"{self.index:04d}"


@dataclass(frozen=True)
class Sweep:
    """A loaded sweep file. ``keys``: the varied scene keys in the file's order."""

    path: Path
    base: Path
    keys: tuple[str, ...]
    points: tuple[Point, ...]
    times_s: tuple[float, ...]
    cores_per_point: int


# ----------------------------------------------------------------------------- dotted keys
_PART = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?$")


def _key_path(key: str, where: str) -> list:
    """``"box[0].temperature"`` -> ``["box", 0, "temperature"]``."""
    path = []
    for part in key.split("."):
        m = _PART.match(part)
        if m is None:
            raise SweepError(f"{where}: '{key}' is not a dotted scene key (e.g. 'laser.power_W')")
        path.append(m.group(1))
        if m.group(2) is not None:
            path.append(int(m.group(2)))
    return path


def apply_override(doc: dict, key: str, value, where: str) -> None:
    """Set scene key ``key`` (dotted) to ``value`` in the parsed scene ``doc`` (in place).

    A missing table on the way is created (the scene loader then judges it); a key that
    would go through a value that is not a table, or a list index out of range, is refused.
    """
    path = _key_path(key, where)
    node = doc
    for i, part in enumerate(path[:-1]):
        nxt = path[i + 1]
        if isinstance(part, int):
            if not isinstance(node, list) or part >= len(node):
                raise SweepError(f"{where}: '{key}': the base scene has no {'.'.join(map(str, path[:i]))}[{part}]")
            node = node[part]
            continue
        if not isinstance(node, dict):
            raise SweepError(f"{where}: '{key}': '{part}' is not inside a table")
        if part not in node:
            if isinstance(nxt, int):
                raise SweepError(f"{where}: '{key}': the base scene has no list '{part}'")
            node[part] = {}
        node = node[part]
    last = path[-1]
    if isinstance(last, int) or not isinstance(node, dict):
        raise SweepError(f"{where}: '{key}' must name a value inside a table")
    if isinstance(node.get(last), dict) or isinstance(value, dict):
        raise SweepError(f"{where}: '{key}' names a table; give the keys inside it")
    node[last] = value


def _get(doc: dict, key: str):
    node = doc
    for part in _key_path(key, "?"):
        try:
            node = node[part]
        except (KeyError, IndexError, TypeError):
            return None
    return node


def _absolute_paths(doc: dict, base: Path) -> None:
    """Make the scene's relative file references absolute (they are relative to the base)."""
    mat = doc.get("material")
    if isinstance(mat, str) and (mat.lower().endswith(".toml") or len(Path(mat).parts) > 1):
        if not Path(mat).is_absolute():
            doc["material"] = str((base.parent / mat).resolve())
    laser = doc.get("laser")
    if isinstance(laser, dict) and isinstance(laser.get("optics"), str):
        opt = laser["optics"]
        if opt.lower().endswith(".csv") and not Path(opt).is_absolute():
            laser["optics"] = str((base.parent / opt).resolve())


# ----------------------------------------------------------------------------- TOML out
_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _toml_key(k: str) -> str:
    return k if _BARE.match(k) else json.dumps(k)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def toml_dumps(doc: dict) -> str:
    """A parsed scene (scalars, tables, arrays of tables) as TOML text that reads back equal."""
    def is_table_list(v):
        return isinstance(v, list) and v and all(isinstance(x, dict) for x in v)

    lines = [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in doc.items()
             if not isinstance(v, dict) and not is_table_list(v)]
    for k, v in doc.items():
        if isinstance(v, dict):
            lines += ["", f"[{_toml_key(k)}]"] + [f"{_toml_key(a)} = {_toml_value(b)}" for a, b in v.items()]
    for k, v in doc.items():
        if is_table_list(v):
            for table in v:
                lines += ["", f"[[{_toml_key(k)}]]"] + [f"{_toml_key(a)} = {_toml_value(b)}"
                                                      for a, b in table.items()]
    text = "\n".join(lines) + "\n"
    if tomllib.loads(text) != doc:  # a writer bug must not silently change a point's scene
        raise AssertionError("TOML writer did not round-trip the scene")
    return text


# ----------------------------------------------------------------------------- loading
def load_sweep(path) -> Sweep:
    """Read and check a sweep file: every point's scene is built and loaded strictly.

    Raises
    ------
    SweepError
        naming the key and the file (unknown scene keys come from the scene loader).
    """
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise SweepError(f"sweep file not found: {path}") from None
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"{path}: not valid TOML: {exc}") from None
    for key in doc:
        if key not in _SWEEP_KEYS:
            raise SweepError(f"{path}: unknown key '{key}' (known: {sorted(_SWEEP_KEYS)})")
    if not isinstance(doc.get("base"), str):
        raise SweepError(f"{path}: 'base' (the scene file, relative to the sweep file) is required")
    base = (path.parent / doc["base"]).resolve()
    try:
        base_doc = tomllib.loads(base.read_text())
    except FileNotFoundError:
        raise SweepError(f"{path}: 'base' scene {base} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"{path}: 'base' scene {base} is not valid TOML: {exc}") from None
    cores = doc.get("cores_per_point", 1)
    if isinstance(cores, bool) or not isinstance(cores, int) or cores < 1:
        raise SweepError(f"{path}: 'cores_per_point' must be an integer >= 1, got {cores!r}")
    fixed = doc.get("set", {})
    if not isinstance(fixed, dict):
        raise SweepError(f"{path}: 'set' must be a table of scene keys")
    report = doc.get("report", {})
    if not isinstance(report, dict) or set(report) - {"times_s"}:
        raise SweepError(f"{path}: 'report' takes only 'times_s' (a list of times in s)")
    times = report.get("times_s", [])
    if (not isinstance(times, list)
            or not all(isinstance(t, (int, float)) and not isinstance(t, bool) and t >= 0 for t in times)):
        raise SweepError(f"{path}: 'report.times_s' must be a list of times >= 0 s")

    if ("grid" in doc) == ("points" in doc):
        raise SweepError(f"{path}: give either [grid] (every combination) or [[points]] (a list)")
    if "grid" in doc:
        grid = doc["grid"]
        if not isinstance(grid, dict) or not grid:
            raise SweepError(f"{path}: [grid] must map scene keys to lists of values")
        for k, vals in grid.items():
            if not isinstance(vals, list) or not vals:
                raise SweepError(f"{path}: 'grid.{k}' must be a non-empty list of values")
        keys = tuple(grid)
        overrides = [dict(zip(keys, combo)) for combo in itertools.product(*grid.values())]
    else:
        pts = doc["points"]
        if not isinstance(pts, list) or not pts or not all(isinstance(p, dict) and p for p in pts):
            raise SweepError(f"{path}: [[points]] must be a list of tables of scene keys")
        keys = tuple(dict.fromkeys(k for p in pts for k in p))
        overrides = [dict(p) for p in pts]
    for k in keys:
        if k in fixed:
            raise SweepError(f"{path}: '{k}' is both in [set] and varied")

    points = []
    for i, over in enumerate(overrides):
        where = f"{path} (point {i:04d})"
        scene_doc = json.loads(json.dumps(base_doc))  # deep copy of plain TOML data
        for k, v in {**fixed, **over}.items():
            apply_override(scene_doc, k, v, where)
        _absolute_paths(scene_doc, base)
        try:
            scene_from_dict(scene_doc, f"{where} on {base}")
        except SceneError as exc:
            raise SweepError(str(exc)) from None
        values = {k: over[k] if k in over else _get(scene_doc, k) for k in keys}
        points.append(Point(i, values, toml_dumps(scene_doc)))
    return Sweep(path=path, base=base, keys=keys, points=tuple(points),
                 times_s=tuple(float(t) for t in times), cores_per_point=cores)


# ----------------------------------------------------------------------------- one point
def _time_label(t: float) -> str:
    return f"{t * 1e3:g}ms"


def time_columns(times_s) -> list[str]:
    return [f"{q}_t{_time_label(t)}" for t in times_s for q in ("depth_m", "aspect_ratio")]


def _at_time(keyhole: list, t: float, field: str):
    """``field`` linearly interpolated at time t between the exchanges that bracket it."""
    pts = [(k["t"], k.get(field)) for k in keyhole if k.get(field) is not None]
    if not pts or t < pts[0][0] - 1e-12 or t > pts[-1][0] + 1e-12:
        return None
    for (t0, v0), (t1, v1) in zip(pts, pts[1:]):
        if t0 <= t <= t1:
            return v0 if t1 == t0 else v0 + (v1 - v0) * (t - t0) / (t1 - t0)
    return pts[-1][1]


def row_from_summary(summary: dict, times_s) -> dict:
    """The result columns of one finished run (``summary.json``)."""
    kh = summary.get("keyhole") or []
    last = kh[-1] if kh else {}
    energy = summary.get("energy", {})
    laser_J = energy.get("laser_J") or 0.0
    row = {"depth_m": last.get("depth_m"), "aspect_ratio": last.get("aspect_ratio"),
           "absorbed_fraction": energy.get("absorbed_J", 0.0) / laser_J if laser_J > 0 else None,
           "evaporated_kg": summary.get("evaporated_mass_kg"),
           "wall_time_s": summary.get("wall_time_s")}
    for t in times_s:
        row[f"depth_m_t{_time_label(t)}"] = _at_time(kh, t, "depth_m")
        row[f"aspect_ratio_t{_time_label(t)}"] = _at_time(kh, t, "aspect_ratio")
    return row


def _error_line(log_text: str) -> str:
    """The most telling line of a failed launcher's output: the last 'error' line, else the last."""
    lines = [ln.strip() for ln in log_text.splitlines() if ln.strip()]
    for ln in reversed(lines):
        if "error" in ln.lower():
            return ln
    return lines[-1] if lines else "no message"


def _worker_name() -> str:
    """The Dask worker running this task (its address), or host:pid outside a worker."""
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return f"{os.uname().nodename}:{os.getpid()}"


def _children_cpu_s(before) -> float:
    """User + system CPU seconds of the waited-for child processes since ``before`` (the
    launcher with its server and tracer; one task at a time per worker process)."""
    import resource

    now = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (now.ru_utime - before.ru_utime) + (now.ru_stime - before.ru_stime)


def run_point(point_dir: str, threads: int, times_s=()) -> dict:
    """Run one sweep point (a Dask task): ``keyhole run scene.toml --out run`` in ``point_dir``.

    Resumes from ``run/checkpoint.npz`` where there is one, else starts afresh in an empty
    ``run/``. The launcher's processes get ``NUMBA_NUM_THREADS = threads``. A lock on
    ``point_dir/lock`` is held by the launcher for its whole life, so a retry of this task
    (after a lost worker) waits for an orphaned launcher of the same point instead of
    sharing its folder. Returns the point's row (``status``, results or ``error``), also
    written to ``point.json`` with ``task_s`` (wall time of the task) and ``cpu_s`` (CPU time
    of the point's processes); never raises for a failed run.
    """
    import fcntl
    import resource

    d = Path(point_dir)
    run_dir = d / "run"
    t0 = time.monotonic()
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    lock_fd = os.open(d / "lock", os.O_CREAT | os.O_RDWR, 0o644)
    proc = None
    try:
        fcntl.flock(lock_fd, fcntl.LOCK_EX)
        resume = (run_dir / CHECKPOINT_NAME).is_file()
        if not resume and run_dir.exists():
            shutil.rmtree(run_dir)  # a start that left no checkpoint: begin again
        _atomic_write_text(d / "point.json", json.dumps(
            {"status": "running", "resumed": resume, "worker": _worker_name()}))
        env = dict(os.environ, NUMBA_NUM_THREADS=str(threads), OMP_NUM_THREADS="1",
                   PYTHONUNBUFFERED="1")
        cmd = [sys.executable, "-c", _LAUNCH, "run", str(d / "scene.toml"), "--out", str(run_dir),
               "--no-progress"] + (["--resume"] if resume else [])
        log_path = d / "keyhole.log"
        start = log_path.stat().st_size if log_path.exists() else 0
        with open(log_path, "a") as log:
            log.write(f"# {time.strftime('%Y-%m-%dT%H:%M:%S')} {'resume' if resume else 'start'}\n")
            log.flush()
            proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env,
                                    pass_fds=(lock_fd,))
            rc = proc.wait()
        text = log_path.read_bytes()[start:].decode(errors="replace")
        row = {"status": "failed", "error": ""}
        if rc == 0:
            try:
                summary = json.loads((run_dir / "summary.json").read_text())
                row = {"status": "done", **row_from_summary(summary, times_s), "error": ""}
            except (OSError, ValueError) as exc:
                row["error"] = f"run ended but its summary.json is unreadable: {exc}"
        elif rc == 130:
            row = {"status": "interrupted", "error": "interrupted"}
        else:
            row["error"] = _error_line(text)
        if row.get("wall_time_s") is None:
            row["wall_time_s"] = time.monotonic() - t0
        _atomic_write_text(d / "point.json", json.dumps(
            {"status": row["status"], "row": row, "exit_code": rc, "worker": _worker_name(),
             "task_s": time.monotonic() - t0, "cpu_s": _children_cpu_s(ru0)}))
        return row
    finally:
        if proc is not None and proc.poll() is None:  # the task was torn down: stop the run cleanly
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        os.close(lock_fd)


# ----------------------------------------------------------------------------- outputs
def _fmt(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    return str(v)


def write_csv(path: Path, sweep: Sweep, rows: dict) -> None:
    """``sweep.csv``: one row per point (``point``, varied keys, results), atomically."""
    cols = (["point", *sweep.keys, "status", "depth_m", "aspect_ratio", *time_columns(sweep.times_s)]
            + list(RESULT_COLUMNS[3:]))
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for p in sweep.points:
        row = {"point": p.folder_name, **p.values, "status": "pending", **rows.get(p.index, {})}
        w.writerow([_fmt(row.get(c)) for c in cols])
    _atomic_write_text(path, buf.getvalue())


def _numeric(vals) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals)


def write_plot(path: Path, sweep: Sweep, rows: dict) -> None:
    """``sweep.png``: final depth and aspect ratio against each varied key (every finished point;
    the other keys' values as separate lines), or a 2D map over two keys of a full grid."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    done = [(p, rows[p.index]) for p in sweep.points
            if rows.get(p.index, {}).get("status") == "done"]
    quantities = (("depth_m", "depth [µm]", 1e6), ("aspect_ratio", "depth / spot radius", 1.0))
    keys = sweep.keys
    grid2 = (len(keys) == 2 and all(_numeric([p.values[k] for p in sweep.points]) for k in keys)
             and len({tuple(p.values.values()) for p in sweep.points}) == len(sweep.points))
    if grid2:
        xs = sorted({p.values[keys[0]] for p in sweep.points})
        ys = sorted({p.values[keys[1]] for p in sweep.points})
        grid2 = len(xs) * len(ys) == len(sweep.points)
    if grid2:
        fig, axes = plt.subplots(1, 2, figsize=(10, 4))
        for ax, (q, label, scale) in zip(axes, quantities):
            Z = np.full((len(ys), len(xs)), np.nan)
            for p, r in done:
                if r.get(q) is not None:
                    Z[ys.index(p.values[keys[1]]), xs.index(p.values[keys[0]])] = r[q] * scale
            im = ax.imshow(Z, origin="lower", aspect="auto", cmap="viridis")
            ax.set_xticks(range(len(xs)), [f"{v:g}" for v in xs])
            ax.set_yticks(range(len(ys)), [f"{v:g}" for v in ys])
            ax.set_xlabel(keys[0])
            ax.set_ylabel(keys[1])
            for (iy, ix), z in np.ndenumerate(Z):
                if np.isfinite(z) and Z.size <= 64:  # numbers in the cells of small maps
                    ax.text(ix, iy, f"{z:.3g}", ha="center", va="center", color="w", fontsize=8)
            fig.colorbar(im, ax=ax, label=label)
            ax.set_title(label)
    else:
        fig, axes = plt.subplots(2, len(keys), figsize=(4.5 * len(keys), 6.5), squeeze=False)
        for j, key in enumerate(keys):
            others = [k for k in keys if k != key]
            numeric = _numeric([p.values[key] for p in sweep.points])
            cats = list(dict.fromkeys(str(p.values[key]) for p in sweep.points))
            groups: dict = {}
            for p, r in done:
                groups.setdefault(tuple(p.values[k] for k in others), []).append((p, r))
            for i, (q, label, scale) in enumerate(quantities):
                ax = axes[i, j]
                for g, members in groups.items():
                    pts = [(p.values[key] if numeric else cats.index(str(p.values[key])), r[q] * scale)
                           for p, r in members if r.get(q) is not None]
                    pts.sort()
                    lab = ", ".join(f"{k}={v}" for k, v in zip(others, g))
                    if pts:
                        ax.plot(*zip(*pts), "o-", label=lab or "end of run")
                    if others:
                        continue
                    for t in sweep.times_s:  # one key: the report times as dashed lines
                        col = f"{q}_t{_time_label(t)}"
                        tp = sorted((p.values[key] if numeric else cats.index(str(p.values[key])), r[col] * scale)
                                    for p, r in members if r.get(col) is not None)
                        if tp:
                            ax.plot(*zip(*tp), "s--", ms=4, label=f"t = {_time_label(t)}")
                if not numeric:
                    ax.set_xticks(range(len(cats)), cats, rotation=20)
                ax.set_ylabel(label)
                ax.set_xlabel(key)
                if groups and (others or sweep.times_s):
                    ax.legend(fontsize=7)
    n_failed = sum(1 for r in rows.values() if r.get("status") == "failed")
    fig.suptitle(f"{sweep.path.name}: {len(done)}/{len(sweep.points)} points done"
                 + (f", {n_failed} failed" if n_failed else ""))
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)


#: sweep.png is redrawn at most this often while points finish (and always at the end): a
#: 100-point 2D map takes seconds to draw (docs/scaling.md), sweep.csv milliseconds
PLOT_MIN_INTERVAL_S = 10.0


def write_outputs(out: Path, sweep: Sweep, rows: dict, plot: bool = True) -> None:
    write_csv(out / "sweep.csv", sweep, rows)
    if plot:
        write_plot(out / "sweep.png", sweep, rows)


# ----------------------------------------------------------------------------- the sweep
def prepare(out: Path, sweep: Sweep) -> dict:
    """Create the point folders (or check that ``out`` holds this same sweep); return the
    rows the points that ran before left in their ``point.json`` (done, failed or
    interrupted), by point index."""
    out.mkdir(parents=True, exist_ok=True)
    manifest = out / "sweep.json"
    info = {"sweep": str(sweep.path.resolve()), "base": str(sweep.base), "keys": list(sweep.keys),
            "points": [{"point": p.folder_name, "values": p.values} for p in sweep.points]}
    points_dir = out / "points"
    if manifest.exists() or points_dir.exists():
        for p in sweep.points:
            scene = points_dir / p.folder_name / "scene.toml"
            if scene.exists() and scene.read_text() != p.scene_toml:
                raise SweepError(
                    f"{out} holds another sweep: {scene} differs from point {p.folder_name} of "
                    f"{sweep.path}; give a new --out")
        n_old = len(list(points_dir.iterdir())) if points_dir.exists() else 0
        if n_old > len(sweep.points):
            raise SweepError(f"{out} holds another sweep ({n_old} point folders, {sweep.path} has "
                             f"{len(sweep.points)}); give a new --out")
    done = {}
    for p in sweep.points:
        d = points_dir / p.folder_name
        d.mkdir(parents=True, exist_ok=True)
        if not (d / "scene.toml").exists():
            _atomic_write_text(d / "scene.toml", p.scene_toml)
        try:
            state = json.loads((d / "point.json").read_text())
        except (OSError, ValueError):
            continue
        if state.get("status") != "running" and isinstance(state.get("row"), dict):
            done[p.index] = state["row"]
    _atomic_write_text(manifest, json.dumps(info, indent=2))
    return done


def _cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def connect(scheduler: str | None, workers: int | None, cores_per_point: int):
    """A Dask client: to ``scheduler`` if given, else to a new ``LocalCluster`` on loopback of
    ``workers`` (default cores // cores_per_point) single-threaded worker processes."""
    from distributed import Client, LocalCluster

    if scheduler:
        return Client(scheduler, timeout="30s"), None
    n = workers or max(1, _cores() // cores_per_point)
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                           dashboard_address="127.0.0.1:0", memory_limit=0, silence_logs=40)
    return Client(cluster), cluster


def run_sweep(sweep_file, out, *, scheduler: str | None = None, workers: int | None = None,
              progress: bool = True) -> int:
    """``keyhole sweep``: run every point not yet done; 0 when all are done, 1 when some failed,
    130 when Ctrl-C stopped it (at this process or at a point's processes)."""
    sweep = load_sweep(sweep_file)
    if workers is not None and workers < 1:
        raise SweepError(f"--workers must be >= 1, got {workers}")
    out = Path(out).resolve()
    rows = prepare(out, sweep)
    write_outputs(out, sweep, rows)
    todo = [p for p in sweep.points if rows.get(p.index, {}).get("status") != "done"]
    if not todo:
        print(f"keyhole: all {len(sweep.points)} points of {sweep.path} are done; results in {out}",
              file=sys.stderr)
        return 0
    from distributed import as_completed
    from tqdm import tqdm

    client, cluster = connect(scheduler, workers, sweep.cores_per_point)
    bar = tqdm(total=len(sweep.points), initial=len(sweep.points) - len(todo), unit="point", desc="sweep",
               dynamic_ncols=True, disable=not progress)
    try:
        futures = {}
        for p in todo:
            fut = client.submit(run_point, str(out / "points" / p.folder_name), sweep.cores_per_point,
                                sweep.times_s, key=f"keyhole-point-{p.folder_name}-{time.time_ns()}",
                                pure=False)
            futures[fut] = p
        last_plot = time.monotonic()
        for n_done, fut in enumerate(as_completed(futures), 1):
            p = futures[fut]
            try:
                row = fut.result()
            except Exception as exc:  # a lost worker, a task that could not start: the point's row
                row = {"status": "failed", "error": f"{type(exc).__name__}: {exc}"}
            rows[p.index] = row
            plot = n_done == len(futures) or time.monotonic() - last_plot >= PLOT_MIN_INTERVAL_S
            write_outputs(out, sweep, rows, plot=plot)
            if plot:
                last_plot = time.monotonic()
            bar.update(1)
            if row.get("status") != "done":
                tqdm.write(f"keyhole: point {p.folder_name} {row.get('status')}: {row.get('error')}",
                           file=sys.stderr)
    except KeyboardInterrupt:
        bar.close()
        print(f"keyhole: sweep interrupted; rerun the same command to resume ({out})", file=sys.stderr)
        return 130
    finally:
        bar.close()
        client.close()
        if cluster is not None:
            cluster.close()
    if any(rows[p.index].get("status") == "interrupted" for p in todo):
        # Ctrl-C reached a point's processes (the terminal signals the whole process group)
        # before it reached this loop: the sweep was interrupted, not the point failed
        print(f"keyhole: sweep interrupted; rerun the same command to resume ({out})", file=sys.stderr)
        return 130
    failed = [i for i, r in rows.items() if r.get("status") != "done"]
    print(f"keyhole: {len(sweep.points) - len(failed)}/{len(sweep.points)} points done"
          + (f", {len(failed)} failed (see sweep.csv)" if failed else "") + f"; results in {out}",
          file=sys.stderr)
    return 1 if failed else 0
