"""PNG plots of a run folder (``keyhole plot DIR``; also written at the end of ``keyhole run``).

- ``keyhole.png``: keyhole depth, surface radius and aspect ratio depth/(spot radius) against
  time, from ``summary.json`` (the paper's measure, §5.1: ≈1 at 0.5 ms, ≈2 at 1.5 ms for Fe).
- ``temperature_section.png``: temperature of the particles in a thin slab through the beam
  axis at the end of the run (paper Fig. 6), from ``final_particles.npz``.
- ``phase_transitions.png``: the same section coloured by the number of phase transitions
  (paper Fig. 7: 0 never melted, 1 still liquid, 2 melted and solidified, …).
- ``surfaces.png``: the surface sent to the ray tracer at every exchange, cut through the beam
  axis (paper Fig. 5 shows the same meshes in 3D; open ``surfaces/*.stl`` in ParaView).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_keyhole(summary: dict, path: Path) -> Path:
    plt = _plt()
    kh = summary.get("keyhole", [])
    t = np.array([k["t"] for k in kh]) * 1e3
    fig, axes = plt.subplots(3, 1, figsize=(6, 7), sharex=True)
    axes[0].plot(t, [k["depth_m"] * 1e6 for k in kh], "o-")
    axes[0].set_ylabel("depth [µm]")
    axes[1].plot(t, [k["radius_m"] * 1e6 for k in kh], "o-", color="C1")
    axes[1].set_ylabel("radius at surface [µm]")
    axes[2].plot(t, [k["aspect_ratio"] for k in kh], "o-", color="C2")
    axes[2].axhline(1.0, color="grey", lw=0.8, ls="--")
    axes[2].set_ylabel("depth / spot radius")
    axes[2].set_xlabel("time [ms]")
    fig.suptitle(f"{summary.get('scene', '')}: keyhole")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _section(data, width):
    x = data["x"]
    dim = x.shape[1]
    if dim == 2:
        return np.ones(len(x), bool), x[:, 0], x[:, 1]
    axis_y = float(data["beam_y"]) if "beam_y" in data else 0.0
    sel = np.abs(x[:, 1] - axis_y) < width
    return sel, x[sel, 0], x[sel, 2]


def plot_sections(npz_path: Path, out_dir: Path) -> list[Path]:
    plt = _plt()
    data = np.load(npz_path, allow_pickle=False)
    width = float(data["dx"]) * 0.75 if "dx" in data else 1e-5
    sel, u, w = _section(data, width)
    paths = []
    for field, cmap, label, name in (
        ("T", "inferno", "temperature [K]", "temperature_section.png"),
        ("n_transitions", "viridis", "number of phase transitions", "phase_transitions.png"),
    ):
        if field not in data:
            continue
        values = data[field][sel] if data["x"].shape[1] == 3 else data[field]
        fig, ax = plt.subplots(figsize=(7, 4))
        size = max(1.0, 4e4 / max(len(u), 1))
        sc = ax.scatter(u * 1e3, w * 1e3, c=values, s=min(size, 20), cmap=cmap, marker="s", lw=0)
        ax.set_aspect("equal")
        ax.set_xlabel("x [mm]")
        ax.set_ylabel("z [mm]")
        fig.colorbar(sc, ax=ax, label=label, shrink=0.8)
        ax.set_title(f"section through the beam axis, t = {float(data['t']) * 1e3:.3f} ms")
        fig.tight_layout()
        p = out_dir / name
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths


def plot_surfaces(run_dir: Path, summary: dict, path: Path) -> Path | None:
    """Profiles z(x) of the exchanged surfaces near the plane y = beam y (Fig. 5 as a cut)."""
    from protocol.stl import read_stl_file

    stls = sorted((run_dir / "surfaces").glob("surface_*.stl"))
    if not stls:
        return None
    dx = float(summary.get("resolution", {}).get("dx_m", 1e-5))
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4))
    cmap = plt.get_cmap("viridis")
    times = [k["t"] for k in summary.get("keyhole", [])]
    for i, p in enumerate(stls):
        tri = read_stl_file(p).astype(np.float64)
        if not len(tri):
            continue
        v = tri.reshape(-1, 3)
        y0 = np.median(v[:, 1])
        near = np.abs(v[:, 1] - y0) < 0.75 * dx
        if not near.any():
            continue
        order = np.argsort(v[near, 0])
        label = f"{times[i] * 1e3:.2f} ms" if i < len(times) else p.stem
        ax.plot(v[near, 0][order] * 1e3, v[near, 2][order] * 1e3, ".-", ms=2, lw=0.8,
                color=cmap(i / max(len(stls) - 1, 1)), label=label)
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("z [mm]")
    ax.set_aspect("equal")
    ax.set_title("surfaces sent to the ray tracer, cut through the beam axis")
    ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_run(run_dir) -> list[Path]:
    """Draw every plot the files in ``run_dir`` allow; return their paths."""
    d = Path(run_dir)
    summary_path = d / "summary.json"
    if not summary_path.exists():
        raise FileNotFoundError(f"{d} has no summary.json: not a finished keyhole run")
    summary = json.loads(summary_path.read_text())
    paths = []
    if summary.get("keyhole"):
        paths.append(plot_keyhole(summary, d / "keyhole.png"))
    if (d / "final_particles.npz").exists():
        paths += plot_sections(d / "final_particles.npz", d)
    surf = plot_surfaces(d, summary, d / "surfaces.png")
    if surf is not None:
        paths.append(surf)
    return paths
