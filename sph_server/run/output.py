"""Run output: VTK particle frames + .pvd series, checkpoints, resolved scene, run folders.

* Frames: ``frames/particles_NNNNNN.vtu`` (VTK XML unstructured grid of vertex cells,
  written by meshio) with every particle field as point data (2D positions and vectors
  padded with a zero third component), listed with their times in ``particles.pvd``
  (ParaView opens the series).
* Checkpoint: ``checkpoint.npz`` holding the full simulation state
  (``Simulation.state``), the frame/checkpoint counters and a SHA-256 checksum over all
  arrays; written to a temporary file in the same folder and moved into place with
  ``os.replace`` (atomic), so a crash never leaves a half-written checkpoint.  A resume
  from it continues bit for bit.
* ``scene_resolved.json``: the scene with every default filled in, and the versions of
  Python, numpy, numba, scipy, meshio and keyhole.
* ``run.json`` (DESIGN.md "Run folders", contract): whose folder this is — the scene
  (``name``, ``path``, ``sha256`` of the resolved scene as :func:`scene_identity` defines
  it, ``file_sha256`` of the scene file's bytes), ``started`` (UTC, ISO 8601), ``state``
  (``running``, ``done`` or ``failed``, with ``error``), ``resumed`` (UTC times).
  :class:`RunFolder` decides, before anything in the folder changes, whether a run may use
  it: a new or empty folder always; a folder of a run of the same scene with ``resume``
  (from its checkpoint, or from the start when the run died before its first one); any run
  folder with ``force`` (its run's files are deleted first). Everything else is refused
  with a :class:`RunFolderError` that says why and names ``--resume`` and ``--force``.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import time
import zipfile
import zlib
from pathlib import Path

import numpy as np

from sph_server.base.particles import FIELDS

CHECKPOINT_NAME = "checkpoint.npz"
RUN_NAME = "run.json"


class CheckpointError(RuntimeError):
    """A checkpoint is missing, corrupt (checksum) or does not fit the scene."""


class RunFolderError(RuntimeError):
    """An output folder that this run may not use (another run's, or not a run folder)."""


# ----------------------------------------------------------------------------- VTK
def write_vtu(path, particles, extra=None) -> None:
    """Write particles (every field in ``FIELDS``) as a VTK .vtu point cloud.

    path : str or Path; particles : Particles; extra : dict name -> (n,) or (n, dim) array.
    """
    import meshio

    n, dim = particles.n, particles.dim
    pts = np.zeros((n, 3))
    pts[:, :dim] = particles.x
    data = {}
    items = [(name, particles.field(name)) for name in FIELDS if name != "x"]
    items += list((extra or {}).items())
    for name, arr in items:
        arr = np.asarray(arr)
        if arr.ndim == 2:
            pad = np.zeros((n, 3), dtype=np.float64)
            pad[:, : arr.shape[1]] = arr
            arr = pad
        elif arr.dtype.kind in "iu":
            arr = arr.astype(np.int32)
        data[name] = arr
    cells = [("vertex", np.arange(n, dtype=np.int64).reshape(-1, 1))]
    meshio.write(str(path), meshio.Mesh(pts, cells, point_data=data), file_format="vtu",
                 binary=True)


def von_mises(S):
    """Von Mises equivalent stress of deviatoric stresses, Pa.

    ``sigma_vM = sqrt(3/2 S:S)`` for S (n, dim, dim) deviatoric (traceless) in Pa
    [Timoshenko & Goodier, Theory of Elasticity, §§ 76-77; von Mises 1913]: pure shear tau
    gives sqrt(3) tau, uniaxial stress s (S = s·diag(2/3, -1/3, -1/3)) gives s. In 2D the
    in-plane S of the plane-stress solid is used as it is.
    """
    S = np.asarray(S, dtype=np.float64)
    return np.sqrt(1.5 * np.einsum("nij,nij->n", S, S))


def frame_fields(sim) -> dict:
    """Extra per-particle fields of a frame that live on the Simulation, not the particles:
    with ``[physics] solid = "elastic"`` the von Mises stress of the solid (Pa)."""
    if getattr(sim, "elastic", False):
        return {"von_mises": von_mises(sim.S[: sim.particles.n])}
    return {}


def write_pvd(path, entries) -> None:
    """Write a ParaView .pvd collection: entries = [(time s, relative file name)]."""
    lines = ['<?xml version="1.0"?>',
             '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
             "  <Collection>"]
    for t, name in entries:
        lines.append(f'    <DataSet timestep="{t:.12g}" group="" part="0" file="{name}"/>')
    lines += ["  </Collection>", "</VTKFile>", ""]
    _atomic_write_text(path, "\n".join(lines))


def _atomic_write_text(path, text):
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


# ----------------------------------------------------------------------------- checkpoint
def _checksum(arrays: dict) -> str:
    h = hashlib.sha256()
    for key in sorted(arrays):
        a = np.ascontiguousarray(arrays[key])
        h.update(key.encode())
        h.update(str(a.dtype).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def write_checkpoint(path, sim, meta: dict) -> None:
    """Atomically write ``sim.state()`` + ``meta`` (JSON-able) + checksum to ``path``."""
    path = Path(path)
    arrays = dict(sim.state())
    arrays["meta_json"] = np.frombuffer(
        json.dumps({**meta, "stats": sim.stats.as_dict()}).encode(), dtype=np.uint8)
    digest = _checksum(arrays)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        np.savez(fh, checksum=np.frombuffer(digest.encode(), dtype=np.uint8), **arrays)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def read_checkpoint(path) -> tuple[dict, dict]:
    """Read and verify a checkpoint; returns ``(state arrays, meta)``.

    Raises CheckpointError, naming the file and what is wrong with it, if the file is
    missing, is not an .npz archive (truncated, overwritten), holds an object array (never
    unpickled: ``allow_pickle=False``), lacks its checksum or metadata, or its checksum does
    not match.
    """
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"no checkpoint at {path}")
    try:
        z = np.load(path, allow_pickle=False)
        if not isinstance(z, np.lib.npyio.NpzFile):
            raise CheckpointError(f"{path}: not a checkpoint (a single array, not an .npz archive)")
        with z:
            arrays = {k: z[k] for k in z.files}
    except CheckpointError:
        raise
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError, zlib.error) as exc:
        # BadZipFile / EOFError: truncated or not a zip; ValueError: an object array that
        # would need pickle, or a malformed .npy member; zlib.error: a damaged member
        raise CheckpointError(f"{path}: not a readable checkpoint, the file is corrupt or "
                              f"truncated ({type(exc).__name__}: {exc})") from None
    stored = arrays.pop("checksum", None)
    if stored is None or stored.dtype != np.uint8 or "meta_json" not in arrays:
        raise CheckpointError(f"{path}: not a keyhole checkpoint (no checksum or metadata)")
    if stored.tobytes() != _checksum(arrays).encode():
        raise CheckpointError(f"{path}: checksum mismatch, the checkpoint is corrupt")
    try:
        meta = json.loads(arrays.pop("meta_json").tobytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{path}: its metadata is not JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise CheckpointError(f"{path}: its metadata is not a JSON object")
    return arrays, meta


# ----------------------------------------------------------------------------- metadata
def package_versions() -> dict:
    """Versions of the interpreter and the numerical packages (for reproducibility)."""
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for mod in ("numpy", "numba", "scipy", "meshio"):
        try:
            out[mod] = __import__(mod).__version__
        except Exception:  # pragma: no cover - a missing optional package
            out[mod] = None
    try:
        from importlib.metadata import version

        out["keyhole"] = version("keyhole")
    except Exception:  # pragma: no cover
        out["keyhole"] = None
    return out


def write_resolved_scene(out_dir, scene) -> Path:
    """``out_dir/scene_resolved.json``: the scene with defaults, and package versions."""
    path = Path(out_dir) / "scene_resolved.json"
    _atomic_write_text(path, json.dumps({"scene": scene.to_dict(),
                                         "versions": package_versions()}, indent=2))
    return path


# ----------------------------------------------------------------------------- run folders
#: What a run writes into its folder (and ``--force`` deletes): files, glob patterns, folders.
RUN_FILES = ("run.json", "summary.json", CHECKPOINT_NAME, "scene_resolved.json", "particles.pvd",
             "final_particles.npz")
RUN_PATTERNS = ("*.png", "*.tmp")
RUN_DIRS = ("frames", "surfaces")
#: Scene settings that do not change a run's results: a run may be resumed with others.
_NOT_IDENTITY = {"": ("path", "end_time"), "output": ("checkpoint_interval", "checkpoint_wall_s"),
                 "solver": ("memory_limit_GB",)}


def _identity_dict(d: dict) -> dict:
    """The resolved scene ``d`` (``Scene.to_dict``) as plain JSON values, without the
    settings of ``_NOT_IDENTITY``."""
    d = json.loads(json.dumps(d, default=str))
    for section, keys in _NOT_IDENTITY.items():
        table = d if section == "" else d.get(section, {})
        for key in keys:
            table.pop(key, None)
    return d


def _hash(d: dict) -> str:
    return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()


def scene_identity(scene) -> str:
    """SHA-256 (hex) of the resolved scene (``Scene.to_dict``, canonical JSON) without the
    settings that leave the results unchanged up to the end time: ``path``, ``end_time`` (a
    run may be resumed to a later end), ``output.checkpoint_interval``,
    ``output.checkpoint_wall_s`` and ``solver.memory_limit_GB``."""
    return _hash(_identity_dict(scene.to_dict()))


def keys_added_since(old_resolved: dict, scene) -> list[str] | None:
    """The scene keys this keyhole resolves that a run written by an older one lacks.

    ``old_resolved`` is the ``scene`` table of that run's ``scene_resolved.json``. When every
    key it has is in ``scene`` with the same value and ``scene`` only adds keys (settings that
    did not exist when the run was written, at their defaults unless the scene file sets
    them), returns their dotted names (sorted; empty when the two are the same); otherwise
    None. A run may then be resumed: its state up to the checkpoint is the older keyhole's,
    what follows has the added settings (``RunFolder`` records them in ``run.json``)."""
    old, new = _identity_dict(old_resolved), _identity_dict(scene.to_dict())
    added: list[str] = []

    def walk(a, b, where):
        if isinstance(a, dict) and isinstance(b, dict):
            for k, v in a.items():
                if k not in b or not walk(v, b[k], f"{where}{k}."):
                    return False
            added.extend(f"{where}{k}" for k in b if k not in a)
            return True
        return a == b

    return sorted(added) if walk(old, new, "") else None


def _file_sha256(path) -> str | None:
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return None


def _utc_now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def _is_run_output(entry: Path) -> bool:
    if entry.is_dir():
        return entry.name in RUN_DIRS
    return entry.name in RUN_FILES or any(entry.match(p) for p in RUN_PATTERNS)


class RunFolder:
    """The claim of one run on its output folder (``run.json``, see the module docstring).

    Construct it before anything is written: it only reads the folder and raises
    :class:`RunFolderError` when the run may not use it. ``resume_from`` is then the
    checkpoint to continue from, or None for a start from t = 0. :meth:`begin` clears an old
    run's files where that was asked for (``force``, or a resume of a run that died before
    its first checkpoint) and writes ``run.json`` with state ``running``; :meth:`finish`
    records ``done`` or ``failed``.

    Parameters
    ----------
    out_dir : str or Path; scene : sph_server.base.scene.Scene;
    resume : bool — continue this scene's run in the folder;
    force : bool — replace whatever run the folder holds.
    """

    def __init__(self, out_dir, scene, *, resume: bool = False, force: bool = False):
        self.out = Path(out_dir)
        self.scene = scene
        self.identity = scene_identity(scene)
        self.resume_from: Path | None = None
        self._clear = False
        self._old: dict | None = None
        self.accepted_identity = self.identity  # an older keyhole's run: its identity
        self.added_keys: list[str] = []  # ... and the settings it lacked
        out, run_json = self.out, self.out / RUN_NAME
        if out.exists() and not out.is_dir():
            raise RunFolderError(f"--out {out} is a file, not a folder")
        entries = sorted(out.iterdir()) if out.is_dir() else []
        if not entries:
            if resume:
                raise RunFolderError(f"--resume: {out} holds no run to continue (it is empty or "
                                     "does not exist); run without --resume to start one")
            return
        hint = "(--resume continues a run of the same scene, --force replaces a run)"
        if not run_json.is_file():
            others = [e.name for e in entries if not _is_run_output(e)]
            if force and not others:  # a run folder written before run.json existed
                self._clear = True
                return
            what = (f"files that are not a run's ({', '.join(others[:5])})" if others
                    else "a run's files but no run.json")
            raise RunFolderError(
                f"--out {out} is not empty and is not a keyhole run folder: it holds {what}. "
                f"Choose a new or empty folder {hint}"
                + ("; --force replaces only a run folder's files" if others else ""))
        try:
            old = json.loads(run_json.read_text())
            old_id = old["scene"]["sha256"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            if force:
                self._clear = True
                return
            raise RunFolderError(f"{run_json} is unreadable ({type(exc).__name__}: {exc}); pass "
                                 f"--force to replace the run in {out}") from None
        self._old = old
        sc = old.get("scene", {})
        theirs = f"scene {sc.get('name')!r} ({sc.get('path')}), {old.get('state', '?')}, started {old.get('started', '?')}"
        if force:
            self._clear = True
            return
        if old_id != self.identity and resume:
            added = self._keys_added(out, old_id)
            if added:  # written by an older keyhole that lacked these settings
                self.added_keys, self.accepted_identity = added, old_id
                old_id = self.identity
        if old_id != self.identity:
            if resume:
                raise RunFolderError(
                    f"--resume refused: {out} holds a run of another scene — {theirs} — not of "
                    f"{scene.path} ({scene.name!r}; the resolved scenes differ). Nothing was changed; "
                    "pass --force to replace that run, or choose another --out")
            raise RunFolderError(
                f"--out {out} holds the run of another scene — {theirs}. Choose another --out, "
                "or pass --force to replace that run (--resume continues only a run of the same scene)")
        if not resume:
            raise RunFolderError(
                f"--out {out} already holds a run of this scene — {theirs}. Pass --resume to "
                "continue it, or --force to start it again from scratch (its files are deleted)")
        ckpt = out / CHECKPOINT_NAME
        if ckpt.exists():
            self.resume_from = ckpt
        else:  # it died before its first checkpoint: nothing to continue, start again
            self._clear = True

    def _keys_added(self, out, old_id) -> list[str] | None:
        """``keys_added_since`` for the run in ``out`` whose identity is ``old_id``, when its
        ``scene_resolved.json`` is that run's (it hashes to ``old_id``); else None."""
        try:
            old_scene = json.loads((out / "scene_resolved.json").read_text())["scene"]
        except (OSError, ValueError, KeyError, TypeError):
            return None
        if not isinstance(old_scene, dict) or _hash(_identity_dict(old_scene)) != old_id:
            return None
        return keys_added_since(old_scene, self.scene)

    def begin(self) -> None:
        """Clear the old run's files if asked for, create the folder, write ``run.json``."""
        if self._clear:
            self.clear()
        self.out.mkdir(parents=True, exist_ok=True)
        old = self._old if self.resume_from is not None else None
        self._record = {
            "scene": {"name": self.scene.name,
                      "path": str(Path(self.scene.path).resolve()) if self.scene.path else "",
                      "sha256": self.identity,
                      "file_sha256": _file_sha256(self.scene.path) if self.scene.path else None},
            "started": old.get("started", _utc_now()) if old else _utc_now(),
            "resumed": (list(old.get("resumed", [])) + [_utc_now()]) if old else [],
            "state": "running",
        }
        added = list(old.get("keys_added", [])) if old else []
        if self.added_keys:
            added.append({"resumed": self._record["resumed"][-1], "keys": self.added_keys})
        if added:
            self._record["keys_added"] = added
        self._write()

    def finish(self, state: str, error: str | None = None) -> None:
        """Record ``done`` or ``failed`` (with the error's message)."""
        self._record["state"] = state
        self._record["ended"] = _utc_now()
        if error is not None:
            self._record["error"] = error
        else:
            self._record.pop("error", None)
        self._write()

    def _write(self):
        _atomic_write_text(self.out / RUN_NAME, json.dumps(self._record, indent=2))

    def clear(self) -> None:
        """Delete what a run writes (RUN_FILES, RUN_PATTERNS, RUN_DIRS) from the folder;
        anything else in it stays."""
        import shutil

        if not self.out.is_dir():
            return
        for entry in self.out.iterdir():
            if _is_run_output(entry):
                if entry.is_dir():
                    shutil.rmtree(entry)
                else:
                    entry.unlink()


def resume_state(ckpt_path, scene, build, accepted_identity=None):
    """Read ``ckpt_path`` and rebuild the run with ``build(state, meta)``; every way a
    checkpoint can fail to fit ``scene`` is a CheckpointError naming the file.
    ``accepted_identity``: the identity of a run written by an older keyhole that
    ``RunFolder`` accepted (``keys_added_since``); default the scene's own."""
    state, meta = read_checkpoint(ckpt_path)
    if meta.get("scene_name") != scene.name:
        raise CheckpointError(f"{ckpt_path} belongs to scene {meta.get('scene_name')!r}, not {scene.name!r}")
    ok = {scene_identity(scene), accepted_identity or scene_identity(scene)}
    if meta.get("scene_sha256", scene_identity(scene)) not in ok:
        raise CheckpointError(f"{ckpt_path} was written by another version of scene {scene.name!r} "
                              "(the resolved scenes differ)")
    try:
        return build(state, meta)
    except (KeyError, ValueError, TypeError, IndexError) as exc:
        raise CheckpointError(f"{ckpt_path} does not fit scene {scene.path or scene.name}: "
                              f"{type(exc).__name__}: {exc}") from None


class WallClock:
    """Due every ``interval_s`` seconds of wall-clock time since the last :meth:`reset`
    (``interval_s = 0``: never)."""

    def __init__(self, interval_s: float):
        self.interval_s = float(interval_s)
        self.reset()

    def reset(self) -> None:
        self.t0 = time.monotonic()

    def due(self) -> bool:
        return self.interval_s > 0 and time.monotonic() - self.t0 >= self.interval_s
