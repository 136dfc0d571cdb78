"""Per-evaluation records of the recoil term, for ``benchmarks/front_state.py --steps``.

    FRONT_LOG=DIR PYTHONPATH=$PWD:$PWD/benchmarks/front_hook keyhole run SCENE --out OUT

With ``FRONT_LOG`` set (a folder outside the run folder, e.g. OUT_log), every Python process that imports this ``sitecustomize`` wraps
``sph_server.surface.recoil_pressure.RecoilPressure.add_rates`` (the server's recoil term
calls it at every rate evaluation) and appends, per evaluation, to ``DIR/evals.PID.f64`` one row
of ``EVAL_COLS`` and, per evaporating particle (F_i > 0), to ``DIR/sources.PID.f64`` one row of
``SOURCE_COLS`` (raw float64, native byte order; real rows only, quarter-plate values — the
full body is 4 times the sums). It reads the term's inputs and outputs and copies the
acceleration array to difference it; it writes nothing the step reads, so the run's
arithmetic is unchanged (checked: the depth records of a hooked run against an unhooked
one, docs/results.md, ninth pass).

* ``Fz_N``: the vertical recoil force on the real rows, −Σ_j m_j Δa_j,z (> 0 downward), Δa the
  term's contribution to the acceleration.
* ``F_N``: Σ_i F_i = ``last_force_N``; ``Qs_W``: Σ_i Q_s,i = ``last_vapour_kg_s`` H_v.
* ``P_W``: Σ_j q_source_j m_j over the real rows (the laser power deposited, quarter plate).
* ``n_plateau``: real liquid rows on the evaporation plateau (h_ev0 ≤ h < h_ev1).

With ``FRONT_COLUMN_DX`` set too (the run's dx in m), every evaluation also appends to
``DIR/column.PID.f64`` one row of ``COLUMN_COLS``: the three highest matter particles of the
axis column (real rows with x² + y² < (0.8 dx)², the particle nearest the beam axis of each
layer on the quarter plate), each as z (m), h (J/kg), phase, v_z (m/s), highest first
(NaN where the column has fewer), and to ``DIR/column_q.PID.f64`` one row of ``COLUMN_Q_COLS``:
the same three particles' laser source q_source (W/kg) and total heating rate dh (W/kg, laser
and conduction, as the recoil term sees it).
"""

import os

EVAL_COLS = ("t", "dt", "steps", "n_real", "n_sources", "F_N", "Fz_N", "Qs_W", "P_W", "n_plateau")
SOURCE_COLS = ("t", "x", "y", "z", "q_s_W", "F_N", "T_s_K", "m_kg", "dh_Wkg", "q_source_Wkg")
COLUMN_COLS = ("t", "steps") + tuple(f"{q}{k}" for k in (1, 2, 3) for q in ("z", "h", "phase", "vz"))
COLUMN_Q_COLS = ("t", "steps") + tuple(f"{q}{k}" for k in (1, 2, 3) for q in ("q_source", "dh"))

if os.environ.get("FRONT_LOG"):
    import numpy as np

    try:
        from sph_server.heat.enthalpy import H_EV0, H_V
        from sph_server.surface import recoil_pressure as _rp
    except Exception:  # not the keyhole environment: do nothing
        _rp = None
    if _rp is not None:
        _out = os.environ["FRONT_LOG"]
        _col_dx = float(os.environ.get("FRONT_COLUMN_DX", "0"))
        os.makedirs(_out, exist_ok=True)
        _orig = _rp.RecoilPressure.add_rates
        _files = {}

        def _f(name):
            if name not in _files:
                _files[name] = open(os.path.join(_out, f"{name}.{os.getpid()}.f64"), "ab")
            return _files[name]

        def add_rates(self, sim, a, dh):
            before = a.copy() if (a is not None and dh is not None) else None
            _orig(self, sim, a, dh)
            if before is None:
                return
            p = sim.particles
            n_real = int(getattr(sim, "n_real", p.n))
            da = a[:n_real] - before[:n_real]
            Fz = -float(np.sum(p.m[:n_real] * da[:, -1]))
            th = self.thermo[p.material[:n_real]]
            h = p.h[:n_real]
            plateau = int(np.sum((p.phase[:n_real] == 1) & (h >= th[:, H_EV0])
                                 & (h < th[:, H_EV0] + th[:, H_V])))
            P = float(np.sum(p.q_source[:n_real] * p.m[:n_real]))
            src = np.flatnonzero(self.p_evap[:n_real] > 0.0)
            # Q_s,i of the rate form (recoil_mode "increment", the scenes'): m_i max(dh_i, 0)
            q = p.m[src] * np.maximum(dh[src], 0.0)
            F = self.p_evap[src] * self.area(sim)
            row = np.array([sim.t, sim.dt, sim.stats.steps, n_real, src.size, self.last_force_N, Fz,
                            float(q.sum()), P, plateau], dtype=np.float64)
            _f("evals").write(row.tobytes())
            if src.size:
                x = p.x[src]
                rows = np.column_stack([np.full(src.size, sim.t), x[:, 0], x[:, 1], x[:, -1], q, F,
                                        self.T_surface[src], p.m[src], dh[src], p.q_source[src]])
                _f("sources").write(np.ascontiguousarray(rows, dtype=np.float64).tobytes())
            if _col_dx > 0.0:
                x = p.x[:n_real]
                col = np.flatnonzero((x[:, 0] ** 2 + x[:, 1] ** 2 < (0.8 * _col_dx) ** 2) & (p.kind[:n_real] == 0))
                col = col[np.argsort(-x[col, -1])][:3]
                crow = np.full(len(COLUMN_COLS), np.nan)
                qrow = np.full(len(COLUMN_Q_COLS), np.nan)
                crow[0], crow[1] = sim.t, sim.stats.steps
                qrow[0], qrow[1] = sim.t, sim.stats.steps
                for k, i in enumerate(col):
                    crow[2 + 4 * k: 6 + 4 * k] = (x[i, -1], p.h[i], p.phase[i], p.v[i, -1])
                    qrow[2 + 2 * k: 4 + 2 * k] = (p.q_source[i], dh[i])
                _f("column").write(crow.tobytes())
                _f("column_q").write(qrow.tobytes())
            if sim.stats.steps % 200 == 0:
                for fh in _files.values():
                    fh.flush()

        _rp.RecoilPressure.add_rates = add_rates
        import atexit

        atexit.register(lambda: [fh.close() for fh in _files.values()])
