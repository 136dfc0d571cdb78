"""The Simulation's time step: dt limits, the step with its retries (predict, every term's
rates, correct; a non-finite state is undone and retried with half the dt) and the elastic
solid's substeps (multirate).

:class:`StepMixin` is a base class of :class:`sph_server.solver.simulation.Simulation`;
its methods read and set the Simulation's attributes."""

from __future__ import annotations

import math

import numpy as np

from sph_server.base.neighbours import pair_closing_bound
from sph_server.solid.elastic_solid import solid_kick, solid_substep_correct, solid_substep_predict
from sph_server.solid.total_lagrangian import tl_substep_correct, tl_substep_predict
from sph_server.solver.arrays import _EMPTY1, _with_ghost_rows
from sph_server.solver.integrator import (SolverError, correct, correct_stress, first_nonfinite,
                                         max_speed_accel, predict, predict_stress, select_dt,
                                         serial_below)

#: The neighbour list (radius 2h + skin) stays valid while every particle has moved less
#: than this fraction of the skin since it was built (two particles then close in by less
#: than the skin); past it the list is rebuilt, and a step that alone moves a particle past
#: it on a fresh list is halved (with the solid's substeps).
SKIN_STEP_FRACTION = 0.5
#: The ``neighbour_skin`` limit keeps the predicted displacement of a step to this share of
#: what the check allows (``SKIN_STEP_FRACTION * skin``): the bound uses the accelerations
#: at the step's start, and the substeps' own (fast) solid accelerations change inside it.
SKIN_LIMIT_SAFETY = 0.9


class StepMixin:
    """:meth:`step` (with retries and the multirate elastic substeps) and the dt limits."""

    # ------------------------------------------------------------------ time step
    @_with_ghost_rows
    def time_step_limits(self) -> dict:
        """Current dt limits, name -> s (see ``sph_server.solver.integrator``)."""
        sv = self.scene.solver
        lim = {}
        for term in self.terms:
            for name, dt in term.dt_limits(self).items():
                lim.setdefault(name, dt)  # "force": the melt's and the solid's are the same
        if sv.dt_max < math.inf:
            lim["dt_max"] = sv.dt_max
        return lim

    def _elastic_dt(self, vmax):
        """The solid's stable step cfl h / (c_p/sqrt(s) + |v|max) (s; s the mass scaling, its
        waves travel at c_p/sqrt(s)); vmax in m/s."""
        return self.scene.solver.cfl * self.h / (self.c_solid / math.sqrt(self.solid_inertia) + vmax)

    def _skin_dt(self):
        """The ``neighbour_skin`` limit (s): the largest dt whose displacement bound
        ``dt (|v|max + dt/2 |a|max)`` is ``C skin``, ``C = SKIN_LIMIT_SAFETY *
        SKIN_STEP_FRACTION`` (0.45), i.e. ``dt = 2 C skin / (|v|max + sqrt(|v|max^2 +
        2 |a|max C skin))``; +inf if nothing moves or accelerates.

        Why: the acoustic (``cfl h / (c0 + |v|)``) and elastic (``cfl h / (c_p/sqrt(s) +
        |v|)``) limits let a particle move up to ``cfl h |v| / (c + |v|)`` per step, which is
        more than the ``SKIN_STEP_FRACTION skin = 0.1 h`` (skin_factor 0.1 of 2h) the neighbour
        list allows once |v| > 2/3 c (100 m/s at c0 = 150 m/s) — and with the solid's
        substeps the melt step may be up to ``solid_substeps`` elastic steps long.  Such a
        step (frozen spatter flying at ~200 m/s in the tiny weld) was halved by the substep
        displacement check every time it was tried.  ``|v|max`` and ``|a|max`` are over every
        moving particle and ``a`` the rates at the step's start, as in the check's own bound
        (:meth:`_motion_bound`: the limit is the dt at which that bound reaches ``C skin``).
        With substeps ``a`` is only the solid's slow part: its fast (stress) acceleration
        rings many times inside a melt step, and ``dt^2/2`` times it would bound the
        displacement of that ringing far above its amplitude (with it in, the
        free-expansion block of ``test_elastic_substeps`` took 10 melt steps of at most 203
        substeps instead of 5 of 256); the check measures the substeps' real displacement,
        and ``SKIN_LIMIT_SAFETY`` leaves it room.  Only the elastic solid's term asks for it
        (``sph_server.terms.elastic``): a rigid run keeps its limits as they were."""
        vmax, amax = max_speed_accel(self.particles.v, self.a, self.moving)
        reach = SKIN_LIMIT_SAFETY * SKIN_STEP_FRACTION * self.skin
        if reach <= 0.0 or (vmax <= 0.0 and amax <= 0.0):
            return math.inf
        return 2.0 * reach / (vmax + math.sqrt(vmax * vmax + 2.0 * amax * reach))

    def _motion_bound(self, dt):
        """Upper bound on any particle's displacement in a step of dt (m)."""
        vmax, amax = max_speed_accel(self.particles.v, self.a, self.moving)
        return dt * (vmax + 0.5 * dt * amax)

    def _list_expires(self, dt):
        """Whether the neighbour list (radius 2h + skin) may miss a pair within 2h after a
        step of dt (0: at the positions now), by ``[solver] neighbour_check``:

        * ``"fastest"``: the fastest-particle bound summed over the steps since the build,
          ``_disp_bound + dt (|v|max + dt/2 |a|max)``, above half the skin;
        * ``"pairs"``: the two largest displacements since the build, each particle's own
          (``sph_server.base.neighbours.pair_closing_bound``; a particle whose row was
          empty at the build counts only once it has flown across its own gap), above the
          skin together.

        Both bound every pair's approach by the skin; "fastest" takes every particle to be
        where the fastest could be, "pairs" only the two that moved most."""
        if self.neighbour_check == "fastest":
            return self._disp_bound + self._motion_bound(dt) > SKIN_STEP_FRACTION * self.skin
        n = self._real.n
        if self._x_ref is None or self._x_ref.shape[0] != n:
            self._reference_from_bound()
        p = self.particles
        if self._ref_d is None or self._ref_d.shape[0] != n:
            self._ref_d = np.empty(n)
        return pair_closing_bound(p.x, self._x_ref, p.v, self.a, self.moving, dt,
                                  self._ref_planes, self.support, self.support + self.skin,
                                  self._ref_far, self._ref_offset, self._ref_d) > self.skin

    @_with_ghost_rows
    def step(self, t_limit: float = math.inf) -> float:
        """Advance one step (not beyond ``t_limit``); returns the dt taken (s).

        A step whose state turns non-finite is undone and retried with half the dt, up
        to ``solver.max_retries`` times; then :class:`SolverError` names the field and
        the governing limit.

        The step starts from the rates kept from the last one (evaluated at its predicted
        state) unless something made them invalid; a neighbour build here evaluates them
        again at the state now, in the new order, and so does a re-deposit of the heat
        sources at the next step — with ``[solver] reuse_rates`` the kept rates go on
        through the build (``Simulation._mirror_rates``) and a re-deposit replaces only
        the heat sources' part (``Simulation._replace_heat_sources``).
        """
        if self.particles.n != self._n_alloc:
            self._allocate()
            self._update_masks()
        if (self.nbr_start is None or self.nbr_start.shape[0] != self.particles.n + 1
                or math.isinf(self._disp_bound)
                or (self.ghosts is not None and self.ghosts.n_real != self._real.n)):
            # particles were added or deleted: the old list indexes rows that moved
            self._rebuild_neighbours()
            self._rates_valid = False
            self._follow_bound = 0.0  # as the old bound at such a build (source_epoch)
        if not self._rates_valid:
            self._evaluate(self.a, self.drho, self.dh, self.dS)
            self._rates_valid = True
            self._heat_pending = False
        elif self._heat_pending:  # reuse_rates: only the heat sources changed
            self._replace_heat_sources()
            self._heat_pending = False
        limits = self.time_step_limits()
        if self.multirate:  # the speed that set the solid's step, for its substep count
            self._vmax_step = max_speed_accel(self.particles.v, self.a, self.moving)[0]
        if not limits:
            limits["static"] = self.scene.end_time  # nothing evolves
        dt, governing = select_dt(limits)
        if self.t + dt >= t_limit * (1.0 - 1e-12) or t_limit - self.t < 1e-3 * dt:
            dt = t_limit - self.t
            governing = "schedule"
        if dt <= 0.0:
            raise SolverError(f"no time left to step: t = {self.t}, t_limit = {t_limit}")
        if dt < self.scene.solver.dt_min and governing != "schedule":
            raise SolverError(f"dt = {dt:.3e} s from limit '{governing}' is below "
                              f"solver.dt_min = {self.scene.solver.dt_min:.3e} s")
        if self._list_expires(dt):
            self._rebuild_neighbours()
            if self.reuse_rates:
                # the rates in hand go on in the new order (the build permuted them with the
                # particles, _apply_order; folded-back rows mirrored): the ghosts' rows
                self._mirror_rates()
            else:
                self._evaluate(self.a, self.drho, self.dh, self.dS)  # same state, new order
        if self.neighbour_check == "pairs":
            # the sources' follow keeps the old build cadence (source_epoch)
            if self._follow_bound + self._motion_bound(dt) > SKIN_STEP_FRACTION * self.skin:
                self._follow_ticks += 1
                self._follow_bound = 0.0
        p = self.particles
        np.copyto(self.x0, p.x)
        np.copyto(self.v_start, p.v)
        np.copyto(self.rho_start, p.rho)
        if self.has_thermal:
            np.copyto(self.h_start, p.h)
        if self.elastic:
            np.copyto(self.S0, self.S)
        mr = self.multirate
        if mr:
            np.copyto(self.T_n, p.T)
            np.copyto(self.a_fast0, self.a_fast)
            np.copyto(self.drho_fast0, self.drho_fast)
            np.copyto(self.dS0, self.dS)
        sv = self.scene.solver
        for attempt in range(sv.max_retries + 1):
            self._trial_dt = dt  # readable by terms during the evaluation
            bound = self._motion_bound(dt)
            if mr:
                bound = max(bound, self._multirate_step(dt))
            else:
                predict(p.x, p.v, p.rho, p.h if self.has_thermal else _EMPTY1, self.a,
                        self.drho, self.dh, self.moving, self.heat_free, dt)
                if self.elastic:
                    predict_stress(self.S, self.dS, self.solid, dt)
                self._evaluate(self.a_new, self.drho_new, self.dh_new, self.dS_new)
                correct(p.v, p.rho, p.h if self.has_thermal else _EMPTY1, self.v_start, self.rho_start,
                        self.h_start, self.a, self.drho, self.dh, self.a_new, self.drho_new,
                        self.dh_new, self.moving, self.heat_free, dt)
                if self.elastic:
                    correct_stress(self.S, self.S0, self.dS, self.dS_new, self.solid, dt)
            bad = self._first_bad_field()
            past_skin = mr and bad is None and (
                self._disp_bound + bound > SKIN_STEP_FRACTION * self.skin
                if self.neighbour_check == "fastest" else self._list_expires(0.0))
            if bad is None and not past_skin:
                break
            if not past_skin:
                self.stats.rejected_steps += 1
            np.copyto(p.x, self.x0)
            np.copyto(p.v, self.v_start)
            np.copyto(p.rho, self.rho_start)
            if self.has_thermal:
                np.copyto(p.h, self.h_start)
            if self.elastic:
                np.copyto(self.S, self.S0)
            if mr:
                np.copyto(self.a_fast, self.a_fast0)
                np.copyto(self.drho_fast, self.drho_fast0)
                np.copyto(self.dS, self.dS0)
                np.copyto(p.T, self.T_n)
            if past_skin:
                if self._disp_bound > 0.0:
                    # the solid's substeps moved it past what the list has left of its
                    # skin: take the same step again on a fresh list
                    self._rebuild_neighbours()
                    self._evaluate(self.a, self.drho, self.dh, self.dS)
                    return self.step(t_limit)
                # even a fresh list is too short for this step: halve it
                self.stats.rejected_steps += 1
                bad = ("x (solid substeps moved past half the neighbour skin)",
                       int(np.argmax(self.disp2)))
            if attempt == sv.max_retries:
                raise SolverError(
                    f"t = {self.t:.6e} s: field '{bad[0]}' became non-finite at particle "
                    f"{bad[1]} even with dt = {dt:.3e} s after {sv.max_retries} halvings "
                    f"(governing limit: '{governing}'); check c0, dx and the scene's forces")
            dt *= 0.5
        self.a, self.a_new = self.a_new, self.a
        self.drho, self.drho_new = self.drho_new, self.drho
        self.dh, self.dh_new = self.dh_new, self.dh
        if self.elastic and not mr:  # with substeps dS is the last substep's rate already
            self.dS, self.dS_new = self.dS_new, self.dS
        if self.has_thermal:
            self._thermal(p.h)
        self._disp_bound += bound
        self._follow_bound += bound
        self.t = t_limit if governing == "schedule" and attempt == 0 else self.t + dt
        self.dt = dt
        st = self.stats
        st.steps += 1
        if governing != "schedule":  # a step shortened to hit an output time says nothing
            st.smallest_dt = min(st.smallest_dt, dt)
        st.largest_dt = max(st.largest_dt, dt)
        st.governing[governing] = st.governing.get(governing, 0) + 1
        if mr:
            st.substep_steps += 1
            st.substeps_total += self._substeps_last
            st.substeps_max = max(st.substeps_max, self._substeps_last)
        return dt

    def _multirate_step(self, dt):
        """One melt step with the elastic solid in substeps; returns the solid's largest
        displacement in it (m).

        Multiple time stepping as in [Zhang21, sect. 3.3] (SPHinXsys): the solid's force
        splits into a slow part (the melt's reaction and gravity: ``a`` on solid rows),
        exchanged at the melt step, and a fast part (its own stress: ``a_fast``,
        ``drho_fast``, ``dS``) integrated in substeps:

        1. the melt and every enthalpy are predicted as in the single-rate step;
        2. ``k = ceil(dt / dt_solid)`` velocity-Verlet substeps of ``dt/k`` with the fast
           rates and the slow force held at ``a_slow^n``
           (:func:`~sph_server.solid.elastic_solid.solid_substep_predict`), at the temperature
           ``(T^n + T*^{n+1})/2`` (midpoint of the step);
        3. the melt is evaluated against the solid at its new position moving with its
           mean velocity over the step, ``(x^{n+1} - x^n)/dt`` (the time-averaged velocity
           of [Zhang21], which keeps the fast elastic ringing out of the melt's wall),
           giving the slow force at n+1;
        4. the melt is corrected; the solid's velocity gets
           ``dt/2 (a_slow^{n+1} - a_slow^n)``, so that over the step it took the
           trapezoid ``dt/2 (a_slow^n + a_slow^{n+1})`` of the slow force, as the melt.

        The melt takes ``dt/2 (a^n + a^{n+1})`` from the same pair forces whose reaction
        the solid takes in 2. and 4., and the fast forces are pairwise antisymmetric, so
        total momentum is conserved as in the single-rate step.  (Holding the slow force
        over the substeps, rather than the impulse split's half kicks [TBM92], keeps a
        steady load such as gravity from striking the solid twice every melt step: in
        the column test the kicks rang it and lengthened its mean shortening by 30 %.)
        """
        p = self.particles
        h = p.h if self.has_thermal else _EMPTY1
        solid = self.solid
        predict(p.x, p.v, p.rho, h, self.a, self.drho, self.dh, self.mobile,
                self.heat_free, dt)
        self._thermal(p.h)  # T*: the predicted temperature at n+1
        np.add(self.T_n, p.T, out=self.T_sub)
        self.T_sub *= 0.5
        k = max(1, math.ceil(dt / self._elastic_dt(self._vmax_step) * (1.0 - 1e-12)))
        dts = dt / k
        self.disp2[:] = 0.0
        disp2 = 0.0
        from sph_server.solver.integrator import SERIAL_BELOW_PAIR_ROWS

        with serial_below(self.n_solid, SERIAL_BELOW_PAIR_ROWS):  # as _solid_fast_rates
            for _ in range(k if self.tl else 0):  # total Lagrangian: x and v only
                tl_substep_predict(p.x, p.v, self.a_fast, self.a, solid, dts, self.v_sub0,
                                   self.x0, self.disp2)
                self._solid_fast_rates(self.a_fast_new, self.drho_fast_new, self.dS_new,
                                       self.T_sub)
                tl_substep_correct(p.v, self.v_sub0, self.a_fast, self.a_fast_new, self.a,
                                   solid, dts)
                self.a_fast, self.a_fast_new = self.a_fast_new, self.a_fast
                disp2 = max(disp2, float(self.disp2.max()))
            for _ in range(0 if self.tl else k):
                solid_substep_predict(p.x, p.v, p.rho, self.S, self.a_fast, self.a,
                                      self.drho_fast, self.dS, solid, dts, self.v_sub0,
                                      self.rho_sub0, self.S_sub0, self.x0, self.disp2)
                self._solid_fast_rates(self.a_fast_new, self.drho_fast_new, self.dS_new,
                                       self.T_sub)
                solid_substep_correct(p.v, p.rho, self.S, self.v_sub0, self.rho_sub0,
                                      self.S_sub0, self.a_fast, self.drho_fast, self.dS,
                                      self.a_fast_new, self.drho_fast_new, self.dS_new, self.a,
                                      solid, dts)
                self.a_fast, self.a_fast_new = self.a_fast_new, self.a_fast
                self.drho_fast, self.drho_fast_new = self.drho_fast_new, self.drho_fast
                self.dS, self.dS_new = self.dS_new, self.dS
                disp2 = max(disp2, float(self.disp2.max()))
        self._substeps_last = k
        np.copyto(self.v_end, p.v)
        sel = solid.view(bool)
        p.v[sel] = (p.x[sel] - self.x0[sel]) / dt
        self._evaluate(self.a_new, self.drho_new, self.dh_new, fast=False)
        correct(p.v, p.rho, h, self.v_start, self.rho_start, self.h_start, self.a, self.drho, self.dh,
                self.a_new, self.drho_new, self.dh_new, self.mobile, self.heat_free, dt)
        solid_kick(p.v, self.v_end, self.a_new, self.a, solid, 0.5 * dt)
        return math.sqrt(disp2)

    def _first_bad_field(self):
        p = self.particles
        for name, arr in (("x", p.x), ("v", p.v), ("rho", p.rho),
                          ("h", p.h if self.has_thermal else _EMPTY1),
                          ("S", self.S.reshape(self.S.shape[0], self.dim * self.dim)
                           if self.elastic else _EMPTY1)):
            idx = first_nonfinite(arr.reshape(-1))
            if idx >= 0:
                return name, idx // (arr.shape[1] if arr.ndim == 2 else 1)
        return None
