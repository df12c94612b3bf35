//! Dormand–Prince 5(4) with error control, dense output and event location,
//! for right-hand sides that switch on surfaces of the state.
//!
//! # Method
//!
//! The explicit Runge–Kutta pair of Dormand and Prince (DOPRI5; Hairer,
//! Nørsett, Wanner, *Solving ODEs I*, §II.4–II.6): seven stages, the fifth-order
//! solution is propagated (local extrapolation), the embedded fourth-order one
//! gives the error estimate, and the last stage is the first of the next step
//! (FSAL), so an accepted step costs six evaluations of `f`.
//!
//! **Error norm.** With `y₀`, `y₁` the states at the start and end of a step and
//! `e` the difference of the two solutions,
//!
//! ```text
//! err = sqrt( (1/n) Σ_i ( e_i / (atol + rtol · max(|y₀,i|, |y₁,i|)) )² )
//! ```
//!
//! and the step is accepted when `err ≤ 1`. A non-finite `err` (a stage state or
//! rate that is not finite) rejects the step.
//!
//! **Step size.** The PI controller of Hairer's `dopri5`:
//! `h_new = h · min(10, max(0.2, 0.9 · err^(−0.17) · err_old^(0.04)))`
//! after an accepted step (no increase right after a rejection), and
//! `h_new = h · max(0.2, 0.9 · err^(−0.17))` after a rejected one; a step whose
//! right-hand side fails (an [`System::rhs`] error) is rejected with
//! `h ← h/5`. The first step size is Hairer's `hinit` estimate. Steps are
//! never smaller than [`Options::min_step`]; when a step of that size is
//! rejected the integration stops with [`FailureKind::MinStep`], and a call of
//! [`Dopri5::step`] that needs more attempts than its budget stops with
//! [`FailureKind::StepCap`]: the work is bounded.
//!
//! **Dense output.** The fourth-order continuous extension of `dopri5`
//! (`CONTD5`), exact at both ends of the step, from the stages of the step
//! ([`Dopri5::dense`]).
//!
//! # Events
//!
//! The system reports switching functions `g_j(y)` ([`System::switching`]):
//! values whose sign changes where its right-hand side switches branch. The
//! integrator remembers for each function the side `σ_j ∈ {−1, 0, +1}` of the
//! last accepted state (`0`: on the surface). After a step that passes the
//! error test, a function has *crossed* if `σ_j ≠ 0` and `σ_j g_j(y₁) ≤ 0`
//! (reaching the surface counts: a clamped function may stay at 0 past it).
//! Then the crossing is located on the dense output by the Illinois variant of
//! regula falsi, safeguarded by bisection, on `σ_j g_j(y(t))` with the
//! bracket kept (`> 0` before, `≤ 0` after), to `10⁻⁹` of the step (at most
//! [`MAX_ROOT_ITERATIONS`] evaluations).
//!
//! - If most of the step lies past the crossing (beyond [`REDO_THRESHOLD`]),
//!   the step is redone once from its start, ending at the located time: the
//!   stages past a switch saw the other branch of `f`, so the dense output of
//!   a step across it is not to be trusted far from its start.
//! - Otherwise the step is shortened to end at the crossed end of the earliest
//!   bracket, the state taken from the dense output there (near `θ = 0` the
//!   interpolant matches `y` and `f(t, y)`, so its error is of second order in
//!   the part of the step before the crossing).
//! - The system may then put the state exactly onto the surface
//!   ([`System::snap`], e.g. a tank energy onto its threshold), and the
//!   integration restarts there (FSAL dropped; the sides are taken from the
//!   switching functions at the new state, `0` for a function on its surface).
//!
//! A switch can also hide inside a step whose end lies on the old side (the
//! two fields of the switch pushing the blended solution back): the
//! switching functions are therefore also read at every stage, and a step in
//! which a stage crossed but the end did not is retried, ending just past the
//! first-order estimate `τ = −g/ġ` of the crossing (slope from the dense
//! output at `θ → 0`, where it is exact). A step rejected by the error test
//! with such a crossing is retried the same way. When that estimate is below
//! two minimum steps, or when an accepted step ends approaching a surface so
//! closely that the snap changes no entry of `y` by more than its error scale
//! `atol + rtol |y_i|`, the state is put onto the surface where it is: it
//! cannot be told from the surface at the integration's resolution (the snap
//! changes a tank energy by at most `|Ė| · 2 min_step` or its error scale).
//!
//! **Sliding.** A function whose side is `0` raises no event: a state held on
//! the surface by the system's own law (Filippov sliding, where `f` gives a
//! zero rate for the state component on the surface) stays there bitwise, since
//! every stage then adds exact zeros to it. When it leaves the surface, its side
//! is taken from the step's end; the dense output is first checked at
//! `θ = ¼, ½, ¾` for a return to the other side within the same step, which is
//! then located as a crossing.
//!
//! Time discontinuities of `f` (piecewise-constant inputs) are the caller's:
//! [`Dopri5::step`] never steps past its `t_stop`, and [`Dopri5::restart`]
//! starts afresh there.

use anyhow::Result;

/// A system `ẏ = f(t, y)` with switching functions.
pub trait System {
    /// Writes `f(t, y)` into `dy`. An error rejects the step in which it occurs.
    fn rhs(&mut self, t: f64, y: &[f64], dy: &mut [f64]) -> Result<()>;
    /// Writes the switching functions of the last [`System::rhs`] evaluation
    /// into `out` (cleared first); the same number at every call.
    fn switching(&mut self, out: &mut Vec<f64>);
    /// After an event of switching function `k` at the end of an accepted
    /// step: puts `y` onto that surface if the system wants to (returns
    /// whether `y` changed).
    fn snap(&mut self, k: usize, y: &mut [f64]) -> Result<bool>;
    /// At a located event of switching function `k` (never speculatively,
    /// unlike [`System::snap`], which is also tried on copies of `y`): may
    /// change the system's own mode as well as `y`. The default is
    /// [`System::snap`].
    fn event(&mut self, k: usize, y: &mut [f64]) -> Result<bool> {
        self.snap(k, y)
    }
    /// Projects an accepted state onto the admissible set (after every
    /// accepted step, after any snap). The default does nothing.
    fn project(&mut self, y: &mut [f64]) -> Result<()> {
        let _ = y;
        Ok(())
    }
}

/// Integration options.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct Options {
    /// Relative tolerance of the error norm.
    pub rtol: f64,
    /// Absolute tolerance of the error norm (units of each state entry).
    pub atol: f64,
    /// Smallest step size before the integration stops \[s\].
    pub min_step: f64,
    /// Largest step size \[s\].
    pub max_step: f64,
    /// First step size (`None`: Hairer's estimate).
    pub first_step: Option<f64>,
}

/// A step whose first crossing lies beyond this fraction of it is redone
/// (once) to end there; an earlier crossing cuts the step from the dense output.
pub const REDO_THRESHOLD: f64 = 1e-3;

/// Most evaluations spent on locating one crossing.
pub const MAX_ROOT_ITERATIONS: usize = 80;

/// Why an integration stopped.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum FailureKind {
    /// The step size fell below [`Options::min_step`].
    MinStep,
    /// More attempts than the budget of one [`Dopri5::step`] call.
    StepCap,
    /// The right-hand side failed at a state the integrator cannot step back
    /// from (the start or a restart).
    Evaluation,
}

/// An integration failure.
#[derive(Debug)]
pub struct Failure {
    /// What happened.
    pub kind: FailureKind,
    /// Time of the last accepted state \[s\].
    pub t: f64,
    /// Last step size tried \[s\].
    pub h: f64,
    /// The last attempt produced a non-finite state, rate or error.
    pub not_finite: bool,
    /// The last error of the right-hand side, if the last attempt failed there.
    pub error: Option<anyhow::Error>,
}

/// One accepted step.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct StepInfo {
    /// Start \[s\].
    pub t0: f64,
    /// End \[s\].
    pub t1: f64,
    /// Attempts it took (accepted and rejected).
    pub attempts: usize,
    /// A switching function whose crossing ends this step (the earliest).
    pub event: Option<usize>,
}

/// Counters of a run.
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq)]
pub struct Stats {
    /// Accepted steps.
    pub accepted: usize,
    /// Steps rejected by the error test or a failing right-hand side.
    pub rejected: usize,
    /// Steps redone to end at a crossing located in them.
    pub redone: usize,
    /// Events at the end of accepted steps.
    pub events: usize,
    /// Evaluations of the right-hand side.
    pub evaluations: usize,
}

// Dormand–Prince coefficients.
const C2: f64 = 1.0 / 5.0;
const C3: f64 = 3.0 / 10.0;
const C4: f64 = 4.0 / 5.0;
const C5: f64 = 8.0 / 9.0;
const A21: f64 = 1.0 / 5.0;
const A31: f64 = 3.0 / 40.0;
const A32: f64 = 9.0 / 40.0;
const A41: f64 = 44.0 / 45.0;
const A42: f64 = -56.0 / 15.0;
const A43: f64 = 32.0 / 9.0;
const A51: f64 = 19372.0 / 6561.0;
const A52: f64 = -25360.0 / 2187.0;
const A53: f64 = 64448.0 / 6561.0;
const A54: f64 = -212.0 / 729.0;
const A61: f64 = 9017.0 / 3168.0;
const A62: f64 = -355.0 / 33.0;
const A63: f64 = 46732.0 / 5247.0;
const A64: f64 = 49.0 / 176.0;
const A65: f64 = -5103.0 / 18656.0;
const A71: f64 = 35.0 / 384.0;
const A73: f64 = 500.0 / 1113.0;
const A74: f64 = 125.0 / 192.0;
const A75: f64 = -2187.0 / 6784.0;
const A76: f64 = 11.0 / 84.0;
const E1: f64 = 71.0 / 57600.0;
const E3: f64 = -71.0 / 16695.0;
const E4: f64 = 71.0 / 1920.0;
const E5: f64 = -17253.0 / 339200.0;
const E6: f64 = 22.0 / 525.0;
const E7: f64 = -1.0 / 40.0;
const D1: f64 = -12715105075.0 / 11282082432.0;
const D3: f64 = 87487479700.0 / 32700410799.0;
const D4: f64 = -10690763975.0 / 1880347072.0;
const D5: f64 = 701980252875.0 / 199316789632.0;
const D6: f64 = -1453857185.0 / 822651844.0;
const D7: f64 = 69997945.0 / 29380423.0;

const SAFE: f64 = 0.9;
const BETA: f64 = 0.04;
const EXPO1: f64 = 0.2 - BETA * 0.75;
const FAC_MIN: f64 = 0.2; // smallest ratio h_new / h
const FAC_MAX: f64 = 10.0; // largest ratio h_new / h

fn sign(x: f64) -> i8 {
    if x > 0.0 {
        1
    } else if x < 0.0 {
        -1
    } else {
        0
    }
}

/// The DOPRI5 integrator's state.
pub struct Dopri5 {
    opts: Options,
    n: usize,
    t: f64,
    y: Vec<f64>,
    h: f64,
    fac_old: f64,
    k: [Vec<f64>; 7],
    y1: Vec<f64>,
    ys: Vec<f64>,
    // Dense output of the last accepted step: t_old, h_old, coefficients.
    t_old: f64,
    h_old: f64,
    cont: [Vec<f64>; 5],
    sides: Vec<i8>,
    g: Vec<f64>,
    g_new: Vec<f64>,
    scratch: Vec<f64>,
    stats: Stats,
    /// Fraction `c` of the first stage of the last attempt that saw a
    /// switching function on the other side of its surface, and the function.
    stage_cross: Option<(f64, usize)>,
}

impl Dopri5 {
    /// Starts at `(t0, y0)`: evaluates `f`, the switching functions and the
    /// first step size.
    pub fn new<S: System>(
        sys: &mut S,
        t0: f64,
        y0: &[f64],
        opts: Options,
    ) -> Result<Self, Failure> {
        let n = y0.len();
        let z = || vec![0.0; n];
        let mut me = Self {
            opts,
            n,
            t: t0,
            y: y0.to_vec(),
            h: 0.0,
            fac_old: 1e-4,
            k: [z(), z(), z(), z(), z(), z(), z()],
            y1: z(),
            ys: z(),
            t_old: t0,
            h_old: 0.0,
            cont: [z(), z(), z(), z(), z()],
            sides: Vec::new(),
            g: Vec::new(),
            g_new: Vec::new(),
            scratch: z(),
            stats: Stats::default(),
            stage_cross: None,
        };
        me.restart(sys, t0, y0)?;
        me.h = match opts.first_step {
            Some(h) => h.min(opts.max_step),
            None => me.initial_step(sys),
        };
        Ok(me)
    }

    /// The current time \[s\].
    pub fn t(&self) -> f64 {
        self.t
    }

    /// The current state.
    pub fn y(&self) -> &[f64] {
        &self.y
    }

    /// The counters so far.
    pub fn stats(&self) -> Stats {
        self.stats
    }

    /// The step size the next attempt will use \[s\].
    pub fn next_step(&self) -> f64 {
        self.h
    }

    /// Restarts at `(t, y)` (after a change of the right-hand side, e.g. a
    /// reference step or a piecewise input): projects `y`, evaluates `f` and
    /// the switching functions there, takes the sides from their values; the
    /// step size is kept.
    pub fn restart<S: System>(&mut self, sys: &mut S, t: f64, y: &[f64]) -> Result<(), Failure> {
        self.t = t;
        self.y.copy_from_slice(y);
        let fail = |t: f64, e: anyhow::Error| Failure {
            kind: FailureKind::Evaluation,
            t,
            h: 0.0,
            not_finite: false,
            error: Some(e),
        };
        sys.project(&mut self.y).map_err(|e| fail(t, e))?;
        self.stats.evaluations += 1;
        sys.rhs(t, &self.y, &mut self.k[0])
            .map_err(|e| fail(t, e))?;
        sys.switching(&mut self.g);
        self.sides = self.g.iter().map(|&v| sign(v)).collect();
        self.fac_old = 1e-4;
        // No dense output before the first step: a zero-length interval at t.
        self.t_old = t;
        self.h_old = 0.0;
        for c in self.cont.iter_mut() {
            c.fill(0.0);
        }
        self.cont[0].copy_from_slice(&self.y);
        Ok(())
    }

    /// The error scale `atol + rtol · max(|a|, |b|)` of one entry.
    fn scale(&self, a: f64, b: f64) -> f64 {
        self.opts.atol + self.opts.rtol * a.abs().max(b.abs())
    }

    /// Hairer's `hinit`.
    fn initial_step<S: System>(&mut self, sys: &mut S) -> f64 {
        let n = self.n.max(1) as f64;
        let (mut dnf, mut dny) = (0.0, 0.0);
        for i in 0..self.n {
            let sk = self.scale(self.y[i], self.y[i]);
            dnf += (self.k[0][i] / sk).powi(2);
            dny += (self.y[i] / sk).powi(2);
        }
        let (dnf, dny) = (dnf / n, dny / n);
        let mut h = if dnf <= 1e-10 || dny <= 1e-10 {
            1e-6
        } else {
            (dny / dnf).sqrt() * 0.01
        };
        h = h.min(self.opts.max_step);
        for i in 0..self.n {
            self.ys[i] = self.y[i] + h * self.k[0][i];
        }
        self.stats.evaluations += 1;
        let ok = sys.rhs(self.t + h, &self.ys, &mut self.scratch).is_ok();
        let der2 = if ok {
            let mut s = 0.0;
            for i in 0..self.n {
                let sk = self.scale(self.y[i], self.y[i]);
                s += ((self.scratch[i] - self.k[0][i]) / sk).powi(2);
            }
            (s / n).sqrt() / h
        } else {
            f64::INFINITY
        };
        let der12 = der2.abs().max(dnf.sqrt());
        let h1 = if der12 <= 1e-15 {
            (h * 1e-3).max(1e-6)
        } else {
            (0.01 / der12).powf(0.2)
        };
        let h = (100.0 * h).min(h1).min(self.opts.max_step);
        if h.is_finite() && h > 0.0 {
            h.max(self.opts.min_step)
        } else {
            self.opts.min_step.max(1e-6)
        }
    }

    /// One attempt of step `h` from `(t, y)`: stages into `k`, the solution
    /// into `y1`; returns the error norm (NaN/∞ if not finite) or the rhs error.
    fn attempt<S: System>(&mut self, sys: &mut S, h: f64) -> Result<f64, anyhow::Error> {
        let n = self.n;
        let t = self.t;
        self.stage_cross = None;
        let rows: [(f64, &[f64]); 5] = [
            (C2, &[A21]),
            (C3, &[A31, A32]),
            (C4, &[A41, A42, A43]),
            (C5, &[A51, A52, A53, A54]),
            (1.0, &[A61, A62, A63, A64, A65]),
        ];
        for (s, (c, a)) in rows.iter().enumerate() {
            for i in 0..n {
                let mut acc = 0.0;
                for (j, aj) in a.iter().enumerate() {
                    acc += aj * self.k[j][i];
                }
                self.ys[i] = self.y[i] + h * acc;
            }
            if !self.ys.iter().all(|v| v.is_finite()) {
                return Ok(f64::NAN);
            }
            self.stats.evaluations += 1;
            let (_, rest) = self.k.split_at_mut(s + 1);
            sys.rhs(t + c * h, &self.ys, &mut rest[0])?;
            // A stage on the other side of a surface: the step straddles a
            // switch even if its end does not.
            if self.stage_cross.is_none() {
                sys.switching(&mut self.g_new);
                if let Some(j) = self.crossed_index(&self.g_new) {
                    self.stage_cross = Some((*c, j));
                }
            }
        }
        for i in 0..n {
            let k = &self.k;
            self.y1[i] = self.y[i]
                + h * (A71 * k[0][i]
                    + A73 * k[2][i]
                    + A74 * k[3][i]
                    + A75 * k[4][i]
                    + A76 * k[5][i]);
        }
        if !self.y1.iter().all(|v| v.is_finite()) {
            return Ok(f64::NAN);
        }
        self.stats.evaluations += 1;
        let (_, rest) = self.k.split_at_mut(6);
        sys.rhs(t + h, &self.y1, &mut rest[0])?;
        let mut err = 0.0;
        for i in 0..n {
            let k = &self.k;
            let e = h
                * (E1 * k[0][i]
                    + E3 * k[2][i]
                    + E4 * k[3][i]
                    + E5 * k[4][i]
                    + E6 * k[5][i]
                    + E7 * k[6][i]);
            let sk = self.scale(self.y[i], self.y1[i]);
            err += (e / sk).powi(2);
        }
        Ok((err / n.max(1) as f64).sqrt())
    }

    /// Dense-output coefficients of the attempt just made.
    fn build_dense(&mut self, h: f64) {
        for i in 0..self.n {
            let k = &self.k;
            let ydiff = self.y1[i] - self.y[i];
            let bspl = h * k[0][i] - ydiff;
            self.cont[0][i] = self.y[i];
            self.cont[1][i] = ydiff;
            self.cont[2][i] = bspl;
            self.cont[3][i] = ydiff - h * k[6][i] - bspl;
            self.cont[4][i] = h
                * (D1 * k[0][i]
                    + D3 * k[2][i]
                    + D4 * k[3][i]
                    + D5 * k[4][i]
                    + D6 * k[5][i]
                    + D7 * k[6][i]);
        }
        self.t_old = self.t;
        self.h_old = h;
    }

    /// The dense output at `t` of the last accepted step (`t` within it; at
    /// its end it is the accepted state, up to rounding).
    pub fn dense(&self, t: f64, out: &mut [f64]) {
        if t >= self.t || self.h_old <= 0.0 {
            // The end of the step: the accepted (projected, snapped) state.
            out.copy_from_slice(&self.y);
            return;
        }
        dense_eval(&self.cont, (t - self.t_old) / self.h_old, out);
    }

    /// Evaluates `σ g_j` at `θ` of the attempted step (dense coefficients built).
    fn g_at<S: System>(&mut self, sys: &mut S, theta: f64, j: usize) -> Result<f64> {
        dense_eval(&self.cont, theta, &mut self.ys);
        self.stats.evaluations += 1;
        sys.rhs(self.t + theta * self.h_old, &self.ys, &mut self.scratch)?;
        sys.switching(&mut self.g_new);
        Ok(self.g_new.get(j).copied().unwrap_or(0.0))
    }

    /// Locates the crossing of function `j` (side `side`) in `[a, 1]` of the
    /// attempted step, in units of θ; returns θ of the crossed end of the
    /// bracket.
    fn locate<S: System>(
        &mut self,
        sys: &mut S,
        j: usize,
        side: f64,
        a: f64,
        fa: f64,
        fb: f64,
    ) -> Result<f64> {
        let tol = 1e-9;
        let (mut a, mut fa, mut b, mut fb) = (a, fa, 1.0, fb);
        let mut last = 0i8;
        for it in 0..MAX_ROOT_ITERATIONS {
            if b - a <= tol {
                break;
            }
            // Illinois step, bisection every third iteration or when degenerate.
            let mut c = if it % 3 == 2 || fb >= 0.0 || fa <= fb {
                0.5 * (a + b)
            } else {
                (a * fb - b * fa) / (fb - fa)
            };
            if !(c.is_finite() && c > a && c < b) {
                c = 0.5 * (a + b);
            }
            c = c.clamp(a + 0.25 * tol, b - 0.25 * tol);
            let fc = side * self.g_at(sys, c, j)?;
            if fc <= 0.0 {
                b = c;
                fb = fc;
                if last == -1 {
                    fa *= 0.5;
                }
                last = -1;
            } else {
                a = c;
                fa = fc;
                if last == 1 {
                    fb *= 0.5;
                }
                last = 1;
            }
        }
        Ok(b)
    }

    /// One accepted step from the current time, never past `t_stop`, with at
    /// most `budget` attempts. A step in which a switching function crosses
    /// ends at the crossing (state from the dense output, put onto the surface
    /// by [`System::snap`]), and the integration restarts there.
    pub fn step<S: System>(
        &mut self,
        sys: &mut S,
        t_stop: f64,
        budget: usize,
    ) -> Result<StepInfo, Failure> {
        let mut attempts = 0;
        let mut rejected_before = false;
        let mut not_finite = false;
        let mut last_error: Option<anyhow::Error> = None;
        let mut redo = true;
        let h_suggested = self.h;
        // The last attempt was rejected at the smallest step size.
        let mut at_min = false;
        if t_stop <= self.t {
            return Ok(StepInfo {
                t0: self.t,
                t1: self.t,
                attempts: 0,
                event: None,
            });
        }
        loop {
            if attempts >= budget {
                return Err(Failure {
                    kind: FailureKind::StepCap,
                    t: self.t,
                    h: self.h,
                    not_finite,
                    error: last_error,
                });
            }
            let mut h = self.h.min(self.opts.max_step).max(self.opts.min_step);
            if at_min {
                // The smallest step was rejected: the step size collapsed.
                return Err(Failure {
                    kind: FailureKind::MinStep,
                    t: self.t,
                    h,
                    not_finite,
                    error: last_error,
                });
            }
            let mut to_stop = false;
            if self.t + h >= t_stop - 1e-12 * h {
                h = t_stop - self.t;
                to_stop = true;
            }
            attempts += 1;
            let err = match self.attempt(sys, h) {
                Ok(e) => {
                    not_finite = !e.is_finite();
                    last_error = None;
                    e
                }
                Err(e) => {
                    // The right-hand side failed inside the step: retry smaller.
                    not_finite = false;
                    last_error = Some(e);
                    at_min = h <= self.opts.min_step;
                    self.stats.rejected += 1;
                    self.h = h * FAC_MIN;
                    rejected_before = true;
                    continue;
                }
            };
            sys.switching(&mut self.g_new);
            let g_end = self.g_new.clone();
            if err.is_nan() || err > 1.0 {
                at_min = h <= self.opts.min_step;
                self.stats.rejected += 1;
                let fac = if err.is_finite() {
                    (err.powf(EXPO1) / SAFE).min(1.0 / FAC_MIN)
                } else {
                    1.0 / FAC_MIN
                };
                self.h = h / fac;
                rejected_before = true;
                // A crossing in the rejected step (the jump of f there is the
                // likely cause): retry ending near it, if that is shorter.
                if let (true, Some((c, j))) = (err.is_finite(), self.stage_cross) {
                    if let Some(tau) = self.linear_crossing(sys, h, c, j) {
                        if tau <= 2.0 * self.opts.min_step {
                            if let Some(info) = self.snap_here(sys, j, attempts)? {
                                return Ok(info);
                            }
                        }
                        self.h = self.h.min(tau).max(self.opts.min_step);
                    }
                } else if err.is_finite() && self.crossed(&g_end) {
                    self.build_dense(h);
                    let mut sides = self.sides.clone();
                    if let Ok(c) = self.find_events(sys, &g_end, &mut sides, false) {
                        let first = c.iter().map(|c| c.0).fold(1.0, f64::min);
                        self.h = self.h.min(first * h).max(self.opts.min_step);
                    }
                }
                continue;
            }
            // Passed the error test: look for crossings on the dense output.
            self.build_dense(h);
            let mut new_sides = self.sides.clone();
            let crossings = match self.find_events(sys, &g_end, &mut new_sides, true) {
                Ok(c) => c,
                Err(e) => {
                    // The right-hand side failed at an interpolated state.
                    last_error = Some(e);
                    at_min = h <= self.opts.min_step;
                    self.stats.rejected += 1;
                    self.h = h * FAC_MIN;
                    rejected_before = true;
                    continue;
                }
            };
            let first = crossings.iter().map(|c| c.0).fold(f64::INFINITY, f64::min);
            let can_shrink = h > 2.0 * self.opts.min_step;
            if let (false, Some((c, j)), true) = (first.is_finite(), self.stage_cross, can_shrink) {
                // A stage crossed but the end did not (the two fields of the
                // switch pushed it back): the step straddles the switch
                // unseen. Retry ending just past the crossing.
                self.stats.rejected += 1;
                let lin = self.linear_crossing(sys, h, c, j);
                if lin.is_some_and(|tau| tau <= 2.0 * self.opts.min_step) {
                    if let Some(info) = self.snap_here(sys, j, attempts)? {
                        return Ok(info);
                    }
                }
                self.h = lin
                    .unwrap_or(c.min(0.5) * h)
                    .min(0.5 * h)
                    .max(self.opts.min_step);
                rejected_before = true;
                continue;
            }
            if redo && first > REDO_THRESHOLD && first < 1.0 - 1e-9 && can_shrink {
                // Most of the step lies past the crossing, where its stages saw
                // the other branch of f: redo it once, ending at the crossing.
                redo = false;
                self.stats.redone += 1;
                self.h = (first * h).max(self.opts.min_step);
                continue;
            }
            let t0 = self.t;
            let g_prev = self.g.clone();
            let floor = if to_stop {
                Some(self.h)
            } else if !redo && !rejected_before {
                Some(h_suggested)
            } else {
                None
            };
            self.accept(sys, h, to_stop, t_stop, rejected_before, floor, err, &g_end);
            if !first.is_finite() {
                self.sides = new_sides;
                for (s, &ge) in self.sides.iter_mut().zip(&g_end) {
                    if ge != 0.0 {
                        *s = sign(ge);
                    }
                }
                // Approaching a surface to within the tolerances: put the
                // state onto it (it cannot be told apart from the surface),
                // which ends the approach in ever smaller steps.
                let near = self.near_snap(sys, &g_prev, &g_end)?;
                if near.is_some() {
                    let y = self.y.clone();
                    let (h_next, dense) = (self.h, self.cont.clone());
                    let t1 = self.t;
                    self.restart(sys, t1, &y)?;
                    self.cont = dense;
                    self.t_old = t0;
                    self.h_old = h;
                    self.h = h_next;
                    self.stats.events += 1;
                }
                return Ok(StepInfo {
                    t0,
                    t1: self.t,
                    attempts,
                    event: near,
                });
            }
            // End the step at the earliest crossing (the crossed end of its
            // bracket), from the dense output.
            self.stats.events += 1;
            if first < 1.0 {
                self.t = t0 + first * h;
                dense_eval(&self.cont, first, &mut self.y);
            }
            let mut event = None;
            for &(theta, j) in &crossings {
                if theta <= first + 1e-9 {
                    event = event.or(Some(j));
                    sys.event(j, &mut self.y).map_err(|e| Failure {
                        kind: FailureKind::Evaluation,
                        t: self.t,
                        h,
                        not_finite: false,
                        error: Some(e),
                    })?;
                }
            }
            // Continue from the switch itself: f and the switching functions
            // there (a function put onto its surface gets side 0); the step's
            // dense output is kept for [t0, t].
            let (h_next, dense, t_event) = (self.h, self.cont.clone(), self.t);
            let y = self.y.clone();
            self.restart(sys, t_event, &y)?;
            self.cont = dense;
            self.t_old = t0;
            self.h_old = h;
            self.h = h_next;
            return Ok(StepInfo {
                t0,
                t1: self.t,
                attempts,
                event,
            });
        }
    }

    /// After an accepted step without crossing: for each function with a
    /// side that moved towards its surface and whose snap would change no
    /// entry of `y` by more than its error scale `atol + rtol |y_i|`, applies
    /// the snap. Returns the first function snapped.
    fn near_snap<S: System>(
        &mut self,
        sys: &mut S,
        g_prev: &[f64],
        g_end: &[f64],
    ) -> Result<Option<usize>, Failure> {
        let mut any = None;
        for (j, (&ge, &gp)) in g_end.iter().zip(g_prev).enumerate() {
            let side = f64::from(self.sides.get(j).copied().unwrap_or(0));
            if side == 0.0 || side * ge >= side * gp {
                continue;
            }
            self.scratch.copy_from_slice(&self.y);
            let snapped = sys.snap(j, &mut self.scratch).map_err(|e| Failure {
                kind: FailureKind::Evaluation,
                t: self.t,
                h: self.h,
                not_finite: false,
                error: Some(e),
            })?;
            if !snapped {
                continue;
            }
            let close = self
                .scratch
                .iter()
                .zip(&self.y)
                .all(|(&a, &b)| (a - b).abs() <= self.scale(b, b));
            if close {
                self.y.copy_from_slice(&self.scratch);
                any = any.or(Some(j));
            }
        }
        Ok(any)
    }

    /// The crossing of function `j` is less than two minimum steps ahead
    /// (first-order estimate): below the time resolution of the integration,
    /// so the state is put onto the surface where it is, and the
    /// integration restarts there (a zero-length step with the event).
    /// `None` if the system has no snap for `j`.
    fn snap_here<S: System>(
        &mut self,
        sys: &mut S,
        j: usize,
        attempts: usize,
    ) -> Result<Option<StepInfo>, Failure> {
        let mut y = self.y.clone();
        let fail = |t: f64, e: anyhow::Error| Failure {
            kind: FailureKind::Evaluation,
            t,
            h: 0.0,
            not_finite: false,
            error: Some(e),
        };
        if !sys.event(j, &mut y).map_err(|e| fail(self.t, e))? {
            return Ok(None);
        }
        let h_next = self.h;
        self.restart(sys, self.t, &y)?;
        self.h = h_next;
        self.stats.events += 1;
        Ok(Some(StepInfo {
            t0: self.t,
            t1: self.t,
            attempts,
            event: Some(j),
        }))
    }

    /// Whether a function with a side has crossed at the end of the attempt.
    fn crossed(&self, g_end: &[f64]) -> bool {
        self.crossed_index(g_end).is_some()
    }

    /// The first function with a side that has crossed in `g`.
    fn crossed_index(&self, g: &[f64]) -> Option<usize> {
        g.iter()
            .zip(&self.sides)
            .position(|(&g, &s)| s != 0 && f64::from(s) * g <= 0.0)
    }

    /// The step size that ends just past the crossing of function `j`,
    /// estimated to first order from the start of the attempted step `h`
    /// (`g_j(t + τ) ≈ g_j(t) + τ ġ_j(t)`, the slope from the dense output
    /// near `θ = 0`, where it matches `f(t, y)` exactly); `None` if `g_j` is
    /// not approaching its surface there.
    fn linear_crossing<S: System>(&mut self, sys: &mut S, h: f64, c: f64, j: usize) -> Option<f64> {
        let side = f64::from(self.sides.get(j).copied().unwrap_or(0));
        let g0 = side * self.g.get(j).copied()?;
        if side == 0.0 || g0 <= 0.0 {
            return None;
        }
        self.build_dense(h);
        let theta = 1e-3 * c;
        let gp = side * self.g_at(sys, theta, j).ok()?;
        let slope = (gp - g0) / theta; // per unit θ of this step
        if slope.is_nan() || slope >= 0.0 {
            return None;
        }
        let tau = (g0 / -slope) * h * (1.0 + 1e-3);
        (tau.is_finite() && tau > 0.0).then_some(tau.min(h))
    }

    /// The crossings in the attempted step (θ of the crossed end of each
    /// bracket, function index), updating the sides of functions that leave
    /// their surface.
    fn find_events<S: System>(
        &mut self,
        sys: &mut S,
        g_end: &[f64],
        new_sides: &mut [i8],
        leaving: bool,
    ) -> Result<Vec<(f64, usize)>> {
        let mut crossings = Vec::new();
        for (j, &ge) in g_end.iter().enumerate() {
            let side = self.sides.get(j).copied().unwrap_or(0);
            let (side, a, fa) = if side != 0 {
                let s = f64::from(side);
                if s * ge > 0.0 {
                    continue;
                }
                let g0 = self.g.get(j).copied().unwrap_or(s);
                (s, 0.0, s * g0)
            } else {
                if ge == 0.0 || !leaving {
                    continue;
                }
                // Leaving the surface: did it come back within the step?
                let mut found = None;
                for theta in [0.75, 0.5, 0.25] {
                    let v = self.g_at(sys, theta, j)?;
                    if sign(v) == -sign(ge) {
                        found = Some((theta, v));
                        break;
                    }
                }
                let Some((theta, v)) = found else {
                    if let Some(s) = new_sides.get_mut(j) {
                        *s = sign(ge);
                    }
                    continue;
                };
                if let Some(s) = new_sides.get_mut(j) {
                    *s = sign(v);
                }
                let s = f64::from(sign(v));
                (s, theta, s * v)
            };
            let b = self.locate(sys, j, side, a, fa, side * ge)?;
            crossings.push((b, j));
        }
        Ok(crossings)
    }

    /// Accepts the attempt of size `h`: moves the state, FSAL, next `h`.
    #[allow(clippy::too_many_arguments)]
    fn accept<S: System>(
        &mut self,
        sys: &mut S,
        h: f64,
        to_stop: bool,
        t_stop: f64,
        rejected_before: bool,
        floor: Option<f64>,
        err: f64,
        g_end: &[f64],
    ) {
        self.stats.accepted += 1;
        self.t = if to_stop { t_stop } else { self.t + h };
        self.y.copy_from_slice(&self.y1);
        let _ = sys.project(&mut self.y);
        let (k0, rest) = self.k.split_at_mut(1);
        k0[0].copy_from_slice(&rest[5]);
        self.g.clear();
        self.g.extend_from_slice(g_end);
        // Step size for the next step (PI control).
        let fac11 = err.max(1e-300).powf(EXPO1);
        let mut fac = fac11 / self.fac_old.powf(BETA);
        fac = (fac / SAFE).clamp(1.0 / FAC_MAX, 1.0 / FAC_MIN);
        let mut h_new = h / fac;
        if rejected_before {
            h_new = h_new.min(h);
        }
        self.fac_old = err.max(1e-4);
        // A step cut short (by t_stop or to end at a crossing) does not
        // shrink the next one.
        if let Some(f) = floor {
            h_new = h_new.max(f);
        }
        self.h = h_new.min(self.opts.max_step);
    }
}

fn dense_eval(cont: &[Vec<f64>; 5], theta: f64, out: &mut [f64]) {
    let t1 = 1.0 - theta;
    for (i, o) in out.iter_mut().enumerate() {
        *o = cont[0][i]
            + theta * (cont[1][i] + t1 * (cont[2][i] + theta * (cont[3][i] + t1 * cont[4][i])));
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use anyhow::anyhow;

    /// `ẍ = −x` as `y = (x, v)`; switching function `x` (no snap).
    struct Oscillator;

    impl System for Oscillator {
        fn rhs(&mut self, _t: f64, y: &[f64], dy: &mut [f64]) -> Result<()> {
            dy[0] = y[1];
            dy[1] = -y[0];
            Ok(())
        }
        fn switching(&mut self, out: &mut Vec<f64>) {
            out.clear();
        }
        fn snap(&mut self, _k: usize, _y: &mut [f64]) -> Result<bool> {
            Ok(false)
        }
    }

    /// The oscillator with `g = x` reported from the last evaluation.
    struct OscillatorEvents {
        x: f64,
    }

    impl System for OscillatorEvents {
        fn rhs(&mut self, t: f64, y: &[f64], dy: &mut [f64]) -> Result<()> {
            self.x = y[0];
            Oscillator.rhs(t, y, dy)
        }
        fn switching(&mut self, out: &mut Vec<f64>) {
            out.clear();
            out.push(self.x);
        }
        fn snap(&mut self, _k: usize, _y: &mut [f64]) -> Result<bool> {
            Ok(false)
        }
    }

    /// `ẏ = −λ y` with the switching function `y − level`, snapped onto it.
    struct Decay {
        lambda: f64,
        level: f64,
        y: f64,
    }

    impl System for Decay {
        fn rhs(&mut self, _t: f64, y: &[f64], dy: &mut [f64]) -> Result<()> {
            self.y = y[0];
            dy[0] = -self.lambda * y[0];
            Ok(())
        }
        fn switching(&mut self, out: &mut Vec<f64>) {
            out.clear();
            out.push(self.y - self.level);
        }
        fn snap(&mut self, _k: usize, y: &mut [f64]) -> Result<bool> {
            y[0] = self.level;
            Ok(true)
        }
    }

    /// A switched scalar field with an attractive surface `x = 0`:
    /// `ẋ = −1` above, `+½` below, and the Filippov rate 0 exactly on it;
    /// `ż = 1` along the surface. The snap puts `x` onto 0.
    struct Sliding {
        x: f64,
    }

    impl System for Sliding {
        fn rhs(&mut self, _t: f64, y: &[f64], dy: &mut [f64]) -> Result<()> {
            self.x = y[0];
            dy[0] = if y[0] > 0.0 {
                -1.0
            } else if y[0] < 0.0 {
                0.5
            } else {
                0.0
            };
            dy[1] = 1.0;
            Ok(())
        }
        fn switching(&mut self, out: &mut Vec<f64>) {
            out.clear();
            out.push(self.x);
        }
        fn snap(&mut self, _k: usize, y: &mut [f64]) -> Result<bool> {
            y[0] = 0.0;
            Ok(true)
        }
    }

    fn opts(rtol: f64, atol: f64) -> Options {
        Options {
            rtol,
            atol,
            min_step: 1e-12,
            max_step: f64::INFINITY,
            first_step: None,
        }
    }

    /// Fixed steps `h`: tolerances that accept everything and `max_step = h`.
    fn fixed(h: f64) -> Options {
        Options {
            rtol: 1e6,
            atol: 1e6,
            min_step: 1e-12,
            max_step: h,
            first_step: Some(h),
        }
    }

    fn run_to<S: System>(integ: &mut Dopri5, sys: &mut S, t_end: f64) -> usize {
        let mut n = 0;
        while integ.t() < t_end {
            integ.step(sys, t_end, 10_000).expect("step");
            n += 1;
        }
        n
    }

    /// Fifth order: with fixed steps the global error of the oscillator at
    /// `t = 2π` falls by 2⁵ per halving of `h` (observed order in [4.6, 5.4]).
    #[test]
    fn fifth_order_on_the_oscillator() {
        let t_end = 2.0 * std::f64::consts::PI;
        let mut errs = Vec::new();
        for n in [16, 32, 64, 128] {
            let h = t_end / n as f64;
            let mut integ = Dopri5::new(&mut Oscillator, 0.0, &[1.0, 0.0], fixed(h)).unwrap();
            let steps = run_to(&mut integ, &mut Oscillator, t_end);
            assert_eq!(steps, n);
            let y = integ.y();
            errs.push(((y[0] - 1.0).powi(2) + y[1].powi(2)).sqrt());
        }
        for w in errs.windows(2) {
            let order = (w[0] / w[1]).log2();
            assert!((4.6..=5.4).contains(&order), "order {order}: {errs:?}");
        }
        assert!(errs[3] < 1e-9, "{errs:?}");
    }

    /// Tolerance proportionality on `ẏ = −y`: the error at `t = 5` stays
    /// within a small multiple of the tolerance and shrinks with it.
    #[test]
    fn error_control_on_exponential_decay() {
        let mut prev = f64::INFINITY;
        for tol in [1e-6, 1e-8, 1e-10, 1e-12] {
            let mut sys = Decay {
                lambda: 1.0,
                level: -1.0, // never reached
                y: 1.0,
            };
            let mut integ = Dopri5::new(&mut sys, 0.0, &[1.0], opts(tol, tol * 1e-3)).unwrap();
            run_to(&mut integ, &mut sys, 5.0);
            let exact = (-5.0f64).exp();
            let err = (integ.y()[0] - exact).abs() / exact;
            assert!(err < 20.0 * tol, "tol {tol}: relative error {err:e}");
            assert!(err < prev, "tol {tol}: {err:e} not below {prev:e}");
            prev = err;
            let s = integ.stats();
            // Six per attempt (FSAL), one at the start, one for the first step size.
            assert_eq!(s.evaluations, 6 * (s.accepted + s.rejected) + 2);
        }
    }

    /// The dense output is of order 4: its error at interior points falls
    /// by at least 2⁴ per halving of the step (observed ≈ 2⁵ on this problem).
    #[test]
    fn dense_output_order() {
        let mut errs = Vec::new();
        for h in [0.2, 0.1, 0.05] {
            let mut integ = Dopri5::new(&mut Oscillator, 0.0, &[1.0, 0.0], fixed(h)).unwrap();
            let mut worst: f64 = 0.0;
            let mut y = [0.0; 2];
            while integ.t() < 3.0 {
                let info = integ.step(&mut Oscillator, 3.0, 100).unwrap();
                for k in 1..10 {
                    let t = info.t0 + (info.t1 - info.t0) * k as f64 / 10.0;
                    integ.dense(t, &mut y);
                    worst = worst
                        .max((y[0] - t.cos()).abs())
                        .max((y[1] + t.sin()).abs());
                }
                // Exact at the end of the step.
                integ.dense(info.t1, &mut y);
                assert_eq!(y, [integ.y()[0], integ.y()[1]]);
            }
            errs.push(worst);
        }
        for w in errs.windows(2) {
            let order = (w[0] / w[1]).log2();
            assert!(order >= 4.0, "dense order {order}: {errs:?}");
        }
        assert!(errs[2] < 1e-7, "{errs:?}");
    }

    /// Events: the zeros of `x = cos t` at π/2 and 3π/2 end steps to within
    /// 1e-9 s, and a snapped threshold of `ẏ = −y` is met exactly at ln 2.
    #[test]
    fn event_location() {
        let mut sys = OscillatorEvents { x: 1.0 };
        let mut integ = Dopri5::new(&mut sys, 0.0, &[1.0, 0.0], opts(1e-10, 1e-12)).unwrap();
        let mut events = Vec::new();
        while integ.t() < 5.0 {
            let info = integ.step(&mut sys, 5.0, 1000).unwrap();
            if let Some(j) = info.event {
                assert_eq!(j, 0);
                events.push(info.t1);
            }
        }
        let pi = std::f64::consts::PI;
        assert_eq!(events.len(), 2, "{events:?}");
        assert!(
            (events[0] - pi / 2.0).abs() < 1e-9,
            "{:e}",
            events[0] - pi / 2.0
        );
        assert!(
            (events[1] - 1.5 * pi).abs() < 1e-9,
            "{:e}",
            events[1] - 1.5 * pi
        );

        let mut sys = Decay {
            lambda: 1.0,
            level: 0.5,
            y: 1.0,
        };
        let mut integ = Dopri5::new(&mut sys, 0.0, &[1.0], opts(1e-10, 1e-12)).unwrap();
        let mut at = None;
        while integ.t() < 2.0 {
            let info = integ.step(&mut sys, 2.0, 1000).unwrap();
            if info.event.is_some() {
                assert!(at.is_none(), "one crossing only");
                at = Some(info.t1);
                assert_eq!(integ.y()[0], 0.5, "snapped exactly onto the level");
            }
        }
        let at = at.expect("event");
        assert!((at - 2f64.ln()).abs() < 1e-9, "{:e}", at - 2f64.ln());
        // The decay goes on below the level (no sliding there).
        assert!((integ.y()[0] - (-2.0f64).exp()).abs() < 1e-8);
    }

    /// Sliding without chattering: the field of [`Sliding`] reaches `x = 0`
    /// at t = 1; from then on `x` is 0 bitwise, with one event and a few
    /// dozen steps for 10 s, and `z` is still integrated exactly.
    #[test]
    fn sliding_on_an_attractive_surface() {
        let mut sys = Sliding { x: 1.0 };
        let mut integ = Dopri5::new(&mut sys, 0.0, &[1.0, 0.0], opts(1e-10, 1e-12)).unwrap();
        let mut first = None;
        let mut y = [0.0; 2];
        while integ.t() < 10.0 {
            let info = integ.step(&mut sys, 10.0, 1000).unwrap();
            if info.event.is_some() && first.is_none() {
                first = Some(info.t1);
            }
            if info.t1 > 1.0 + 1e-6 {
                assert_eq!(integ.y()[0], 0.0, "left the surface at {}", info.t1);
                integ.dense(0.5 * (info.t0 + info.t1).max(1.0 + 1e-6), &mut y);
                assert!(y[0].abs() < 1e-9);
            }
        }
        let first = first.expect("reached the surface");
        assert!((first - 1.0).abs() < 1e-9, "{first}");
        let s = integ.stats();
        assert_eq!(s.events, 1, "{s:?}");
        assert!(s.accepted < 60, "{s:?}");
        assert!((integ.y()[1] - 10.0).abs() < 1e-9);
    }

    /// A right-hand side that turns non-finite beyond `y = 2` (on `ẏ = y`)
    /// stops the integration at t = ln 2 as "not finite"; one that fails
    /// there stops it with its error.
    #[test]
    fn failures_are_reported() {
        struct Nan;
        impl System for Nan {
            fn rhs(&mut self, _t: f64, y: &[f64], dy: &mut [f64]) -> Result<()> {
                dy[0] = if y[0] > 2.0 { f64::NAN } else { y[0] };
                Ok(())
            }
            fn switching(&mut self, out: &mut Vec<f64>) {
                out.clear();
            }
            fn snap(&mut self, _k: usize, _y: &mut [f64]) -> Result<bool> {
                Ok(false)
            }
        }
        let mut integ = Dopri5::new(&mut Nan, 0.0, &[1.0], opts(1e-8, 1e-10)).unwrap();
        let fail = loop {
            if let Err(f) = integ.step(&mut Nan, 2.0, 1000) {
                break f;
            }
        };
        assert!((fail.t - 2f64.ln()).abs() < 1e-6, "{fail:?}");
        assert!(fail.not_finite, "{fail:?}");
        assert_eq!(fail.kind, FailureKind::MinStep);

        struct Limited;
        impl System for Limited {
            fn rhs(&mut self, _t: f64, y: &[f64], dy: &mut [f64]) -> Result<()> {
                if y[0] > 2.0 {
                    return Err(anyhow!("beyond 2"));
                }
                dy[0] = y[0];
                Ok(())
            }
            fn switching(&mut self, out: &mut Vec<f64>) {
                out.clear();
            }
            fn snap(&mut self, _k: usize, _y: &mut [f64]) -> Result<bool> {
                Ok(false)
            }
        }
        let mut integ = Dopri5::new(&mut Limited, 0.0, &[1.0], opts(1e-8, 1e-10)).unwrap();
        let fail = loop {
            match integ.step(&mut Limited, 2.0, 1000) {
                Ok(_) => {}
                Err(f) => break f,
            }
        };
        assert!((fail.t - 2f64.ln()).abs() < 1e-6, "{fail:?}");
        assert_eq!(
            fail.error.map(|e| e.to_string()).as_deref(),
            Some("beyond 2")
        );
    }
}
