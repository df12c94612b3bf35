//! The controller state `(x̂, E)` as one flat vector, its rates and switching functions (docs/tanks.md §7).

use core::ops::Range;

use super::{ControlLevels, Controller, LevelFade, TaskLevel, MAX_LEVELS, MAX_LEVEL_SWITCHES};
use crate::error::{Field, Quantity, Site};
use crate::model::RobotModel;
use crate::tank::Tank;
use crate::task::Spring;
use crate::{Error, Real};

/// A level's chunk of the flat controller state.
pub trait LevelState<T: Real, const N: usize> {
    /// The level's local tank, if it has one and uses it.
    fn local_tank(&self) -> Option<&Tank<T>>;

    /// Number of state entries (`m_i` for `x̂_i` if the level uses a tank, plus one for a local tank).
    fn state_len(&self) -> usize;

    /// Writes the state `(x̂_i, E_i − D_i)` into `out` (length
    /// [`Self::state_len`]): a local tank's entry is its energy less the
    /// level's debt (one of the two is 0).
    fn read_state(&self, out: &mut [T]);

    /// Reads the state from `s`: a non-negative tank entry is the energy
    /// (clamped to `E^max`), a negative one the level's debt on an empty tank.
    fn write_state(&mut self, s: &[T]) -> Result<(), Error>;

    /// Writes the rates `(x̂̇_i, Ė_i)` of the last evaluation into `out`.
    fn read_rates(&self, out: &mut [T]);

    /// Clamps the tank entry of a state chunk to at most `E^max` (below 0
    /// it is a debt, kept).
    fn project_state(&self, s: &mut [T]);

    /// Writes the level's switching functions of the last evaluation into
    /// `out` (order and units: [`Controller::switching`]); returns how many,
    /// at most [`MAX_LEVEL_SWITCHES`].
    fn switching(&self, out: &mut [T]) -> usize;

    /// Puts the state chunk of the level (layout of
    /// [`Self::read_state`]) onto the threshold of its switching
    /// function `k` (level-local index); `false` if `k` has no threshold to
    /// snap onto.
    fn snap_switch(&self, k: usize, s: &mut [T]) -> bool;
}

impl<T, const N: usize, const M: usize, Tk, Sp> LevelState<T, N> for TaskLevel<T, N, M, Tk, Sp>
where
    T: Real,
    Sp: Spring<T, M>,
{
    fn local_tank(&self) -> Option<&Tank<T>> {
        self.state.tank.as_ref().filter(|_| self.uses_tank)
    }

    fn state_len(&self) -> usize {
        if self.uses_tank {
            M + usize::from(self.state.tank.is_some())
        } else {
            0
        }
    }

    fn read_state(&self, out: &mut [T]) {
        if !self.uses_tank {
            return;
        }
        for (o, v) in out.iter_mut().zip(self.state.xhat.as_slice().iter()) {
            *o = *v;
        }
        if let (Some(t), Some(o)) = (self.state.tank.as_ref(), out.get_mut(M)) {
            *o = t.energy() - self.state.debt;
        }
    }

    fn write_state(&mut self, s: &[T]) -> Result<(), Error> {
        if !self.uses_tank {
            return Ok(());
        }
        if !crate::linalg::all_finite(s) {
            return Err(Error::NonFinite(Quantity::ControllerState));
        }
        let mut xhat = self.state.xhat;
        for (x, v) in xhat.iter_mut().zip(s.iter()) {
            *x = *v;
        }
        if let (Some(t), Some(e)) = (self.state.tank.as_mut(), s.get(M)) {
            let zero = T::zero();
            t.set_energy(e.max(zero).min(t.params().e_max()))?;
            self.state.debt = (-*e).max(zero);
        }
        self.state.xhat = xhat;
        self.state.prev_motion = None;
        Ok(())
    }

    fn read_rates(&self, out: &mut [T]) {
        if !self.uses_tank {
            return;
        }
        for (o, v) in out.iter_mut().zip(self.work.xhat_dot.as_slice().iter()) {
            *o = *v;
        }
        if let Some(o) = out.get_mut(M).filter(|_| self.state.tank.is_some()) {
            *o = self.work.diag.tank_rate;
        }
    }

    fn project_state(&self, s: &mut [T]) {
        if let (Some(t), Some(e), true) = (self.state.tank.as_ref(), s.get_mut(M), self.uses_tank) {
            *e = e.min(t.params().e_max());
        }
    }

    fn switching(&self, out: &mut [T]) -> usize {
        let mut n = 0;
        let tank = self.state.tank.as_ref().filter(|_| self.uses_tank);
        if let Some(t) = tank {
            n = t.switching(out);
            // At the integrated coordinate `E_i − D_i` (the debt is owed
            // before the tank refills).
            for o in out.iter_mut().take(n) {
                *o -= self.state.debt;
            }
        }
        let arg = if self.uses_tank {
            &self.state.xhat
        } else {
            &self.work.level.task.x
        };
        if let (Some(v), Some(o)) = (
            self.params.spring.switching(arg, &self.params.reference),
            out.get_mut(n),
        ) {
            *o = v;
            n += 1;
        }
        if let (Some(c), Some(o)) = (self.fade_function(), out.get_mut(n)) {
            *o = c;
            n += 1;
        }
        n
    }

    fn snap_switch(&self, k: usize, s: &mut [T]) -> bool {
        let tank = self.state.tank.as_ref().filter(|_| self.uses_tank);
        match (tank, s.get_mut(M)) {
            (Some(t), Some(e)) if k < t.switch_count() => match t.threshold(k) {
                Some(thr) => {
                    *e = thr;
                    true
                }
                None => false,
            },
            _ => false,
        }
    }
}

impl<T, Mdl, L, const N: usize> Controller<T, Mdl, L, N>
where
    T: Real,
    Mdl: RobotModel<T, N> + ?Sized,
    L: ControlLevels<T, Mdl, N>,
{
    /// then the local tank energies (in level order) or `E_g` last.
    pub fn state_len(&self) -> usize {
        self.layout().1 + usize::from(self.global.is_some())
    }

    /// Where each level's entries lie in the flat state, and where `E_g` goes.
    fn layout(&self) -> ([Range<usize>; MAX_LEVELS], usize) {
        let mut chunks: [Range<usize>; MAX_LEVELS] = Default::default();
        let mut at = 0;
        self.levels.each_ref(|i, l| {
            let n = l.state_len();
            if let Some(chunk) = chunks.get_mut(i) {
                *chunk = at..at + n;
            }
            at += n;
        });
        (chunks, at)
    }

    /// Writes the controller state into `out` (length [`Controller::state_len`]).
    ///
    /// Layout: per tank level `i` (in order) `x̂_i` followed by `E_i − D_i`
    /// for a local tank; then `E_g − D_g` for the global tank (`D` what the
    /// tank owes, 0 unless it is empty).
    pub fn state(&self, out: &mut [T]) -> Result<(), Error> {
        self.check_len(out.len())?;
        let (chunks, at) = self.layout();
        self.levels.each_ref(|i, l| {
            if let Some(chunk) = chunks.get(i).and_then(|r| out.get_mut(r.clone())) {
                l.read_state(chunk);
            }
        });
        if let (Some(g), Some(o)) = (self.global.as_ref(), out.get_mut(at)) {
            *o = g.energy() - self.global_debt;
        }
        Ok(())
    }

    /// Sets the controller state from `s` (layout of [`Controller::state`]).
    /// Non-finite values are rejected and nothing changes.
    ///
    /// A local tank's entry is `E_i − D_i`: a negative value is the level's
    /// debt on an empty tank (docs/singularities.md §3), paid back by the
    /// level's damping before the tank refills; a negative global entry is
    /// the global tank's debt (sampled mode: `step` books one; continuous
    /// time creates none, and its rates are those of an empty tank). Tank
    /// energies above `E^max` are clamped for the evaluation,
    /// which gives the same rates as the unclamped value (at or above `E^max`
    /// the valve is open for inflow, at or below `0 ≤ E^min` the clutch is
    /// disengaged). An integrator stage may step past the limits by its
    /// truncation error; after each *accepted* step the integrator must apply
    /// [`Controller::project_state`] to its own state, or the energy it
    /// overshot past `E^max` would later be paid out although the tank never
    /// held it.
    pub fn set_state(&mut self, s: &[T]) -> Result<(), Error> {
        self.check_len(s.len())?;
        if !crate::linalg::all_finite(s) {
            return Err(Error::NonFinite(Quantity::ControllerState));
        }
        let (chunks, at) = self.layout();
        self.evaluated = false;
        self.prev_q = None;
        self.levels
            .try_each(|i, l| match chunks.get(i).and_then(|r| s.get(r.clone())) {
                Some(chunk) => l.write_state(chunk),
                None => Ok(()),
            })?;
        if let (Some(g), Some(e)) = (self.global.as_mut(), s.get(at)) {
            let clamped = e.max(T::zero()).min(g.params().e_max());
            g.set_energy(clamped)?;
            self.global_debt = (-*e).max(T::zero());
            self.global_debt_next = self.global_debt;
        }
        Ok(())
    }

    /// Projects an integrated state onto the admissible set: every tank entry
    /// clamped to at most `E^max`, the global tank's also to at least 0 — in
    /// continuous time the valve (21) makes `E ≤ E^max` exact and the clutch
    /// (15) keeps `E ≥ 0`, so the clamp only removes the integrator's
    /// overshoot at those switches (and dissipates it, as the valve would).
    /// A local tank's entry below 0 is kept: it is the level's debt
    /// (`E_i − D_i`), and an overshoot below 0 is owed, not forgiven.
    /// Call it after every accepted integration step.
    pub fn project_state(&self, s: &mut [T]) -> Result<(), Error> {
        self.check_len(s.len())?;
        let (chunks, at) = self.layout();
        self.levels.each_ref(|i, l| {
            if let Some(chunk) = chunks.get(i).and_then(|r| s.get_mut(r.clone())) {
                l.project_state(chunk);
            }
        });
        if let (Some(g), Some(e)) = (self.global.as_ref(), s.get_mut(at)) {
            *e = e.max(T::zero()).min(g.params().e_max());
        }
        Ok(())
    }

    /// Writes the rates `(x̂̇, Ė)` of the last evaluation into `out` (layout of
    /// [`Controller::state`]).
    ///
    /// # Errors
    ///
    /// [`Error::NotEvaluated`] unless the last [`Controller::evaluate`] (or
    /// [`Controller::step`], whose rates are those applied over its period)
    /// succeeded and the state was neither set ([`Controller::set_state`])
    /// nor reset ([`Controller::reset`]) since: the rates of a failed
    /// evaluation would be a mix of old and new values. `out` is then left
    /// as it was.
    pub fn rates(&self, out: &mut [T]) -> Result<(), Error> {
        self.check_len(out.len())?;
        if !self.evaluated {
            return Err(Error::NotEvaluated);
        }
        let (chunks, at) = self.layout();
        self.levels.each_ref(|i, l| {
            if let Some(chunk) = chunks.get(i).and_then(|r| out.get_mut(r.clone())) {
                l.read_rates(chunk);
            }
        });
        if let (Some(flow), Some(o)) = (self.global_flow.as_ref(), out.get_mut(at)) {
            *o = flow.rate;
        }
        Ok(())
    }

    /// The switching functions of the last evaluation: values whose sign
    /// changes exactly where the continuous-time law switches branch, for an
    /// integrator to locate as events. Written into `out` (at most
    /// [`MAX_SWITCHES`](super::MAX_SWITCHES), fewer if `out` is shorter); returns how many.
    ///
    /// Order: per level (highest priority first) that uses a local tank
    /// `ℓ_i − E_i^min`, `ℓ_i − E_i^max` and, for a clutch ramp `δ > 0`,
    /// `ℓ_i − (E_i^min + δ)` \[J\] at its state entry `ℓ_i = E_i − D_i`
    /// (clutch (15), valve (21), end of the ramp);
    /// then, for a level whose spring has a switch ([`Spring::switching`]),
    /// its value in the units of `x_i` (e.g. `x̂_5 − x_5^d` of the one-sided
    /// spring of Table I level 5, evaluated at `x̂_i` on tank levels, else at
    /// `x_i`); then, for a level with a fade band, `c_i − c_off` (active) or
    /// `c_i − c_on` (faded out; docs/singularities.md §2); last the global tank's `E_g − E^min`, `E_g − E^max` (and
    /// `E_g − (E^min + δ)`). The number and order are the same at every
    /// evaluation of one controller.
    pub fn switching(&self, out: &mut [T]) -> usize {
        let mut n = 0;
        self.levels.each_ref(|_, l| {
            if let Some(o) = out.get_mut(n..) {
                n += l.switching(o);
            }
        });
        if let (Some(g), Some(o)) = (self.global.as_ref(), out.get_mut(n..)) {
            n += g.switching(o);
        }
        n
    }

    /// After an event of switching function `k` (order of
    /// [`Controller::switching`]), puts the tank energy it measures in the
    /// state `s` (layout of [`Controller::state`]) exactly onto its threshold
    /// (`E^min` or `E^max`), so that the continuous law continues from the
    /// switch itself: sliding on `E^min` or a full tank then gives `Ė = 0`
    /// exactly ([`crate::tank`]). Returns `Ok(false)` and changes nothing for
    /// a function without a threshold (a spring switch, the end of a clutch
    /// ramp) or `k` out of range.
    ///
    /// # Errors
    ///
    /// `s` of the wrong length: [`Error::InvalidParameter`] with
    /// [`Field::Dimensions`].
    pub fn snap_to_switch(&self, k: usize, s: &mut [T]) -> Result<bool, Error> {
        self.check_len(s.len())?;
        let (chunks, at) = self.layout();
        let mut scratch = [T::zero(); MAX_LEVEL_SWITCHES];
        let mut first = 0;
        let mut snapped = None;
        self.levels.each_ref(|i, l| {
            if snapped.is_some() {
                return;
            }
            let n = l.switching(&mut scratch);
            if k < first + n {
                let chunk = chunks.get(i).and_then(|r| s.get_mut(r.clone()));
                snapped = Some(chunk.is_some_and(|c| l.snap_switch(k - first, c)));
            }
            first += n;
        });
        if let Some(done) = snapped {
            return Ok(done);
        }
        if let (Some(g), Some(e)) = (self.global.as_ref(), s.get_mut(at)) {
            if let Some(thr) = k.checked_sub(first).and_then(|j| g.threshold(j)) {
                *e = thr;
                return Ok(true);
            }
        }
        Ok(false)
    }

    fn check_len(&self, len: usize) -> Result<(), Error> {
        if len == self.state_len() {
            Ok(())
        } else {
            Err(Error::InvalidParameter {
                site: Site::Controller,
                field: Field::Dimensions,
            })
        }
    }
}
