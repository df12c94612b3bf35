//! CSV time series and the JSON summary (SPEC §8).

use std::path::Path;

use anyhow::{Context, Result};
use serde_json::{json, Value};

use crate::run::{kind_name, Run};
use crate::scenario::{Gravity, Mode, Scenario, Tank};
use crate::sim::Sample;

/// Largest rise `max_t (x(t) − min_{s ≤ t} x(s))` of a series, with the
/// running minimum restarted at every new segment (a reference step changes
/// the potentials by the user's command: that energy is injected, not generated).
pub fn max_rise(values: impl IntoIterator<Item = (usize, f64)>) -> f64 {
    let mut seg = usize::MAX;
    let mut min_so_far = f64::INFINITY;
    let mut rise: f64 = 0.0;
    for (s, v) in values {
        if s != seg {
            seg = s;
            min_so_far = v;
        }
        min_so_far = min_so_far.min(v);
        rise = rise.max(v - min_so_far);
    }
    rise
}

/// Per-run figures of the summary.
#[derive(Clone, Debug, PartialEq)]
pub struct Figures {
    /// Largest rise of the total storage \[J\].
    pub energy_generated: f64,
    /// Largest rise of each `S_i` \[J\].
    pub level_energy_generated: Vec<f64>,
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
}

/// Computes the figures of a run.
pub fn figures(run: &Run) -> Figures {
    let s = &run.samples;
    let r = s.first().map_or(0, |x| x.levels.len());
    let level = |i: usize, f: fn(&Sample, usize) -> f64| s.iter().map(move |x| f(x, i));
    let energy_generated = max_rise(s.iter().map(|x| (x.segment, x.storage)));
    let mut fig = Figures {
        energy_generated,
        level_energy_generated: vec![],
        max_level_energy: vec![],
        final_task_error: vec![],
        max_deviation: vec![],
        min_tank_energy: vec![],
        min_global_tank_energy: s.iter().filter_map(|x| x.global_tank).reduce(f64::min),
        convergence_time: vec![],
    };
    let last_seg = s.last().map_or(0, |x| x.segment);
    for i in 0..r {
        fig.level_energy_generated
            .push(max_rise(s.iter().map(|x| (x.segment, x.levels[i].storage))));
        fig.max_level_energy
            .push(level(i, |x, i| x.levels[i].kinetic + x.levels[i].potential).fold(0.0, f64::max));
        fig.final_task_error
            .push(s.last().map_or(f64::NAN, |x| x.levels[i].task_error));
        fig.max_deviation
            .push(level(i, |x, i| x.levels[i].deviation).fold(0.0, f64::max));
        fig.min_tank_energy
            .push(s.iter().filter_map(|x| x.levels[i].tank).reduce(f64::min));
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

impl Figures {
    /// As JSON.
    pub fn to_json(&self) -> Value {
        json!({
            "energy_generated": self.energy_generated,
            "level_energy_generated": self.level_energy_generated,
            "max_level_energy": self.max_level_energy,
            "final_task_error": self.final_task_error,
            "max_deviation": self.max_deviation,
            "min_tank_energy": self.min_tank_energy,
            "min_global_tank_energy": self.min_global_tank_energy,
            "convergence_time": self.convergence_time,
        })
    }
}

/// Writes `<controller>.csv`: one row every `every` samples (and the last).
pub fn write_csv(path: &Path, run: &Run, every: usize) -> Result<()> {
    let mut w = csv::Writer::from_path(path)
        .with_context(|| format!("cannot write `{}`", path.display()))?;
    let r = run.samples.first().map_or(0, |x| x.levels.len());
    let mut header = vec!["t[s]".to_string()];
    for i in 1..=r {
        for name in [
            "T_{i}[J]",
            "V_{i}[J]",
            "E_{i}[J]",
            "S_{i}[J]",
            "beta_{i}[-]",
            "alpha_{i}[-]",
            "task_error_{i}[task]",
            "deviation_{i}[task]",
            "port_power_{i}[W]",
        ] {
            header.push(name.replace("{i}", &i.to_string()));
        }
    }
    for name in ["T[J]", "V[J]", "E[J]", "E_global[J]", "S[J]"] {
        header.push(name.into());
    }
    w.write_record(&header)?;
    let n = run.samples.len();
    for (k, x) in run.samples.iter().enumerate() {
        if k % every.max(1) != 0 && k + 1 != n {
            continue;
        }
        let mut row = vec![format!("{:.4}", x.t)];
        let f = |v: f64| format!("{v:.9e}");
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
        }
        row.push(f(x.kinetic));
        row.push(f(x.potential));
        row.push(f(x.tanks));
        row.push(x.global_tank.map(f).unwrap_or_default());
        row.push(f(x.storage));
        w.write_record(&row)?;
    }
    w.flush()?;
    Ok(())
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
pub fn summary(sc: &Scenario, runs: &[Run], derived: Option<Value>, tanks_used: Value) -> Value {
    let mut controllers = serde_json::Map::new();
    for run in runs {
        controllers.insert(kind_name(run.kind).into(), figures(run).to_json());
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
        "q0": sc.q0,
        "step_times": runs.first().map(|r| r.step_times.clone()).unwrap_or_default(),
        "energy_generated_definition": "max over t of S(t) - min_{s<=t} S(s), the running minimum restarted at reference steps",
        "tanks_used": tanks_used,
        "derived_tank_init": derived,
        "controllers": controllers,
    })
}

#[cfg(test)]
mod tests {
    use super::max_rise;

    #[test]
    fn max_rise_restarts_at_segments() {
        // 3 → 1 → 2: rise 1; then a reference step jumps to 5 (new segment)
        // and falls: the jump is not counted.
        let s = [(0, 3.0), (0, 1.0), (0, 2.0), (1, 5.0), (1, 4.0), (1, 4.5)];
        assert!((max_rise(s) - 1.0).abs() < 1e-12);
        assert_eq!(max_rise([(0, 2.0), (0, 1.0), (0, 0.5)]), 0.0);
    }
}
