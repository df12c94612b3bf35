//! Closed-loop integration of plant and controller (continuous and sampled mode).

use anyhow::{anyhow, Result};
use nalgebra::SVector;
use phic::controller::{ControlLevels, Controller, Diagnostics};
use phic::model::{Dynamics, KinematicTree, RobotModel, TreeDesc};

use crate::scenario::{Gravity, Mode, Pulse};

/// The model type of the simulator.
pub type Tree<const N: usize, const F: usize> = KinematicTree<f64, N, F>;

/// One level's recorded quantities at one instant (SPEC §8).
#[derive(Copy, Clone, Debug, Default, PartialEq)]
pub struct LevelSample {
    /// `T_i` \[J\].
    pub kinetic: f64,
    /// `V_i` \[J\].
    pub potential: f64,
    /// Local tank energy `E_i` \[J\] (none without local tank).
    pub tank: Option<f64>,
    /// `S_i` \[J\].
    pub storage: f64,
    /// Clutch `β_i`.
    pub beta: f64,
    /// Valve `α_i`.
    pub alpha: f64,
    /// `‖x_i − x_i^d‖`.
    pub task_error: f64,
    /// `‖x̂_i − x_i‖`.
    pub deviation: f64,
    /// `q̇ᵀ τ_i^p` \[W\].
    pub port_power: f64,
    /// Condition indicator of `J̄_i M⁻¹ J̄_iᵀ` (levels above the last).
    pub conditioning: Option<f64>,
}

/// Everything recorded at one instant.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Sample {
    /// Time \[s\].
    pub t: f64,
    /// Reference segment (incremented at every reference step).
    pub segment: usize,
    /// Per level.
    pub levels: Vec<LevelSample>,
    /// `Σ T_i` \[J\].
    pub kinetic: f64,
    /// `Σ V_i` \[J\].
    pub potential: f64,
    /// All tank energies \[J\].
    pub tanks: f64,
    /// Total storage `S` \[J\].
    pub storage: f64,
    /// Global tank energy \[J\].
    pub global_tank: Option<f64>,
    /// Configuration.
    pub q: Vec<f64>,
    /// Velocity.
    pub qd: Vec<f64>,
    /// Commanded torque `τ` of the controller (plant-with-gravity convention).
    pub tau: Vec<f64>,
}

impl Sample {
    fn from_diag(t: f64, segment: usize, d: &Diagnostics<f64>, q: &[f64]) -> Self {
        let levels = d
            .levels()
            .iter()
            .map(|l| LevelSample {
                kinetic: l.kinetic,
                potential: l.potential,
                tank: l.tank,
                storage: l.storage,
                beta: l.beta,
                alpha: l.alpha,
                task_error: l.task_error,
                deviation: l.deviation,
                port_power: l.port_power,
                conditioning: l.conditioning,
            })
            .collect();
        Self {
            t,
            segment,
            levels,
            kinetic: d.kinetic,
            potential: d.potential,
            tanks: d.tanks,
            storage: d.storage,
            global_tank: d.global.map(|g| g.energy),
            q: q.to_vec(),
            ..Self::default()
        }
    }
}

/// Integration options.
#[derive(Clone, Debug, PartialEq)]
pub struct SimOptions {
    /// Integration mode.
    pub mode: Mode,
    /// Control period `h` \[s\] (the RK4 step in continuous mode).
    pub period: f64,
    /// Plant sub-steps per period (sampled mode).
    pub substeps: usize,
    /// Simulated time \[s\].
    pub duration: f64,
    /// Gravity compensation.
    pub gravity: Gravity,
    /// External joint-torque pulses.
    pub pulses: Vec<Pulse>,
}

/// What an observer sees at each control instant `t_k`: the state, the torque
/// the plant actually receives (in the plant-with-gravity convention: `τ_applied`
/// such that `M q̈ + C q̇ + g = τ_applied + τ_ext`), and the resulting `q̈`.
#[derive(Clone, Debug, PartialEq)]
pub struct Observation<const N: usize> {
    /// Time \[s\].
    pub t: f64,
    /// Configuration.
    pub q: SVector<f64, N>,
    /// Velocity.
    pub qd: SVector<f64, N>,
    /// Applied torque (plant with gravity).
    pub tau: SVector<f64, N>,
    /// External torque.
    pub tau_ext: SVector<f64, N>,
    /// Actual acceleration.
    pub qdd: SVector<f64, N>,
}

/// The external joint torque at time `t`.
pub fn external<const N: usize>(pulses: &[Pulse], t: f64) -> SVector<f64, N> {
    let mut v = SVector::zeros();
    for p in pulses {
        if t >= p.start && t < p.start + p.length && p.joint < N {
            v[p.joint] += p.torque;
        }
    }
    v
}

/// A copy of a description with gravity switched off.
pub fn without_gravity<const N: usize, const F: usize>(desc: &TreeDesc<N, F>) -> TreeDesc<N, F> {
    let mut d = *desc;
    d.gravity = [0.0; 3];
    d
}

/// Plant model: with and without gravity.
pub struct Plant<const N: usize, const F: usize> {
    /// With gravity (the controller's model).
    pub model: Tree<N, F>,
    /// Without gravity (for exact compensation inside the plant).
    pub free: Tree<N, F>,
}

impl<const N: usize, const F: usize> Plant<N, F> {
    /// Builds both models from a description.
    pub fn new(desc: &TreeDesc<N, F>) -> Result<Self> {
        Ok(Self {
            model: KinematicTree::new(desc).map_err(|e| anyhow!("model: {e}"))?,
            free: KinematicTree::new(&without_gravity(desc)).map_err(|e| anyhow!("model: {e}"))?,
        })
    }
}

fn rk4_plant<const N: usize>(
    q: &mut SVector<f64, N>,
    qd: &mut SVector<f64, N>,
    h: f64,
    mut acc: impl FnMut(f64, &SVector<f64, N>, &SVector<f64, N>) -> Result<SVector<f64, N>>,
) -> Result<()> {
    let a1 = acc(0.0, q, qd)?;
    let (q2, v2) = (*q + *qd * (h / 2.0), *qd + a1 * (h / 2.0));
    let a2 = acc(h / 2.0, &q2, &v2)?;
    let (q3, v3) = (*q + v2 * (h / 2.0), *qd + a2 * (h / 2.0));
    let a3 = acc(h / 2.0, &q3, &v3)?;
    let (q4, v4) = (*q + v3 * h, *qd + a3 * h);
    let a4 = acc(h, &q4, &v4)?;
    *q += (*qd + v2 * 2.0 + v3 * 2.0 + v4) * (h / 6.0);
    *qd += (a1 + a2 * 2.0 + a3 * 2.0 + a4) * (h / 6.0);
    Ok(())
}

/// Free motion (τ = 0, no gravity) with RK4 at step `h` for `steps` steps from
/// `(q0, qd0)`: returns the largest relative deviation of the kinetic energy
/// `½ q̇ᵀ M q̇` from its initial value (the integrator's energy error).
pub fn free_motion_energy_error<const N: usize, const F: usize>(
    free: &Tree<N, F>,
    q0: SVector<f64, N>,
    qd0: SVector<f64, N>,
    h: f64,
    steps: usize,
) -> Result<f64> {
    let energy = |q: &SVector<f64, N>, qd: &SVector<f64, N>| -> Result<f64> {
        let mut d = Dynamics::default();
        free.dynamics(q, qd, &mut d).map_err(|e| anyhow!("{e}"))?;
        Ok(0.5 * qd.dot(&(d.mass * qd)))
    };
    let (mut q, mut qd) = (q0, qd0);
    let e0 = energy(&q, &qd)?;
    let zero = SVector::zeros();
    let mut worst: f64 = 0.0;
    for _ in 0..steps {
        rk4_plant(&mut q, &mut qd, h, |_, q, qd| {
            free.forward_dynamics(q, qd, &zero, &zero)
                .map_err(|e| anyhow!("{e}"))
        })?;
        worst = worst.max((energy(&q, &qd)? - e0).abs() / e0);
    }
    Ok(worst)
}

/// The controller type on a simulator model.
pub type Ctl<L, const N: usize, const F: usize> = Controller<f64, Tree<N, F>, L, N>;

/// An observer of the control instants.
pub type Observer<'a, L, const N: usize, const F: usize> =
    dyn FnMut(&Observation<N>, &Ctl<L, N, F>) + 'a;

/// Hooks called during a run.
// The `sink` field's type is spelled out as agreed between branches.
#[allow(clippy::type_complexity)]
pub struct Hooks<'a, L, const N: usize, const F: usize> {
    /// Called at every control instant before the law: change references
    /// here; return `true` when a reference changed (starts a new segment).
    pub events: &'a mut dyn FnMut(f64, &mut Ctl<L, N, F>) -> Result<bool>,
    /// Called at every control instant after the law.
    pub observer: Option<&'a mut Observer<'a, L, N, F>>,
    /// Called with the number of completed steps.
    pub progress: Option<&'a dyn Fn(u64)>,
    /// Receives every sample as it is produced; when `Some`, `simulate`
    /// returns an empty Vec (memory bounded for any duration).
    pub sink: Option<&'a mut dyn FnMut(&Sample) -> Result<()>>,
}

/// Runs the closed loop from rest at `q0`; one [`Sample`] per control instant.
pub fn simulate<L, const N: usize, const F: usize>(
    plant: &Plant<N, F>,
    ctl: &mut Ctl<L, N, F>,
    q0: SVector<f64, N>,
    opts: &SimOptions,
    hooks: Hooks<'_, L, N, F>,
) -> Result<Vec<Sample>>
where
    L: ControlLevels<f64, Tree<N, F>, N>,
{
    let Hooks {
        events,
        mut observer,
        progress,
        mut sink,
    } = hooks;
    let h = opts.period;
    let steps = (opts.duration / h).round() as usize;
    let model = &plant.model;
    ctl.reset(model, &q0).map_err(|e| anyhow!("reset: {e}"))?;
    let mut q = q0;
    let mut qd = SVector::<f64, N>::zeros();
    let mut out = Vec::new();
    let mut emit = |x: Sample| -> Result<()> {
        match sink.as_mut() {
            Some(f) => f(&x),
            None => {
                out.push(x);
                Ok(())
            }
        }
    };
    let mut segment = 0;
    let ns = ctl.state_len();
    let mut s = vec![0.0; ns];
    let err = |t: f64| move |e: phic::Error| anyhow!("controller failed at t = {t:.4} s: {e}");
    for k in 0..=steps {
        let t = k as f64 * h;
        if events(t, ctl)? {
            segment += 1;
        }
        match opts.mode {
            Mode::Continuous => {
                ctl.state(&mut s).map_err(err(t))?;
                // Derivative of the full state at (t, q, qd, s).
                let deriv =
                    |ctl: &mut Ctl<L, N, F>,
                     tt: f64,
                     q: &SVector<f64, N>,
                     qd: &SVector<f64, N>,
                     s: &[f64]|
                     -> Result<(SVector<f64, N>, Vec<f64>, SVector<f64, N>)> {
                        ctl.set_state(s).map_err(err(tt))?;
                        let o = ctl.evaluate(model, q, qd).map_err(err(tt))?;
                        let tau = o.torque;
                        // Continuous time: g(q) of this very stage, so "sampled"
                        // and "exact" compensation coincide.
                        let tau_plant = tau - o.gravity;
                        let ext = external::<N>(&opts.pulses, tt);
                        let qdd = plant
                            .free
                            .forward_dynamics(q, qd, &tau_plant, &ext)
                            .map_err(err(tt))?;
                        let mut ds = vec![0.0; s.len()];
                        ctl.rates(&mut ds).map_err(err(tt))?;
                        Ok((qdd, ds, tau))
                    };
                let (a1, s1, tau) = deriv(ctl, t, &q, &qd, &s)?;
                let d = ctl.output().diagnostics;
                let mut x = Sample::from_diag(t, segment, &d, q.as_slice());
                (x.qd, x.tau) = (qd.as_slice().to_vec(), tau.as_slice().to_vec());
                emit(x)?;
                if let Some(obs) = observer.as_mut() {
                    obs(
                        &Observation {
                            t,
                            q,
                            qd,
                            tau,
                            tau_ext: external::<N>(&opts.pulses, t),
                            qdd: a1,
                        },
                        ctl,
                    );
                }
                if k == steps {
                    break;
                }
                let add = |d: &[f64], f: f64| -> Vec<f64> {
                    s.iter().zip(d).map(|(a, b)| a + f * b).collect()
                };
                let (q2, v2, st2) = (q + qd * (h / 2.0), qd + a1 * (h / 2.0), add(&s1, h / 2.0));
                let (a2, s2, _) = deriv(ctl, t + h / 2.0, &q2, &v2, &st2)?;
                let (q3, v3, st3) = (q + v2 * (h / 2.0), qd + a2 * (h / 2.0), add(&s2, h / 2.0));
                let (a3, s3, _) = deriv(ctl, t + h / 2.0, &q3, &v3, &st3)?;
                let (q4, v4, st4) = (q + v3 * h, qd + a3 * h, add(&s3, h));
                let (a4, s4, _) = deriv(ctl, t + h, &q4, &v4, &st4)?;
                q += (qd + v2 * 2.0 + v3 * 2.0 + v4) * (h / 6.0);
                qd += (a1 + a2 * 2.0 + a3 * 2.0 + a4) * (h / 6.0);
                for i in 0..ns {
                    s[i] += (s1[i] + 2.0 * s2[i] + 2.0 * s3[i] + s4[i]) * (h / 6.0);
                }
                ctl.project_state(&mut s).map_err(err(t))?;
                ctl.set_state(&s).map_err(err(t))?;
            }
            Mode::Sampled => {
                let o = *ctl.step(model, &q, &qd).map_err(err(t))?;
                let mut x = Sample::from_diag(t, segment, &o.diagnostics, q.as_slice());
                (x.qd, x.tau) = (qd.as_slice().to_vec(), o.torque.as_slice().to_vec());
                emit(x)?;
                // Torque held over the period, in the plant's convention.
                let (held, exact) = match opts.gravity {
                    Gravity::Exact => (o.torque - o.gravity, true),
                    Gravity::Sampled => (o.torque, false),
                };
                let ext0 = external::<N>(&opts.pulses, t);
                if let Some(obs) = observer.as_mut() {
                    let qdd = if exact {
                        plant.free.forward_dynamics(&q, &qd, &held, &ext0)
                    } else {
                        model.forward_dynamics(&q, &qd, &held, &ext0)
                    }
                    .map_err(err(t))?;
                    let tau = if exact { held + o.gravity } else { held };
                    obs(
                        &Observation {
                            t,
                            q,
                            qd,
                            tau,
                            tau_ext: ext0,
                            qdd,
                        },
                        ctl,
                    );
                }
                if k == steps {
                    break;
                }
                let hs = h / opts.substeps as f64;
                for j in 0..opts.substeps {
                    let t0 = t + j as f64 * hs;
                    rk4_plant(&mut q, &mut qd, hs, |dt, q, qd| {
                        let ext = external::<N>(&opts.pulses, t0 + dt);
                        if exact {
                            plant.free.forward_dynamics(q, qd, &held, &ext)
                        } else {
                            model.forward_dynamics(q, qd, &held, &ext)
                        }
                        .map_err(err(t0 + dt))
                    })?;
                }
            }
        }
        if let Some(p) = progress {
            p(k as u64 + 1);
        }
    }
    Ok(out)
}
