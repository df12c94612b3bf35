//! CSV time series and the JSON summary (docs/experiments.md §3).

use std::path::Path;

use anyhow::{Context, Result};
use serde_json::{json, Value};

use phic::paper::Kind;

use crate::run::Run;
use crate::scenario::{Gravity, Mode, Scenario, Tank};
use crate::sim::Sample;

/// Running largest rise `max_t (x(t) − min_{s ≤ t} x(s))` of a series, the
/// running minimum restarted at every new segment (see [`max_rise`]).
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct Rise {
    segment: usize,
    min: f64,
    rise: f64,
}

impl Default for Rise {
    fn default() -> Self {
        Self {
            segment: usize::MAX,
            min: f64::INFINITY,
            rise: 0.0,
        }
    }
}

impl Rise {
    /// Feeds the value `v` of segment `segment`.
    pub fn push(&mut self, segment: usize, v: f64) {
        if segment != self.segment {
            self.segment = segment;
            self.min = v;
        }
        self.min = self.min.min(v);
        self.rise = self.rise.max(v - self.min);
    }

    /// The largest rise so far.
    pub fn value(&self) -> f64 {
        self.rise
    }
}

/// Largest rise `max_t (x(t) − min_{s ≤ t} x(s))` of a series, with the
/// running minimum restarted at every new segment (a reference step changes
/// the potentials by the user's command: that energy is injected, not generated).
pub fn max_rise(values: impl IntoIterator<Item = (usize, f64)>) -> f64 {
    let mut r = Rise::default();
    for (s, v) in values {
        r.push(s, v);
    }
    r.value()
}

/// Per-run figures of the summary. In sampled mode every storage is taken
/// net of the external work the booking was told (`Controller::step_with_external`:
/// the scenario's pulses; [`crate::sim::Sample::external_work`]): energy put
/// in from outside is not energy generated.
#[derive(Clone, Debug, PartialEq)]
pub struct Figures {
    /// Largest rise of the total storage \[J\].
    pub energy_generated: f64,
    /// Largest rise of each `S_i` \[J\].
    pub level_energy_generated: Vec<f64>,
    /// Largest rise of each `S_i − D_i`, the storage net of what the level
    /// owes \[J\] (local tanks; equal to the above where nothing is owed;
    /// docs/singularities.md §3, docs/tanks.md §9 "A debt").
    pub level_net_rise: Vec<f64>,
    /// Per level, the largest debt `D_i` of the run \[J\].
    pub max_debt: Vec<f64>,
    /// Largest rise of the total storage net of every debt,
    /// `S − Σ_i D_i − D_g` \[J\] (equal to [`Self::energy_generated`] where
    /// nothing is owed).
    pub net_rise: f64,
    /// The global tank's largest debt `D_g` of the run \[J\] (sampled mode;
    /// 0 without).
    pub max_global_debt: f64,
    /// `max_t (T_i + V_i)` \[J\].
    pub max_level_energy: Vec<f64>,
    /// Final `‖x_i − x_i^d‖`.
    pub final_task_error: Vec<f64>,
    /// `max_t ‖x̂_i − x_i‖`.
    pub max_deviation: Vec<f64>,
    /// Minimum of each local tank (none where none).
    pub min_tank_energy: Vec<Option<f64>>,
    /// Minimum of the global tank.
    pub min_global_tank_energy: Option<f64>,
    /// First time after which the task error stays within 5 % of its
    /// largest value in the last segment (none if the end is above that).
    pub convergence_time: Vec<Option<f64>>,
    /// Per level, the kinetic energy fade switches handed to it that its
    /// local tank could not pay, at the end \[J\] (docs/singularities.md).
    pub unpaid: Vec<f64>,
    /// Per level, the potential its spring gave up to pay what its local tank
    /// could not, at the end \[J\] (docs/tanks.md §9, "An empty tank").
    pub spring_payment: Vec<f64>,
    /// Per level, the smallest share `σ_i` of its spring the level held
    /// (level 1 under the tank policies in sampled mode; 1 elsewhere;
    /// docs/tanks.md §9, "Level 1").
    pub min_spring_scale: Vec<f64>,
    /// Per level, the number of samples in which it was faded out.
    pub faded_samples: Vec<u64>,
    /// Per level, the debits of the sampled loop's measured booking that its
    /// local tank could not pay, summed over the run \[J\]: energy the level
    /// generated (docs/tanks.md §9; 0 in continuous mode and under the
    /// classical law; level 1, which has no tank, reports what its storage
    /// gained under the tank policies).
    pub unpaid_booked: Vec<f64>,
    /// The same for the global tank \[J\].
    pub unpaid_booked_global: f64,
    /// Per joint, the range `[min, max]` of `q` over the run (rad or m).
    pub joint_range: Vec<[f64; 2]>,
    /// Samples in which the torque limits clamped the base `g + τ_μ + …`
    /// alone (sampled mode; [`Sample::clamped_joints`] > 0), and the first
    /// such time \[s\].
    pub clamped: (u64, Option<f64>),
    /// Samples in which `step` held less than the whole `τ_μ`
    /// ([`Sample::decoupling_scale`] < 1), and the smallest share held.
    pub decoupling_limited: (u64, f64),
    /// Sampled mode with a momentum observer: the external work the
    /// robot's energy balance showed over the run, and what the observer's
    /// estimate claimed beyond it and the booking was not told \[J\]
    /// ([`Sample::external_balance`], [`Sample::external_unconfirmed`] of
    /// the last sample; 0 without an observer).
    pub external_balance: (f64, f64),
}

/// Online convergence time of one level (see [`Figures::convergence_time`]):
/// the threshold only rises at a new peak, and the peak sample itself is
/// above it, so the last sample above the final threshold is always seen
/// after the last peak: O(1) memory, exact.
#[derive(Copy, Clone, Debug, PartialEq)]
struct Convergence {
    segment: usize,
    first_t: f64,
    peak: f64,
    above: bool,
    since: Option<f64>,
}

impl Convergence {
    fn push(&mut self, segment: usize, t: f64, e: f64) {
        if segment != self.segment {
            *self = Self {
                segment,
                first_t: t,
                peak: 0.0,
                above: false,
                since: None,
            };
        }
        self.peak = self.peak.max(e);
        if e > 0.05 * self.peak {
            self.above = true;
        } else if self.above {
            self.above = false;
            self.since = Some(t);
        }
    }

    fn value(&self) -> Option<f64> {
        if self.peak == 0.0 {
            Some(self.first_t)
        } else if self.above {
            None
        } else {
            self.since
        }
    }
}

/// The summary figures computed online, one sample at a time (memory
/// independent of the run's length): feed every sample, then [`Self::figures`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Accumulator {
    samples: u64,
    total: Rise,
    level_rise: Vec<Rise>,
    net_rise: Vec<Rise>,
    max_debt: Vec<f64>,
    net_total: Rise,
    max_global_debt: f64,
    max_level_energy: Vec<f64>,
    final_task_error: Vec<f64>,
    max_deviation: Vec<f64>,
    min_tank: Vec<Option<f64>>,
    min_global: Option<f64>,
    convergence: Vec<Convergence>,
    unpaid: Vec<f64>,
    spring_payment: Vec<f64>,
    min_spring_scale: Vec<f64>,
    faded: Vec<u64>,
    unpaid_booked: Vec<f64>,
    unpaid_booked_global: f64,
    joint_range: Vec<[f64; 2]>,
    clamped: (u64, Option<f64>),
    decoupling_limited: (u64, f64),
    external_balance: (f64, f64),
}

fn min_opt(a: Option<f64>, b: Option<f64>) -> Option<f64> {
    match (a, b) {
        (Some(a), Some(b)) => Some(a.min(b)),
        (a, None) => a,
        (None, b) => b,
    }
}

impl Accumulator {
    /// Feeds one sample (all samples must have the same number of levels).
    pub fn push(&mut self, x: &Sample) {
        let r = x.levels.len();
        if self.samples == 0 {
            self.level_rise = vec![Rise::default(); r];
            self.net_rise = vec![Rise::default(); r];
            self.max_debt = vec![0.0; r];
            self.max_level_energy = vec![0.0; r];
            self.final_task_error = vec![f64::NAN; r];
            self.max_deviation = vec![0.0; r];
            self.min_tank = vec![None; r];
            self.unpaid = vec![0.0; r];
            self.spring_payment = vec![0.0; r];
            self.min_spring_scale = vec![1.0; r];
            self.faded = vec![0; r];
            self.unpaid_booked = vec![0.0; r];
            self.joint_range = vec![[f64::INFINITY, f64::NEG_INFINITY]; x.q.len()];
            self.convergence = vec![
                Convergence {
                    segment: usize::MAX,
                    first_t: x.t,
                    peak: 0.0,
                    above: false,
                    since: None,
                };
                r
            ];
        }
        self.samples += 1;
        // Net of the external work the sampled booking was told (0 in
        // continuous mode): energy put in from outside is not generated.
        let ext = x.external_work();
        self.total.push(x.segment, x.storage - ext);
        self.net_total.push(x.segment, x.net_storage() - ext);
        self.max_global_debt = self.max_global_debt.max(x.global_debt);
        self.min_global = min_opt(self.min_global, x.global_tank);
        self.unpaid_booked_global = x.global_unpaid_total;
        self.external_balance = (x.external_balance, x.external_unconfirmed);
        if x.clamped_joints > 0 {
            self.clamped = (self.clamped.0 + 1, self.clamped.1.or(Some(x.t)));
        }
        if x.decoupling_scale < 1.0 {
            let (n, least) = self.decoupling_limited;
            let least = if n == 0 { 1.0 } else { least };
            self.decoupling_limited = (n + 1, least.min(x.decoupling_scale));
        }
        for (range, q) in self.joint_range.iter_mut().zip(&x.q) {
            *range = [range[0].min(*q), range[1].max(*q)];
        }
        for (i, l) in x.levels.iter().enumerate().take(self.level_rise.len()) {
            self.level_rise[i].push(x.segment, l.storage - l.external_work);
            self.net_rise[i].push(x.segment, l.storage - l.debt - l.external_work);
            self.max_debt[i] = self.max_debt[i].max(l.debt);
            self.max_level_energy[i] = self.max_level_energy[i].max(l.kinetic + l.potential);
            self.final_task_error[i] = l.task_error;
            self.max_deviation[i] = self.max_deviation[i].max(l.deviation);
            self.min_tank[i] = min_opt(self.min_tank[i], l.tank);
            self.convergence[i].push(x.segment, x.t, l.task_error);
            self.unpaid[i] = l.unpaid_transfer;
            self.spring_payment[i] = l.spring_payment;
            self.min_spring_scale[i] = self.min_spring_scale[i].min(l.spring_scale);
            self.faded[i] += u64::from(!l.active);
            self.unpaid_booked[i] = l.unpaid_total;
        }
    }

    /// Number of samples fed.
    pub fn samples(&self) -> u64 {
        self.samples
    }

    /// The figures of the samples fed so far.
    pub fn figures(&self) -> Figures {
        Figures {
            energy_generated: self.total.value(),
            level_energy_generated: self.level_rise.iter().map(Rise::value).collect(),
            level_net_rise: self.net_rise.iter().map(Rise::value).collect(),
            max_debt: self.max_debt.clone(),
            net_rise: self.net_total.value(),
            max_global_debt: self.max_global_debt,
            max_level_energy: self.max_level_energy.clone(),
            final_task_error: self.final_task_error.clone(),
            max_deviation: self.max_deviation.clone(),
            min_tank_energy: self.min_tank.clone(),
            min_global_tank_energy: self.min_global,
            convergence_time: self.convergence.iter().map(Convergence::value).collect(),
            unpaid: self.unpaid.clone(),
            spring_payment: self.spring_payment.clone(),
            min_spring_scale: self.min_spring_scale.clone(),
            faded_samples: self.faded.clone(),
            unpaid_booked: self.unpaid_booked.clone(),
            unpaid_booked_global: self.unpaid_booked_global,
            joint_range: self.joint_range.clone(),
            clamped: self.clamped,
            decoupling_limited: match self.decoupling_limited {
                (0, _) => (0, 1.0),
                limited => limited,
            },
            external_balance: self.external_balance,
        }
    }
}

/// Computes the figures of a run (the [`Accumulator`] fed with its samples).
pub fn figures(run: &Run) -> Figures {
    let mut acc = Accumulator::default();
    for x in &run.samples {
        acc.push(x);
    }
    acc.figures()
}

impl Figures {
    /// As JSON.
    pub fn to_json(&self) -> Value {
        json!({
            "energy_generated": self.energy_generated,
            "level_energy_generated": self.level_energy_generated,
            "level_energy_generated_net_of_debt": self.level_net_rise,
            "max_debt": self.max_debt,
            "energy_generated_net_of_debt": self.net_rise,
            "max_global_debt": self.max_global_debt,
            "max_level_energy": self.max_level_energy,
            "final_task_error": self.final_task_error,
            "max_deviation": self.max_deviation,
            "min_tank_energy": self.min_tank_energy,
            "min_global_tank_energy": self.min_global_tank_energy,
            "convergence_time": self.convergence_time,
            "unpaid_transfer": self.unpaid,
            "spring_payment": self.spring_payment,
            "min_spring_scale": self.min_spring_scale,
            "faded_samples": self.faded_samples,
            "unpaid_booked": self.unpaid_booked,
            "unpaid_booked_global": self.unpaid_booked_global,
            "joint_range": self.joint_range,
            "clamped_samples": self.clamped.0,
            "first_clamp_t": self.clamped.1,
            "decoupling_limited_samples": self.decoupling_limited.0,
            "min_decoupling_scale": self.decoupling_limited.1,
            "external_balance_J": self.external_balance.0,
            "external_unconfirmed_J": self.external_balance.1,
        })
    }
}

/// Units of a scenario's CSV columns.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Units {
    /// Unit of each level's task error and deviation (`-`: dimensionless).
    pub task: Vec<&'static str>,
    /// Per joint: `true` for a prismatic joint (m, m/s, N), else revolute
    /// (rad, rad/s, Nm).
    pub prismatic: Vec<bool>,
}

/// The CSV units of a scenario.
pub fn units(sc: &Scenario) -> Units {
    match sc.scenario.as_str() {
        // TCP x, y; Σq; q_2; q_1; manipulability deficit.
        "planar" => Units {
            task: vec!["m", "rad", "rad", "m", "-"],
            prismatic: (0..sc.q0.len()).map(|j| j == 0).collect(),
        },
        // Hand poses: sqrt(‖Δp‖² + θ²), metres and radians mixed; torso; joints.
        "justin" => Units {
            task: vec!["m+rad", "rad", "rad"],
            prismatic: vec![false; sc.q0.len()],
        },
        // Hand position; elbow joint; joints.
        "panda" => Units {
            task: vec!["m", "rad", "rad"],
            prismatic: vec![false; sc.q0.len()],
        },
        "robot" => match &sc.robot {
            Some(r) => crate::robot::units(r, sc.q0.len()),
            None => Units {
                task: vec![],
                prismatic: vec![false; sc.q0.len()],
            },
        },
        _ => Units {
            task: vec![],
            prismatic: vec![false; sc.q0.len()],
        },
    }
}

/// The CSV header for `levels` levels and `joints` joints.
/// With `barrier`, the joint-limit barrier's `V_b`, power and reserve `E_b` follow `S`.
pub fn csv_header(units: &Units, levels: usize, joints: usize, barrier: bool) -> Vec<String> {
    let mut header = vec!["t[s]".to_string()];
    for i in 1..=levels {
        let u = units.task.get(i - 1).copied().unwrap_or("-");
        for name in [
            "T_{i}[J]",
            "V_{i}[J]",
            "E_{i}[J]",
            "S_{i}[J]",
            "beta_{i}[-]",
            "alpha_{i}[-]",
            "task_error_{i}[{u}]",
            "deviation_{i}[{u}]",
            "port_power_{i}[W]",
            "conditioning_{i}[-]",
            "active_{i}[-]",
            "unpaid_transfer_{i}[J]",
            "spring_payment_{i}[J]",
            "spring_scale_{i}[-]",
            "delivered_{i}[J]",
            "kinetic_leak_{i}[J]",
            "external_work_{i}[J]",
            "unpaid_{i}[J]",
            "debt_{i}[J]",
        ] {
            header.push(name.replace("{i}", &i.to_string()).replace("{u}", u));
        }
    }
    for name in [
        "T[J]",
        "V[J]",
        "E[J]",
        "E_global[J]",
        "S[J]",
        "unpaid_global[J]",
        "debt_global[J]",
        "decoupling_hold[J]",
        "decoupling_scale",
        "external_balance[J]",
        "external_unconfirmed[J]",
    ] {
        header.push(name.into());
    }
    if barrier {
        header.push("V_barrier[J]".into());
        header.push("P_barrier[W]".into());
        header.push("E_barrier[J]".into());
    }
    for (prefix, lin, rot) in [
        ("q", "m", "rad"),
        ("qd", "m/s", "rad/s"),
        ("tau", "N", "Nm"),
    ] {
        for j in 0..joints {
            let p = units.prismatic.get(j).copied().unwrap_or(false);
            header.push(format!("{prefix}_{}[{}]", j + 1, if p { lin } else { rot }));
        }
    }
    header
}

/// A CSV time series written while the run goes: one row every `every`
/// samples, and the last sample (memory independent of the run's length).
pub struct CsvStream {
    writer: csv::Writer<std::io::BufWriter<std::fs::File>>,
    path: std::path::PathBuf,
    units: Units,
    every: usize,
    count: usize,
    header: bool,
    /// The latest sample not written yet (written by `finish`).
    pending: Option<Sample>,
}

impl CsvStream {
    /// Creates (truncates) the file at `path`.
    pub fn create(path: &Path, every: usize, units: Units) -> Result<Self> {
        let file = std::fs::File::create(path)
            .with_context(|| format!("cannot write `{}`", path.display()))?;
        Ok(Self {
            writer: csv::Writer::from_writer(std::io::BufWriter::new(file)),
            path: path.to_path_buf(),
            units,
            every: every.max(1),
            count: 0,
            header: false,
            pending: None,
        })
    }

    fn write(&mut self, x: &Sample) -> Result<()> {
        let f = |v: f64| format!("{v:.9e}");
        let mut row = vec![format!("{:.6}", x.t)];
        for l in &x.levels {
            row.push(f(l.kinetic));
            row.push(f(l.potential));
            row.push(l.tank.map(f).unwrap_or_default());
            row.push(f(l.storage));
            row.push(f(l.beta));
            row.push(f(l.alpha));
            row.push(f(l.task_error));
            row.push(f(l.deviation));
            row.push(f(l.port_power));
            // Relative conditioning c_i (empty on the last level).
            row.push(l.conditioning.map(f).unwrap_or_default());
            // 1 while the level is active, 0 while it is faded out.
            row.push(u8::from(l.active).to_string());
            row.push(f(l.unpaid_transfer));
            row.push(f(l.spring_payment));
            row.push(f(l.spring_scale));
            // Sampled-mode booking of the last period (0 in continuous mode).
            row.push(f(l.delivered));
            row.push(f(l.kinetic_leak));
            // Summed since the start (the booking's external port).
            row.push(f(l.external_work));
            row.push(f(l.unpaid));
            row.push(f(l.debt));
        }
        row.push(f(x.kinetic));
        row.push(f(x.potential));
        row.push(f(x.tanks));
        row.push(x.global_tank.map(f).unwrap_or_default());
        row.push(f(x.storage));
        row.push(f(x.global_unpaid));
        row.push(f(x.global_debt));
        row.push(f(x.decoupling_hold));
        row.push(f(x.decoupling_scale));
        // An observer's energy balance and the work it took back, summed
        // since the start (0 without an observer).
        row.push(f(x.external_balance));
        row.push(f(x.external_unconfirmed));
        if let Some((v, p)) = x.barrier {
            row.push(f(v));
            row.push(f(p));
            row.push(f(x.barrier_reserve));
        }
        for v in x.q.iter().chain(&x.qd).chain(&x.tau) {
            row.push(f(*v));
        }
        self.writer
            .write_record(&row)
            .with_context(|| format!("cannot write `{}`", self.path.display()))
    }

    /// Feeds one sample.
    pub fn push(&mut self, x: &Sample) -> Result<()> {
        if !self.header {
            let header = csv_header(&self.units, x.levels.len(), x.q.len(), x.barrier.is_some());
            self.writer
                .write_record(&header)
                .with_context(|| format!("cannot write `{}`", self.path.display()))?;
            self.header = true;
        }
        if self.count % self.every == 0 {
            self.write(x)?;
            self.pending = None;
        } else {
            match self.pending.as_mut() {
                Some(p) => p.clone_from(x),
                None => self.pending = Some(x.clone()),
            }
        }
        self.count += 1;
        Ok(())
    }

    /// Writes the last sample if it was not written, and flushes.
    pub fn finish(mut self) -> Result<()> {
        if let Some(p) = self.pending.take() {
            self.write(&p)?;
        }
        self.writer
            .flush()
            .with_context(|| format!("cannot write `{}`", self.path.display()))
    }
}

/// Writes `<controller>.csv` of a recorded run: one row every `every`
/// samples (and the last).
pub fn write_csv(path: &Path, run: &Run, every: usize, units: Units) -> Result<()> {
    let mut w = CsvStream::create(path, every, units)?;
    for x in &run.samples {
        w.push(x)?;
    }
    w.finish()
}

fn mode_name(m: Mode) -> &'static str {
    match m {
        Mode::Continuous => "continuous",
        Mode::Sampled => "sampled",
    }
}

/// A description of the gravity compensation of a scenario.
pub fn gravity_text(sc: &Scenario) -> &'static str {
    match (sc.mode, sc.gravity) {
        (Mode::Continuous, _) => "exact, inside the plant (τ − g(q) applied to the plant without gravity, g of every integrator stage)",
        (Mode::Sampled, Gravity::Exact) => "exact, inside the plant (held τ_k − g(q_k); the exact g(q) cancels inside every plant sub-step)",
        (Mode::Sampled, Gravity::Sampled) => "sampled (held τ_k contains g(q_k); the plant has gravity)",
    }
}

/// Tanks as JSON.
pub fn tanks_json(local: &[Tank], global: &Tank) -> Value {
    json!({
        "init": local.iter().map(|t| t.init).collect::<Vec<_>>(),
        "levels": local.iter().enumerate().map(|(k, t)| json!({
            "level": k + 2, "init": t.init, "min": t.min, "max": t.max
        })).collect::<Vec<_>>(),
        "global": {"init": global.init, "min": global.min, "max": global.max},
    })
}

/// The summary document.
/// The summary document of `runs`: (controller, figures, how it ended early if it did) in order.
pub fn summary(
    sc: &Scenario,
    runs: &[(Kind, &Figures, Option<&crate::run::EndedEarly>)],
    step_times: &[f64],
    derived: Option<Value>,
    tanks_used: Value,
) -> Value {
    let mut controllers = serde_json::Map::new();
    for (kind, f, ended) in runs {
        let mut c = f.to_json();
        c["ended_early"] = match ended {
            Some(e) => json!({"t": e.t, "reason": e.reason}),
            None => Value::Null,
        };
        controllers.insert(kind.name().into(), c);
    }
    json!({
        "scenario": sc.scenario,
        "mode": mode_name(sc.mode),
        "duration": sc.duration,
        "control_period": sc.period(),
        "plant_substeps": if sc.mode == Mode::Sampled { sc.substeps } else { 1 },
        "integrator": match sc.mode {
            Mode::Continuous => "DOPRI5 (error control, events at the law's switches)",
            Mode::Sampled => "RK4 plant sub-steps",
        },
        "rtol": if sc.mode == Mode::Continuous { Some(sc.rtol) } else { None },
        "atol": if sc.mode == Mode::Continuous { Some(sc.atol) } else { None },
        "gravity": gravity_text(sc),
        "external_torque": (sc.mode == Mode::Sampled).then(|| sc.external_torque().describe()),
        "q0": sc.q0,
        "step_times": step_times,
        "energy_generated_definition": "max over t of S(t) - min_{s<=t} S(s), the running minimum restarted at reference steps",
        "tanks_used": tanks_used,
        "derived_tank_init": derived,
        "controllers": controllers,
    })
}

#[cfg(test)]
#[allow(clippy::expect_used)]
mod tests {
    use super::*;
    use crate::run;
    use crate::sim::LevelSample;

    #[test]
    fn max_rise_restarts_at_segments() {
        // 3 → 1 → 2: rise 1; then a reference step jumps to 5 (new segment)
        // and falls: the jump is not counted.
        let s = [(0, 3.0), (0, 1.0), (0, 2.0), (1, 5.0), (1, 4.0), (1, 4.5)];
        assert!((max_rise(s) - 1.0).abs() < 1e-12);
        assert_eq!(max_rise([(0, 2.0), (0, 1.0), (0, 0.5)]), 0.0);
    }

    /// The figures computed over the whole recorded run at once (the
    /// implementation before the online accumulator): the reference.
    fn batch(run: &Run) -> Figures {
        let s = &run.samples;
        let r = s.first().map_or(0, |x| x.levels.len());
        let level = |i: usize, f: fn(&Sample, usize) -> f64| s.iter().map(move |x| f(x, i));
        let mut fig = Figures {
            energy_generated: max_rise(s.iter().map(|x| (x.segment, x.storage))),
            level_energy_generated: vec![],
            level_net_rise: vec![],
            max_debt: vec![],
            net_rise: max_rise(s.iter().map(|x| {
                let owed: f64 = x.levels.iter().map(|l| l.debt).sum();
                (x.segment, x.storage - owed - x.global_debt)
            })),
            max_global_debt: s.iter().map(|x| x.global_debt).fold(0.0, f64::max),
            max_level_energy: vec![],
            final_task_error: vec![],
            max_deviation: vec![],
            min_tank_energy: vec![],
            min_global_tank_energy: s.iter().filter_map(|x| x.global_tank).reduce(f64::min),
            convergence_time: vec![],
            unpaid: vec![],
            spring_payment: vec![],
            min_spring_scale: vec![],
            faded_samples: vec![],
            unpaid_booked: vec![],
            unpaid_booked_global: s.iter().map(|x| x.global_unpaid).sum(),
            joint_range: (0..s.first().map_or(0, |x| x.q.len()))
                .map(|j| {
                    let q = || s.iter().map(move |x| x.q[j]);
                    [
                        q().fold(f64::INFINITY, f64::min),
                        q().fold(f64::NEG_INFINITY, f64::max),
                    ]
                })
                .collect(),
            clamped: (
                s.iter().filter(|x| x.clamped_joints > 0).count() as u64,
                s.iter().find(|x| x.clamped_joints > 0).map(|x| x.t),
            ),
            decoupling_limited: (
                s.iter().filter(|x| x.decoupling_scale < 1.0).count() as u64,
                s.iter().map(|x| x.decoupling_scale).fold(1.0, f64::min),
            ),
            external_balance: s
                .last()
                .map_or((0.0, 0.0), |x| (x.external_balance, x.external_unconfirmed)),
        };
        let last_seg = s.last().map_or(0, |x| x.segment);
        for i in 0..r {
            fig.level_energy_generated
                .push(max_rise(s.iter().map(|x| (x.segment, x.levels[i].storage))));
            fig.level_net_rise.push(max_rise(
                s.iter()
                    .map(|x| (x.segment, x.levels[i].storage - x.levels[i].debt)),
            ));
            fig.max_debt
                .push(level(i, |x, i| x.levels[i].debt).fold(0.0, f64::max));
            fig.max_level_energy.push(
                level(i, |x, i| x.levels[i].kinetic + x.levels[i].potential).fold(0.0, f64::max),
            );
            fig.final_task_error
                .push(s.last().map_or(f64::NAN, |x| x.levels[i].task_error));
            fig.max_deviation
                .push(level(i, |x, i| x.levels[i].deviation).fold(0.0, f64::max));
            fig.min_tank_energy
                .push(s.iter().filter_map(|x| x.levels[i].tank).reduce(f64::min));
            fig.unpaid
                .push(s.last().map_or(0.0, |x| x.levels[i].unpaid_transfer));
            fig.spring_payment
                .push(s.last().map_or(0.0, |x| x.levels[i].spring_payment));
            fig.min_spring_scale
                .push(level(i, |x, i| x.levels[i].spring_scale).fold(1.0, f64::min));
            fig.faded_samples
                .push(s.iter().filter(|x| !x.levels[i].active).count() as u64);
            fig.unpaid_booked
                .push(s.iter().map(|x| x.levels[i].unpaid).sum());
            let seg: Vec<&Sample> = s.iter().filter(|x| x.segment == last_seg).collect();
            let peak = seg
                .iter()
                .map(|x| x.levels[i].task_error)
                .fold(0.0, f64::max);
            let tol = 0.05 * peak;
            let conv = if peak == 0.0 {
                seg.first().map(|x| x.t)
            } else {
                match seg.iter().rposition(|x| x.levels[i].task_error > tol) {
                    Some(p) if p + 1 < seg.len() => Some(seg[p + 1].t),
                    Some(_) => None,
                    None => seg.first().map(|x| x.t),
                }
            };
            fig.convergence_time.push(conv);
        }
        fig
    }

    fn synthetic(values: &[(usize, f64)]) -> Run {
        Run {
            kind: Kind::Classical,
            samples: values
                .iter()
                .enumerate()
                .map(|(k, &(segment, e))| Sample {
                    t: k as f64,
                    segment,
                    storage: e,
                    levels: vec![LevelSample {
                        task_error: e,
                        storage: -e,
                        tank: Some(e),
                        ..LevelSample::default()
                    }],
                    ..Sample::default()
                })
                .collect(),
            step_times: vec![],
        }
    }

    #[test]
    fn online_figures_equal_the_batch_figures() {
        // Property: the accumulator fed sample by sample gives exactly the
        // figures of the whole-run computation, on series with rising peaks,
        // re-crossings of the 5 % band, segments, zeros and a NaN.
        let cases: [&[(usize, f64)]; 6] = [
            &[(0, 1.0), (0, 0.5), (0, 0.01), (0, 0.02), (0, 0.001)],
            &[(0, 0.1), (0, 1.0), (0, 0.04), (0, 0.06), (0, 0.0)],
            &[(0, 0.0), (0, 0.0)],
            &[(0, 3.0), (0, 0.0), (1, 2.0), (1, 0.2), (1, 0.05), (1, 0.2)],
            &[(0, 1.0), (1, 0.0), (1, 0.0)],
            &[(0, 1.0), (0, f64::NAN), (0, 0.01), (0, 2.0), (0, 0.01)],
        ];
        for c in cases {
            let r = synthetic(c);
            assert_eq!(
                format!("{:?}", figures(&r)),
                format!("{:?}", batch(&r)),
                "{c:?}"
            );
        }
        // And on real runs: planar with all three controllers, Justin with
        // reference steps (segments) in sampled mode.
        let planar = Scenario::load("planar", None, &["duration=1.5".into()]).expect("planar");
        let justin = Scenario::load(
            "justin",
            None,
            &[
                "duration=0.8".into(),
                "mode=\"sampled\"".into(),
                "steps=[{time=0.1, left_hand=[0.05,0,0], right_hand=[0.05,0,0], torso=[0,0.1,0]}, \
                 {time=0.5, left_hand=[0,0,0], right_hand=[0,0,0], torso=[0,0,0]}]"
                    .into(),
            ],
        )
        .expect("justin");
        for (sc, kinds) in [(&planar, &Kind::ALL[..]), (&justin, &Kind::ALL[1..2])] {
            for &kind in kinds {
                let r = run::run(sc, kind, false).expect("run");
                let online = figures(&r);
                assert_eq!(online, batch(&r), "{} {kind:?}", sc.scenario);
                if sc.mode == Mode::Sampled {
                    // The sums are exercised: the Justin-like last level (its
                    // tank empty) leaves debits unpaid every period.
                    assert!(online.unpaid_booked[2] > 0.0, "{:?}", online.unpaid_booked);
                }
            }
        }
    }

    /// The CSV [`write_csv`] writes for `r` (one row every `every` samples),
    /// read back: the header and the rows as numbers.
    fn csv_of(r: &Run, every: usize, sc: &Scenario, tag: &str) -> (Vec<String>, Vec<Vec<f64>>) {
        let path = std::env::temp_dir().join(format!("phic-{tag}-{}.csv", std::process::id()));
        write_csv(&path, r, every, units(sc)).expect("csv");
        let text = std::fs::read_to_string(&path).expect("read");
        let _ = std::fs::remove_file(&path);
        let mut lines = text.lines();
        let header = lines
            .next()
            .expect("header")
            .split(',')
            .map(String::from)
            .collect();
        let rows = lines
            .map(|l| {
                l.split(',')
                    .map(|v| v.parse().unwrap_or(f64::NAN))
                    .collect()
            })
            .collect();
        (header, rows)
    }

    #[test]
    fn sampled_csv_books_each_level_period_by_period() {
        // Property: in a sampled run recorded every period, each level's row
        // states its period's balance, `T_i,k − T_i,k−1 = delivered_i,k +
        // kinetic_leak_i,k` (no barrier), the delivered energy summed over the
        // run is the port power's work (trapezoid, within 3 %; 1.3 % measured), and
        // the hold of the decoupling torque (≥ 0) in its own column. A column
        // written from the wrong field or in the wrong row breaks the sum.
        let sc = Scenario::load(
            "planar",
            None,
            &[
                "duration=0.05".into(),
                "mode=\"sampled\"".into(),
                "record_every=0.001".into(),
            ],
        )
        .expect("planar");
        let r = run::run(&sc, Kind::LocalTanks, false).expect("run");
        let (header, rows) = csv_of(&r, 1, &sc, "booking");
        assert!(rows.len() > 40, "{} rows", rows.len());
        let col = |name: &str| {
            header
                .iter()
                .position(|h| *h == name)
                .unwrap_or_else(|| panic!("no column {name} in {header:?}"))
        };
        for i in 1..=5 {
            let (t, w, leak) = (
                col(&format!("T_{i}[J]")),
                col(&format!("delivered_{i}[J]")),
                col(&format!("kinetic_leak_{i}[J]")),
            );
            let (unpaid, power) = (
                col(&format!("unpaid_{i}[J]")),
                col(&format!("port_power_{i}[W]")),
            );
            let (mut moved, mut work, mut power_work) = (0.0, 0.0, 0.0);
            for k in 1..rows.len() {
                work += rows[k][w];
                power_work += 0.5e-3 * (rows[k - 1][power] + rows[k][power]); // h = 1 ms
            }
            assert!(
                (work - power_work).abs() <= 0.03 * work.abs(),
                "level {i}: delivered {work:e} J against the port power's {power_work:e} J"
            );
            for k in 1..rows.len() {
                let (a, b) = (&rows[k - 1], &rows[k]);
                let scale = a[t].abs() + b[t].abs() + b[w].abs() + 1e-12;
                let gap = b[t] - a[t] - b[w] - b[leak];
                assert!(gap.abs() <= 1e-8 * scale, "level {i}, row {k}: gap {gap:e}");
                assert!(b[unpaid] >= 0.0, "level {i}, row {k}: unpaid {}", b[unpaid]);
                moved += b[w].abs();
            }
            assert!(moved > 0.0, "level {i} delivered nothing");
        }
        let hold = col("decoupling_hold[J]");
        assert!(rows.iter().all(|r| r[hold] >= 0.0 && r[hold].is_finite()));
        assert!(rows.iter().any(|r| r[hold] > 0.0), "no hold booked");
        assert!(rows.iter().all(|r| r[col("unpaid_global[J]")] == 0.0));
    }

    #[test]
    fn streamed_csv_has_every_nth_row_the_last_and_joint_columns() {
        // Property: the CSV written while the run goes holds rows 0, n, 2n, …
        // and the last sample, with q, q̇ and τ columns in real units.
        let sc = Scenario::load("planar", None, &["duration=0.01".into()]).expect("planar");
        let r = run::run(&sc, Kind::LocalTanks, false).expect("run");
        assert_eq!(r.samples.len(), 11);
        let (header, rows) = csv_of(&r, 4, &sc, "stream");
        for col in [
            "task_error_1[m]",
            "task_error_2[rad]",
            "deviation_4[m]",
            "task_error_5[-]",
            "q_1[m]",
            "q_2[rad]",
            "qd_1[m/s]",
            "qd_6[rad/s]",
            "tau_1[N]",
            "tau_6[Nm]",
        ] {
            assert!(
                header.iter().any(|h| h == col),
                "no column {col} in {header:?}"
            );
        }
        let times: Vec<f64> = rows.iter().map(|r| r[0]).collect();
        assert_eq!(times, [0.0, 0.004, 0.008, 0.01]);
        let q = header.iter().position(|h| *h == "q_3[rad]").expect("q_3");
        let tau = header.iter().position(|h| *h == "tau_1[N]").expect("tau_1");
        let last = r.samples.last().expect("last");
        assert!((rows[3][q] - last.q[2]).abs() < 1e-9);
        assert!((rows[3][tau] - last.tau[0]).abs() < 1e-6 * (1.0 + last.tau[0].abs()));
        assert_eq!(header.len(), rows[0].len());
    }
}
