//! The paper's figures as PNG and SVG (plotters).
//!
//! Text needs a TrueType font: the DejaVu Sans of the system
//! (`/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf`, Debian package
//! `fonts-dejavu-core`), or the file named by `PHIC_SIM_FONT`. Without a font
//! the plots are skipped with a warning (CSV and JSON are still written).

use std::path::Path;
use std::sync::OnceLock;

use anyhow::{anyhow, bail, Result};
use nalgebra::SVector;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;

use phic::paper::Kind;

use crate::run::Run;
use crate::scenario::{Mode, Scenario};
use crate::sim::Sample;

/// Power above which an interval counts as "rising" in the shaded plots \[W\].
pub const RISE_POWER: f64 = 1e-3;

const FONT_PATHS: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
];

pub(crate) fn font() -> Result<()> {
    static DONE: OnceLock<std::result::Result<(), String>> = OnceLock::new();
    DONE.get_or_init(|| {
        let mut paths: Vec<String> = std::env::var("PHIC_SIM_FONT").into_iter().collect();
        paths.extend(FONT_PATHS.iter().map(|s| s.to_string()));
        for p in &paths {
            if let Ok(bytes) = std::fs::read(p) {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                for style in [
                    FontStyle::Normal,
                    FontStyle::Bold,
                    FontStyle::Italic,
                    FontStyle::Oblique,
                ] {
                    plotters::style::register_font("sans-serif", style, bytes)
                        .map_err(|_| format!("`{p}` is not a usable TrueType font"))?;
                }
                return Ok(());
            }
        }
        Err(format!(
            "no font found (tried {}); install fonts-dejavu-core or set PHIC_SIM_FONT",
            paths.join(", ")
        ))
    })
    .clone()
    .map_err(|e| anyhow!(e))
}

/// Controller colours.
fn color(i: usize) -> RGBColor {
    [
        RGBColor(200, 30, 30),
        RGBColor(30, 90, 200),
        RGBColor(20, 150, 60),
        RGBColor(200, 130, 0),
        RGBColor(120, 40, 160),
    ][i % 5]
}

/// `c` half-way to white.
fn lighter(c: RGBColor) -> RGBColor {
    let mix = |x: u8| ((u16::from(x) + 255) / 2) as u8;
    RGBColor(mix(c.0), mix(c.1), mix(c.2))
}

const SHADE: RGBColor = RGBColor(255, 190, 190);

/// Largest number of rising intervals kept per series (closer ones are merged).
pub const MAX_INTERVALS: usize = 4000;

/// Online detection of the intervals where a series rises faster than
/// [`RISE_POWER`] (within one segment); bounded: beyond [`MAX_INTERVALS`]
/// intervals, neighbours closer than a growing gap are merged.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Rising {
    intervals: Vec<(f64, f64)>,
    /// Gaps up to this are merged \[s\].
    gap: f64,
    prev: Option<(f64, usize, f64)>,
}

impl Rising {
    /// Feeds the value `v` at time `t` of segment `segment`.
    pub fn push(&mut self, t: f64, segment: usize, v: f64) {
        if let Some((t0, s0, v0)) = self.prev {
            if s0 == segment && v - v0 > RISE_POWER * (t - t0) {
                match self.intervals.last_mut() {
                    Some(last) if (t0 - last.1).abs() < self.gap.max(1e-9) => last.1 = t,
                    _ => self.intervals.push((t0, t)),
                }
                if self.intervals.len() > MAX_INTERVALS {
                    self.coarsen();
                }
            }
        }
        self.prev = Some((t, segment, v));
    }

    fn coarsen(&mut self) {
        let span = match (self.intervals.first(), self.intervals.last()) {
            (Some(a), Some(b)) => b.1 - a.0,
            _ => return,
        };
        while self.intervals.len() > MAX_INTERVALS / 2 {
            self.gap = (2.0 * self.gap).max(span / MAX_INTERVALS as f64);
            let gap = self.gap;
            let mut merged: Vec<(f64, f64)> = Vec::with_capacity(self.intervals.len());
            for &(a, b) in &self.intervals {
                match merged.last_mut() {
                    Some(last) if a - last.1 <= gap => last.1 = b,
                    _ => merged.push((a, b)),
                }
            }
            self.intervals = merged;
        }
    }

    /// The intervals found so far.
    pub fn intervals(&self) -> &[(f64, f64)] {
        &self.intervals
    }
}

/// Time intervals where the series rises faster than [`RISE_POWER`].
pub fn rising_intervals(samples: &[Sample], value: impl Fn(&Sample) -> f64) -> Vec<(f64, f64)> {
    let mut r = Rising::default();
    for s in samples {
        r.push(s.t, s.segment, value(s));
    }
    r.intervals
}

/// Largest number of buckets of a [`Trace`] (each plotted as its minimum and
/// maximum: at most twice as many points per series).
pub const TRACE_BUCKETS: usize = 10_000;

/// Field-wise minimum (`lo`) and maximum (`hi`) of consecutive samples.
#[derive(Clone, Debug, PartialEq)]
struct Bucket {
    lo: Sample,
    hi: Sample,
    n: usize,
}

fn combine(a: &mut Sample, b: &Sample, f: fn(f64, f64) -> f64) {
    let opt = |x: Option<f64>, y: Option<f64>| match (x, y) {
        (Some(x), Some(y)) => Some(f(x, y)),
        (x, y) => x.or(y),
    };
    a.kinetic = f(a.kinetic, b.kinetic);
    a.potential = f(a.potential, b.potential);
    a.tanks = f(a.tanks, b.tanks);
    a.storage = f(a.storage, b.storage);
    a.global_tank = opt(a.global_tank, b.global_tank);
    for (l, m) in a.levels.iter_mut().zip(&b.levels) {
        l.kinetic = f(l.kinetic, m.kinetic);
        l.potential = f(l.potential, m.potential);
        l.tank = opt(l.tank, m.tank);
        l.storage = f(l.storage, m.storage);
        l.beta = f(l.beta, m.beta);
        l.alpha = f(l.alpha, m.alpha);
        l.task_error = f(l.task_error, m.task_error);
        l.deviation = f(l.deviation, m.deviation);
        l.port_power = f(l.port_power, m.port_power);
        l.conditioning = opt(l.conditioning, m.conditioning);
        l.unpaid_total = f(l.unpaid_total, m.unpaid_total);
        l.external_work = f(l.external_work, m.external_work);
    }
    a.global_unpaid_total = f(a.global_unpaid_total, b.global_unpaid_total);
    a.external_balance = f(a.external_balance, b.external_balance);
    a.external_unconfirmed = f(a.external_unconfirmed, b.external_unconfirmed);
    a.barrier = match (a.barrier, b.barrier) {
        (Some((v, p)), Some((w, r))) => Some((f(v, w), f(p, r))),
        (x, y) => x.or(y),
    };
    a.barrier_unpaid = f(a.barrier_unpaid, b.barrier_unpaid);
    a.barrier_reserve = f(a.barrier_reserve, b.barrier_reserve);
}

impl Bucket {
    fn new(x: &Sample) -> Self {
        // The plots need no joint vectors (the last sample keeps them).
        let light = Sample {
            q: vec![],
            qd: vec![],
            tau: vec![],
            levels: x.levels.clone(),
            ..*x
        };
        Self {
            lo: light.clone(),
            hi: light,
            n: 1,
        }
    }

    fn absorb(&mut self, b: &Bucket) {
        combine(&mut self.lo, &b.lo, f64::min);
        combine(&mut self.hi, &b.hi, f64::max);
        self.hi.t = b.hi.t;
        self.hi.segment = b.hi.segment;
        self.n += b.n;
    }
}

/// A bounded record of a run for the plots: every sample while there are
/// fewer than [`TRACE_BUCKETS`]; then, each time it is full, the resolution
/// halves (neighbouring buckets merge), each bucket keeping the field-wise
/// minimum and maximum so no peak is lost. Also tracks the rising intervals
/// of the total and of each level storage on every sample, and the last sample.
#[derive(Clone, Debug, PartialEq)]
pub struct Trace {
    cap: usize,
    stride: usize,
    buckets: Vec<Bucket>,
    open: Option<Bucket>,
    rising_total: Rising,
    rising_levels: Vec<Rising>,
    last: Option<Sample>,
}

impl Default for Trace {
    fn default() -> Self {
        Self::with_buckets(TRACE_BUCKETS)
    }
}

impl Trace {
    /// A trace of at most `cap` buckets (at least 2).
    pub fn with_buckets(cap: usize) -> Self {
        Self {
            cap: cap.max(2),
            stride: 1,
            buckets: Vec::new(),
            open: None,
            rising_total: Rising::default(),
            rising_levels: Vec::new(),
            last: None,
        }
    }

    /// Feeds one sample.
    pub fn push(&mut self, x: &Sample) {
        self.rising_total.push(x.t, x.segment, x.storage);
        if self.rising_levels.len() < x.levels.len() {
            self.rising_levels.resize(x.levels.len(), Rising::default());
        }
        for (r, l) in self.rising_levels.iter_mut().zip(&x.levels) {
            r.push(x.t, x.segment, l.storage);
        }
        let b = Bucket::new(x);
        match self.open.as_mut() {
            Some(o) => o.absorb(&b),
            None => self.open = Some(b),
        }
        if self.open.as_ref().is_some_and(|o| o.n >= self.stride) {
            if self.buckets.len() >= self.cap {
                self.halve();
            }
            if let Some(o) = self.open.take() {
                self.buckets.push(o);
            }
        }
        match self.last.as_mut() {
            Some(l) => l.clone_from(x),
            None => self.last = Some(x.clone()),
        }
    }

    fn halve(&mut self) {
        let mut merged = Vec::with_capacity(self.cap / 2 + 1);
        let mut it = std::mem::take(&mut self.buckets).into_iter();
        while let Some(mut a) = it.next() {
            if let Some(b) = it.next() {
                a.absorb(&b);
            }
            merged.push(a);
        }
        self.buckets = merged;
        self.stride *= 2;
    }

    /// The points to plot, in time order (a bucket of several samples gives
    /// its minimum at its first and its maximum at its last instant).
    pub fn points(&self) -> Vec<Sample> {
        let mut out = Vec::with_capacity(2 * self.buckets.len() + 2);
        for b in self.buckets.iter().chain(self.open.as_ref()) {
            out.push(b.lo.clone());
            if b.n > 1 {
                out.push(b.hi.clone());
            }
        }
        out
    }

    /// Samples represented by one bucket now.
    pub fn stride(&self) -> usize {
        self.stride
    }

    /// The last sample.
    pub fn last(&self) -> Option<&Sample> {
        self.last.as_ref()
    }
}

/// What the plots need of one controller's run (bounded for any duration).
#[derive(Clone, Debug, PartialEq)]
pub struct PlotRun {
    /// The controller.
    pub kind: Kind,
    /// The points to plot (see [`Trace::points`]).
    pub samples: Vec<Sample>,
    /// The last sample.
    pub last: Option<Sample>,
    /// Times of reference steps \[s\].
    pub step_times: Vec<f64>,
    /// Where the total storage rises.
    pub rising_total: Vec<(f64, f64)>,
    /// Where each level storage rises.
    pub rising_levels: Vec<Vec<(f64, f64)>>,
    /// When the run ended before its duration (diverged, stopped), in `compare` \[s\].
    pub ended: Option<f64>,
}

impl PlotRun {
    /// From a trace fed with the whole run.
    pub fn from_trace(kind: Kind, trace: &Trace, step_times: Vec<f64>) -> Self {
        Self {
            kind,
            samples: trace.points(),
            last: trace.last.clone(),
            step_times,
            rising_total: trace.rising_total.intervals.clone(),
            rising_levels: trace
                .rising_levels
                .iter()
                .map(|r| r.intervals.clone())
                .collect(),
            ended: None,
        }
    }

    /// From a recorded run.
    pub fn from_run(run: &Run) -> Self {
        let mut trace = Trace::default();
        for x in &run.samples {
            trace.push(x);
        }
        Self::from_trace(run.kind, &trace, run.step_times.clone())
    }
}

/// A line of a panel.
struct Line {
    name: String,
    color: RGBColor,
    points: Vec<(f64, f64)>,
}

/// Points drawn per line at most (about).
const LINE_POINTS: usize = 2000;

/// The series `f` of `samples`, reduced to about [`LINE_POINTS`] points by
/// keeping the minimum and maximum of each chunk (peaks survive).
fn series(samples: &[Sample], f: impl Fn(&Sample) -> f64) -> Vec<(f64, f64)> {
    let chunk = samples.len().div_ceil(LINE_POINTS / 2).max(1);
    if chunk <= 2 {
        return samples.iter().map(|s| (s.t, f(s))).collect();
    }
    let mut out = Vec::with_capacity(LINE_POINTS + 2);
    for c in samples.chunks(chunk) {
        let pts: Vec<(f64, f64)> = c.iter().map(|s| (s.t, f(s))).collect();
        let lo = pts
            .iter()
            .enumerate()
            .filter(|p| p.1 .1.is_finite())
            .min_by(|a, b| a.1 .1.total_cmp(&b.1 .1));
        let hi = pts
            .iter()
            .enumerate()
            .filter(|p| p.1 .1.is_finite())
            .max_by(|a, b| a.1 .1.total_cmp(&b.1 .1));
        match (lo, hi) {
            (Some((i, a)), Some((j, b))) => {
                if i <= j {
                    out.push(*a);
                    if i != j {
                        out.push(*b);
                    }
                } else {
                    out.push(*b);
                    out.push(*a);
                }
            }
            _ => out.extend(pts.first().copied()),
        }
    }
    if let (Some(l), Some(s)) = (out.last().copied(), samples.last()) {
        if l.0 < s.t {
            out.push((s.t, f(s)));
        }
    }
    out
}

type Area<'a, DB> = DrawingArea<DB, Shift>;

fn err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow!("plotting failed: {e:?}")
}

/// One time-series panel: lines, shaded intervals, vertical markers.
fn panel<DB: DrawingBackend>(
    area: &Area<'_, DB>,
    title: &str,
    ylabel: &str,
    lines: &[Line],
    shade: &[(f64, f64)],
    marks: &[f64],
) -> Result<()> {
    let t1 = lines
        .iter()
        .flat_map(|l| l.points.last().map(|p| p.0))
        .fold(0.0, f64::max)
        .max(1e-9);
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for l in lines {
        for p in &l.points {
            if p.1.is_finite() {
                lo = lo.min(p.1);
                hi = hi.max(p.1);
            }
        }
    }
    if !lo.is_finite() {
        (lo, hi) = (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.06).max(1e-12);
    let (lo, hi) = (lo - pad, hi + pad);
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 18))
        .margin(8)
        .x_label_area_size(32)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..t1, lo..hi)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("t [s]")
        .y_desc(ylabel)
        .label_style(("sans-serif", 13))
        .axis_desc_style(("sans-serif", 14))
        .y_label_formatter(&|v| {
            if (1e-3..1e4).contains(&v.abs()) || *v == 0.0 {
                format!("{v:.3}")
            } else {
                format!("{v:.1e}")
            }
        })
        .light_line_style(WHITE.mix(0.0))
        .draw()
        .map_err(err)?;
    chart
        .draw_series(
            shade
                .iter()
                .map(|&(a, b)| Rectangle::new([(a, lo), (b, hi)], SHADE.mix(0.6).filled())),
        )
        .map_err(err)?;
    for &m in marks {
        chart
            .draw_series(LineSeries::new(vec![(m, lo), (m, hi)], BLACK.mix(0.4)))
            .map_err(err)?;
    }
    // Earlier lines wider, so coinciding curves stay visible.
    let count = lines.len();
    for (k, l) in lines.iter().enumerate() {
        let c = l.color;
        let w = (count - k + 1).max(2) as u32;
        // Wide polylines get miter spikes at the sharp corners of step
        // responses; separate segments have no joins.
        let segments = l
            .points
            .windows(2)
            .map(|p| PathElement::new(p.to_vec(), c.stroke_width(w)));
        chart
            .draw_series(segments)
            .map_err(err)?
            .label(l.name.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2)));
    }
    if lines.len() > 1 || !lines.is_empty() && !lines[0].name.is_empty() {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .label_font(("sans-serif", 13))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.5))
            .draw()
            .map_err(err)?;
    }
    Ok(())
}

fn title_area<'a, DB: DrawingBackend>(root: &Area<'a, DB>, title: &str) -> Result<Area<'a, DB>> {
    root.fill(&WHITE).map_err(err)?;
    root.titled(title, ("sans-serif", 22)).map_err(err)
}

macro_rules! both {
    ($dir:expr, $name:expr, $size:expr, $files:expr, |$root:ident| $body:block) => {{
        let png = $dir.join(format!("{}.png", $name));
        {
            let $root = BitMapBackend::new(&png, $size).into_drawing_area();
            $body
            $root.present().map_err(err)?;
        }
        $files.push(png.display().to_string());
        let svg = $dir.join(format!("{}.svg", $name));
        {
            let $root = SVGBackend::new(&svg, $size).into_drawing_area();
            $body
            $root.present().map_err(err)?;
        }
        $files.push(svg.display().to_string());
    }};
}

/// Writes the scenario's figures into `dir`; returns the written files.
pub fn plots(sc: &Scenario, runs: &[PlotRun], dir: &Path) -> Result<Vec<String>> {
    font()?;
    let mut files = Vec::new();
    match sc.scenario.as_str() {
        "planar" => planar(sc, runs, dir, &mut files)?,
        "justin" => justin(runs, dir, "torso", &mut files)?,
        // Same figures: level 2 is the elbow joint, level 3 the posture.
        "panda" => justin(runs, dir, "elbow", &mut files)?,
        // The user's robot: the same figures for its 2 or 3 levels.
        "robot" => justin(runs, dir, "level 2", &mut files)?,
        other => bail!("no plots for scenario `{other}`"),
    }
    conditioning(runs, dir, &mut files)?;
    // Continuous time: only where a fade switch left something unpaid.
    let handed = |r: &PlotRun| {
        r.samples
            .iter()
            .any(|s| s.levels.iter().any(|l| l.unpaid_transfer > 0.0))
    };
    if sc.mode == Mode::Sampled || runs.iter().any(handed) {
        unpaid(sc.mode, runs, dir, &mut files)?;
    }
    if sc.joint_limits.is_some() {
        barrier(sc.mode, runs, dir, &mut files)?;
    }
    if sc.mode == Mode::Sampled
        && matches!(
            sc.external_torque(),
            crate::scenario::ExternalTorque::Observed { .. }
        )
    {
        external(runs, dir, &mut files)?;
    }
    Ok(files)
}

/// The controller's name in titles and legends; a run that ended early says when.
fn label(run: &PlotRun) -> String {
    let name = match run.kind.name() {
        "classical" => "classical",
        "local" => "local tanks",
        _ => "global tank",
    };
    match run.ended {
        Some(t) => format!("{name} (ended early at t = {t:.3} s)"),
        None => name.into(),
    }
}

fn planar(sc: &Scenario, runs: &[PlotRun], dir: &Path, files: &mut Vec<String>) -> Result<()> {
    // Fig. 4: total energy per controller.
    let n = runs.len();
    both!(
        dir,
        "fig4_total_energy",
        (1000, 280 * n as u32 + 40),
        files,
        |root| {
            let area = title_area(
                &root,
                "Fig. 4 — total storage S = Σ(T_i + V_i) + tanks (shaded: S rising)",
            )?;
            for (a, run) in area.split_evenly((n, 1)).iter().zip(runs) {
                let shade = run.rising_total.clone();
                let mut lines = vec![Line {
                    name: "S".into(),
                    color: color(0),
                    points: series(&run.samples, |s| s.storage),
                }];
                if run.samples.first().is_some_and(|s| s.global_tank.is_some()) {
                    lines.push(Line {
                        name: "global tank E_g".into(),
                        color: color(2),
                        points: series(&run.samples, |s| s.global_tank.unwrap_or(0.0)),
                    });
                } else if run
                    .samples
                    .first()
                    .is_some_and(|s| s.levels.iter().any(|l| l.tank.is_some()))
                {
                    lines.push(Line {
                        name: "Σ local tanks".into(),
                        color: color(2),
                        points: series(&run.samples, |s| s.tanks),
                    });
                }
                panel(a, &label(run), "S [J]", &lines, &shade, &[])?;
            }
        }
    );
    // Fig. 5: task errors per level.
    let r = runs
        .first()
        .map_or(0, |x| x.samples.first().map_or(0, |s| s.levels.len()));
    let names = [
        "level 1: ‖x_TCP − x_d‖ [m]",
        "level 2: |Σq − 1.2| [rad]",
        "level 3: |q_2 − q_2d| [rad]",
        "level 4: |q_1 − q_1d| [m]",
        "level 5: manipulability deficit max(0, 0.2 − m_kin) (0 while m_kin > 0.2)",
    ];
    both!(
        dir,
        "fig5_task_errors",
        (1000, 230 * r as u32 + 40),
        files,
        |root| {
            let area = title_area(&root, "Fig. 5 — task errors ‖x_i − x_i^d‖ per level (curves coincide where the tanks never empty)")?;
            for (i, a) in area.split_evenly((r, 1)).iter().enumerate() {
                let lines: Vec<Line> = runs
                    .iter()
                    .enumerate()
                    .map(|(k, run)| Line {
                        name: label(run),
                        color: color(k),
                        points: series(&run.samples, |s| s.levels[i].task_error),
                    })
                    .collect();
                panel(
                    a,
                    names.get(i).copied().unwrap_or("level"),
                    "error",
                    &lines,
                    &[],
                    &[],
                )?;
            }
        }
    );
    // Fig. 6: level storages, rows = levels 2..r, columns = controllers.
    let rows = r.saturating_sub(1);
    both!(
        dir,
        "fig6_level_storages",
        (1500, 250 * rows as u32 + 40),
        files,
        |root| {
            let area = title_area(&root, "Fig. 6 — level storages S_i = T_i + V_i + E_i (shaded: S_i rising; green: tank E_i)")?;
            let cells = area.split_evenly((rows, n));
            for i in 0..rows {
                for (k, run) in runs.iter().enumerate() {
                    let lv = i + 1;
                    let mut lines = vec![Line {
                        name: "S".into(),
                        color: color(1),
                        points: series(&run.samples, |s| s.levels[lv].storage),
                    }];
                    lines.push(Line {
                        name: "T+V".into(),
                        color: color(0),
                        points: series(&run.samples, |s| {
                            s.levels[lv].kinetic + s.levels[lv].potential
                        }),
                    });
                    if run
                        .samples
                        .first()
                        .is_some_and(|s| s.levels[lv].tank.is_some())
                    {
                        lines.push(Line {
                            name: "tank E".into(),
                            color: color(2),
                            points: series(&run.samples, |s| s.levels[lv].tank.unwrap_or(0.0)),
                        });
                    }
                    let shade = run.rising_levels.get(lv).cloned().unwrap_or_default();
                    let title = format!("level {} — {}", lv + 1, label(run));
                    panel(&cells[i * n + k], &title, "[J]", &lines, &shade, &[])?;
                }
            }
        }
    );
    // The arm at start and end.
    arm(sc, runs, dir, files)?;
    Ok(())
}

fn arm_points(q: &[f64]) -> Result<Vec<(f64, f64)>> {
    let model = phic::model::planar_arm::<f64>().map_err(|e| anyhow!("{e}"))?;
    let q: SVector<f64, 6> = SVector::from_column_slice(q);
    let mut poses = [nalgebra::Isometry3::identity(); 6];
    model
        .body_poses(&q, &mut poses)
        .map_err(|e| anyhow!("{e}"))?;
    use phic::model::FrameKinematics;
    let tcp = model
        .frame_pose(phic::model::TCP, &q)
        .map_err(|e| anyhow!("{e}"))?;
    let mut pts = vec![(q[0], 0.0)];
    for p in poses.iter().skip(1) {
        pts.push((p.translation.vector[0], p.translation.vector[1]));
    }
    pts.push((tcp.translation.vector[0], tcp.translation.vector[1]));
    Ok(pts)
}

fn arm(sc: &Scenario, runs: &[PlotRun], dir: &Path, files: &mut Vec<String>) -> Result<()> {
    let start = arm_points(&sc.q0)?;
    let mut configs = vec![("start (q0)".to_string(), color(4), start)];
    for (k, run) in runs.iter().enumerate() {
        if let Some(s) = run.last.as_ref() {
            configs.push((format!("end — {}", label(run)), color(k), arm_points(&s.q)?));
        }
    }
    let goal = sc.planar.as_ref().map(|p| p.tcp_goal);
    both!(dir, "planar_arm", (900, 800), files, |root| {
        let area = title_area(&root, "Planar arm at start and end (x: goal of the TCP)")?;
        let mut chart = ChartBuilder::on(&area)
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(45)
            .build_cartesian_2d(-0.6..2.4, -0.4..2.4)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("x [m]")
            .y_desc("y [m]")
            .label_style(("sans-serif", 13))
            .draw()
            .map_err(err)?;
        chart
            .draw_series(LineSeries::new(
                vec![(-0.6, 0.0), (2.4, 0.0)],
                BLACK.mix(0.5),
            ))
            .map_err(err)?;
        for (name, c, pts) in &configs {
            let c = *c;
            chart
                .draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(3)))
                .map_err(err)?
                .label(name.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(3))
                });
            chart
                .draw_series(pts.iter().map(|&p| Circle::new(p, 4, c.filled())))
                .map_err(err)?;
        }
        if let Some(g) = goal {
            chart
                .draw_series(std::iter::once(Cross::new(
                    (g[0], g[1]),
                    8,
                    BLACK.stroke_width(2),
                )))
                .map_err(err)?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .label_font(("sans-serif", 14))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.5))
            .draw()
            .map_err(err)?;
    });
    Ok(())
}

/// A plotted quantity: title, unit, value.
type Quantity<'a> = (&'a str, &'static str, Box<dyn Fn(&Sample) -> f64>);

/// Figs. 7–8 of a 3-level scenario whose level 2 is `level2` (`torso`,
/// `elbow`) and level 3 the posture.
fn justin(runs: &[PlotRun], dir: &Path, level2: &str, files: &mut Vec<String>) -> Result<()> {
    let n = runs.len();
    // Levels: 3 for Justin and the Panda, 2 or 3 for a user's robot
    // (the last is the posture).
    let r = runs
        .first()
        .and_then(|x| x.samples.first())
        .map_or(3, |s| s.levels.len())
        .max(2);
    let marks = runs
        .first()
        .map(|r| r.step_times.clone())
        .unwrap_or_default();
    both!(
        dir,
        "fig7_energies",
        (1000, 300 * n as u32 + 40),
        files,
        |root| {
            let area = title_area(
                &root,
                "Fig. 7 — level potentials V_i and total storage S (grey: steps, shaded: S rising)",
            )?;
            for (a, run) in area.split_evenly((n, 1)).iter().zip(runs) {
                let mut lines: Vec<Line> = (0..r)
                    .map(|i| Line {
                        name: format!("V_{}", i + 1),
                        color: color(i + 1),
                        points: series(&run.samples, |s| s.levels[i].potential),
                    })
                    .collect();
                lines.push(Line {
                    name: "S".into(),
                    color: color(0),
                    points: series(&run.samples, |s| s.storage),
                });
                let shade = run.rising_total.clone();
                panel(a, &label(run), "[J]", &lines, &shade, &marks)?;
            }
        }
    );
    both!(dir, "fig8_deviations", (1000, 900), files, |root| {
        let last = r - 1;
        let title = format!("Fig. 8 — deviations and level-{r} task error");
        let area = title_area(&root, &title)?;
        let title2 = format!("‖x̂_2 − x_2‖ ({level2})");
        let title_last = format!("‖x̂_{r} − x_{r}‖ (posture)");
        let title_error = format!("level-{r} task error ‖x_{r} − x_{r}^d‖");
        let mut quantity: Vec<Quantity> = Vec::new();
        if r > 2 {
            quantity.push((
                &title2,
                "[rad]",
                Box::new(|s: &Sample| s.levels.get(1).map_or(0.0, |l| l.deviation)),
            ));
        }
        quantity.push((
            &title_last,
            "[rad]",
            Box::new(move |s: &Sample| s.levels.get(last).map_or(0.0, |l| l.deviation)),
        ));
        quantity.push((
            &title_error,
            "[rad]",
            Box::new(move |s: &Sample| s.levels.get(last).map_or(0.0, |l| l.task_error)),
        ));
        let cells = area.split_evenly((quantity.len(), 1));
        for (cell, (title, unit, f)) in cells.iter().zip(quantity.iter()) {
            let lines: Vec<Line> = runs
                .iter()
                .enumerate()
                .map(|(k, run)| Line {
                    name: label(run),
                    color: color(k),
                    points: series(&run.samples, f),
                })
                .collect();
            panel(cell, title, unit, &lines, &[], &marks)?;
        }
    });
    Ok(())
}

/// The levels' relative conditioning `c_i` (levels above the last), as
/// `log₁₀ c_i`, one panel per controller, with the band
/// [`phic::hierarchy::NEAR_SINGULAR`] drawn as a line; shaded where a level
/// is below it (near an algorithmic singularity).
fn conditioning(runs: &[PlotRun], dir: &Path, files: &mut Vec<String>) -> Result<()> {
    let n = runs.len();
    let r = runs
        .first()
        .and_then(|x| x.samples.first())
        .map_or(0, |s| s.levels.len());
    let band = phic::hierarchy::NEAR_SINGULAR.log10();
    let marks = runs
        .first()
        .map(|r| r.step_times.clone())
        .unwrap_or_default();
    both!(
        dir,
        "fig_conditioning",
        (1000, 260 * n as u32 + 40),
        files,
        |root| {
            let area = title_area(
                &root,
                "Conditioning log₁₀ c_i above the last level (shaded: faded out, or c_i < NEAR_SINGULAR = 1e-3)",
            )?;
            for (a, run) in area.split_evenly((n, 1)).iter().zip(runs) {
                let mut lines: Vec<Line> = (0..r.saturating_sub(1))
                    .map(|i| Line {
                        name: format!("c_{}", i + 1),
                        color: color(i),
                        // Levels above the last always report c_i.
                        points: series(&run.samples, |s| {
                            s.levels[i].conditioning.map_or(0.0, f64::log10)
                        }),
                    })
                    .collect();
                lines.push(Line {
                    name: "NEAR_SINGULAR".into(),
                    color: RGBColor(120, 120, 120),
                    points: series(&run.samples, |_| band),
                });
                let below = |s: &Sample| {
                    s.levels.iter().any(|l| {
                        !l.active
                            || l.conditioning
                                .is_some_and(|c| c < phic::hierarchy::NEAR_SINGULAR)
                    })
                };
                let mut shade = Vec::new();
                let mut start = None;
                for s in &run.samples {
                    match (below(s), start) {
                        (true, None) => start = Some(s.t),
                        (false, Some(t0)) => {
                            shade.push((t0, s.t));
                            start = None;
                        }
                        _ => {}
                    }
                }
                if let (Some(t0), Some(last)) = (start, run.samples.last()) {
                    shade.push((t0, last.t));
                }
                panel(a, &label(run), "log₁₀ c_i", &lines, &shade, &marks)?;
            }
        }
    );
    Ok(())
}

/// The energy each tank could not pay, summed since the start, one panel
/// per tank controller: in sampled mode its debits
/// ([`crate::sim::LevelSample::unpaid_total`], docs/tanks.md §9), in
/// continuous time the kinetic energy fade switches handed a local-tank
/// level unpaid ([`crate::sim::LevelSample::unpaid_transfer`],
/// docs/singularities.md §3). A flat zero is a run in which the tank
/// controller generated nothing; a step shows when and on which level it
/// did. In a lighter shade, what each level still owes
/// ([`crate::sim::LevelSample::debt`]) and, sampled, the global tank
/// ([`crate::sim::Sample::global_debt`]): it falls back to zero as the
/// damping pays it back (docs/tanks.md §9, "A debt").
fn unpaid(mode: Mode, runs: &[PlotRun], dir: &Path, files: &mut Vec<String>) -> Result<()> {
    let sampled = mode == Mode::Sampled;
    let tanked: Vec<&PlotRun> = runs.iter().filter(|r| r.kind != Kind::Classical).collect();
    if tanked.is_empty() {
        return Ok(());
    }
    let n = tanked.len();
    let marks = runs
        .first()
        .map(|r| r.step_times.clone())
        .unwrap_or_default();
    both!(
        dir,
        "fig_unpaid",
        (1000, 260 * n as u32 + 40),
        files,
        |root| {
            let area = title_area(
                &root,
                if sampled {
                    "Debits no tank could pay, summed since the start; light: still owed, paid back by damping (grey: steps)"
                } else {
                    "Kinetic energy fade switches left unpaid, summed since the start; light: still owed (grey: steps)"
                },
            )?;
            for (a, run) in area.split_evenly((n, 1)).iter().zip(&tanked) {
                let first = run.samples.first();
                let global = first.is_some_and(|s| s.global_tank.is_some());
                // Every level with a local tank, and level 1 (no tank), whose
                // gains are reported.
                let mut lines: Vec<Line> = first
                    .map(|s| s.levels.iter().enumerate())
                    .into_iter()
                    .flatten()
                    .filter(|(i, l)| l.tank.is_some() || (sampled && *i == 0))
                    .map(|(i, l)| Line {
                        name: if l.tank.is_some() {
                            format!("level {}", i + 1)
                        } else {
                            format!("level {} (no tank)", i + 1)
                        },
                        color: color(i),
                        points: if sampled {
                            series(&run.samples, |s| s.levels[i].unpaid_total)
                        } else {
                            series(&run.samples, |s| s.levels[i].unpaid_transfer)
                        },
                    })
                    .collect();
                // What the local-tank levels (and, sampled, level 1) still
                // owe (lighter shade).
                let owed: Vec<Line> = first
                    .map(|s| s.levels.iter().enumerate())
                    .into_iter()
                    .flatten()
                    .filter(|(i, l)| l.tank.is_some() || (sampled && *i == 0))
                    .map(|(i, _)| Line {
                        name: format!("level {} owes", i + 1),
                        color: lighter(color(i)),
                        points: series(&run.samples, |s| s.levels[i].debt),
                    })
                    .collect();
                lines.extend(owed);
                if global && sampled {
                    let c = color(lines.len());
                    lines.push(Line {
                        name: "global tank".into(),
                        color: c,
                        points: series(&run.samples, |s| s.global_unpaid_total),
                    });
                    lines.push(Line {
                        name: "global tank owes".into(),
                        color: lighter(c),
                        points: series(&run.samples, |s| s.global_debt),
                    });
                }
                panel(a, &label(run), "[J]", &lines, &[], &marks)?;
            }
        }
    );
    Ok(())
}

/// A momentum observer's booking (docs/observer.md §1), one panel per tank
/// controller, summed since the start: the external work the booking was
/// told ([`Sample::external_work`]), the external work the robot's energy
/// balance showed ([`Sample::external_balance`]) and what the estimate
/// claimed beyond the balance and the booking was not told
/// ([`Sample::external_unconfirmed`]). The booked line never lies above
/// the balance: no period books more than the balance showed.
fn external(runs: &[PlotRun], dir: &Path, files: &mut Vec<String>) -> Result<()> {
    let tanked: Vec<&PlotRun> = runs.iter().filter(|r| r.kind != Kind::Classical).collect();
    if tanked.is_empty() {
        return Ok(());
    }
    let n = tanked.len();
    let marks = runs
        .first()
        .map(|r| r.step_times.clone())
        .unwrap_or_default();
    both!(
        dir,
        "fig_external",
        (1000, 260 * n as u32 + 40),
        files,
        |root| {
            let area = title_area(
                &root,
                "Observer: external work booked, energy balance, taken back, since the start (grey: steps)",
            )?;
            for (a, run) in area.split_evenly((n, 1)).iter().zip(&tanked) {
                let lines = vec![
                    Line {
                        name: "booked (observer, confirmed)".into(),
                        color: color(0),
                        points: series(&run.samples, Sample::external_work),
                    },
                    Line {
                        name: "energy balance W_bal".into(),
                        color: color(1),
                        points: series(&run.samples, |s| s.external_balance),
                    },
                    Line {
                        name: "taken back".into(),
                        color: color(2),
                        points: series(&run.samples, |s| s.external_unconfirmed),
                    },
                ];
                panel(a, &label(run), "[J]", &lines, &[], &marks)?;
            }
        }
    );
    Ok(())
}

/// The joint-limit barrier (docs/joint_limits.md), one panel per controller:
/// its potential `V_b`, and in sampled mode its reserve `E_b` and the hold
/// error the reserve could not pay, summed since the start (§6; a flat zero
/// is a run in which the held barrier generated nothing).
fn barrier(mode: Mode, runs: &[PlotRun], dir: &Path, files: &mut Vec<String>) -> Result<()> {
    let n = runs.len();
    let marks = runs
        .first()
        .map(|r| r.step_times.clone())
        .unwrap_or_default();
    both!(
        dir,
        "fig_barrier",
        (1000, 260 * n as u32 + 40),
        files,
        |root| {
            let title = match mode {
                Mode::Sampled => {
                    "Joint-limit barrier: potential V_b, reserve E_b, hold error unpaid since the start (grey: steps)"
                }
                Mode::Continuous => "Joint-limit barrier: potential V_b (grey: steps)",
            };
            let area = title_area(&root, title)?;
            for (a, run) in area.split_evenly((n, 1)).iter().zip(runs) {
                let mut lines = vec![Line {
                    name: "V_b".into(),
                    color: color(0),
                    points: series(&run.samples, |s| s.barrier.map_or(0.0, |b| b.0)),
                }];
                if mode == Mode::Sampled {
                    lines.push(Line {
                        name: "E_b (reserve)".into(),
                        color: color(1),
                        points: series(&run.samples, |s| s.barrier_reserve),
                    });
                    lines.push(Line {
                        name: "unpaid".into(),
                        color: color(2),
                        points: series(&run.samples, |s| s.barrier_unpaid),
                    });
                }
                panel(a, &label(run), "[J]", &lines, &[], &marks)?;
            }
        }
    );
    Ok(())
}

#[cfg(test)]
#[allow(clippy::expect_used)]
mod tests {
    use super::*;
    use crate::sim::LevelSample;

    fn sample(k: usize, v: f64) -> Sample {
        Sample {
            t: k as f64 * 1e-3,
            storage: v,
            levels: vec![LevelSample {
                task_error: -v,
                storage: v,
                ..LevelSample::default()
            }],
            q: vec![v; 6],
            ..Sample::default()
        }
    }

    #[test]
    fn trace_stays_bounded_and_keeps_the_peaks() {
        // Property: however many samples, a trace holds at most 2 × its
        // buckets points, keeps every extreme of every field, ends at the
        // last sample and stays in time order.
        let mut trace = Trace::with_buckets(100);
        let n = 1_000_003;
        for k in 0..n {
            // A slow sine with one spike up and one spike down.
            let v = match k {
                123_457 => 50.0,
                876_543 => -40.0,
                _ => (k as f64 * 1e-5).sin(),
            };
            trace.push(&sample(k, v));
        }
        let p = trace.points();
        assert!(p.len() <= 2 * 100 + 2, "{} points", p.len());
        assert!(trace.stride() >= n / 100 / 2);
        let max = p.iter().map(|s| s.storage).fold(f64::MIN, f64::max);
        let min = p.iter().map(|s| s.storage).fold(f64::MAX, f64::min);
        assert_eq!((max, min), (50.0, -40.0));
        let err_min = p
            .iter()
            .map(|s| s.levels[0].task_error)
            .fold(f64::MAX, f64::min);
        assert_eq!(err_min, -50.0);
        assert!(p.windows(2).all(|w| w[0].t <= w[1].t));
        assert_eq!(trace.last().expect("last").t, (n - 1) as f64 * 1e-3);
        // The decimated points carry no joint vectors; the last sample does.
        assert!(p.iter().all(|s| s.q.is_empty()));
        assert_eq!(trace.last().expect("last").q.len(), 6);
        // A short run is kept sample by sample.
        let mut short = Trace::default();
        for k in 0..500 {
            short.push(&sample(k, k as f64));
        }
        assert_eq!(short.points().len(), 500);
    }

    #[test]
    fn rising_intervals_stay_bounded() {
        // Property: a series rising and falling a million times gives at most
        // MAX_INTERVALS intervals that still cover every rise; a short series
        // gives exactly the intervals of the whole-run definition.
        let mut r = Rising::default();
        for k in 0..1_000_000 {
            r.push(k as f64 * 1e-3, 0, if k % 2 == 0 { 0.0 } else { 1.0 });
        }
        let iv = r.intervals();
        assert!(iv.len() <= MAX_INTERVALS, "{}", iv.len());
        assert!(iv.first().expect("first").0 <= 1e-9 && iv.last().expect("last").1 > 999.9);
        let samples: Vec<Sample> = [0.0, 1.0, 2.0, 1.0, 3.0]
            .iter()
            .enumerate()
            .map(|(k, &v)| sample(k, v))
            .collect();
        assert_eq!(
            rising_intervals(&samples, |s| s.storage),
            vec![(0.0, 0.002), (0.003, 0.004)]
        );
    }

    #[test]
    fn series_keeps_extremes() {
        // Property: reducing a line to LINE_POINTS keeps its extremes.
        let samples: Vec<Sample> = (0..50_000)
            .map(|k| sample(k, if k == 31_337 { 9.0 } else { 0.0 }))
            .collect();
        let s = series(&samples, |x| x.storage);
        assert!(s.len() <= LINE_POINTS + 2, "{}", s.len());
        assert!(s.iter().any(|p| p.1 == 9.0));
    }
}
