//! Figures of the contact scenarios (PNG and SVG, the style of
//! [`crate::plot`]).
//!
//! - `energy`: the contact (and applied) force, `S(t) − S(0)`, the
//!   environment's work `W_env(t)`, `generated(t) = S(t) − S(0) − W_env(t)`
//!   and the tank energies, the three controllers over each other;
//! - `scene`: the arm at the start (grey) and, with local tanks, at the
//!   instant of the largest contact or applied force (blue), the wall, and
//!   the force on the robot as an arrow.

use std::path::Path;

use anyhow::{anyhow, Result};
use nalgebra::{Isometry3, SVector};
use plotters::coord::Shift;
use plotters::prelude::*;

use super::contact::{ContactRun, ContactSample, ContactScenario, Robot, HAND_RADIUS};
use phic::paper::Kind;

fn err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow!("plotting failed: {e:?}")
}

fn color(kind: Kind) -> RGBColor {
    match kind {
        Kind::Classical => RGBColor(200, 30, 30),
        Kind::LocalTanks => RGBColor(30, 90, 200),
        _ => RGBColor(20, 150, 60),
    }
}

type Series = (String, RGBColor, Vec<(f64, f64)>);

fn panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    title: &str,
    ylabel: &str,
    lines: &[Series],
    marks: &[f64],
) -> Result<()> {
    let t1 = lines
        .iter()
        .flat_map(|l| l.2.last().map(|p| p.0))
        .fold(1e-9, f64::max);
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for p in lines.iter().flat_map(|l| l.2.iter()) {
        if p.1.is_finite() {
            lo = lo.min(p.1);
            hi = hi.max(p.1);
        }
    }
    if !lo.is_finite() {
        (lo, hi) = (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.06).max(1e-9);
    let (lo, hi) = (lo - pad, hi + pad);
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 17))
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..t1, lo..hi)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("t [s]")
        .y_desc(ylabel)
        .label_style(("sans-serif", 13))
        .axis_desc_style(("sans-serif", 14))
        .light_line_style(WHITE.mix(0.0))
        .draw()
        .map_err(err)?;
    for &m in marks {
        chart
            .draw_series(LineSeries::new(vec![(m, lo), (m, hi)], BLACK.mix(0.4)))
            .map_err(err)?;
    }
    if lo < 0.0 && hi > 0.0 {
        chart
            .draw_series(LineSeries::new(
                vec![(0.0, 0.0), (t1, 0.0)],
                BLACK.mix(0.25),
            ))
            .map_err(err)?;
    }
    let n = lines.len();
    for (k, (name, c, pts)) in lines.iter().enumerate() {
        let c = *c;
        let w = (n - k + 1).max(2) as u32;
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(w)))
            .map_err(err)?
            .label(name.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .label_font(("sans-serif", 13))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.5))
        .draw()
        .map_err(err)?;
    Ok(())
}

fn series(run: &ContactRun, f: impl Fn(&ContactSample) -> f64) -> Vec<(f64, f64)> {
    let every = (run.samples.len() / 1500).max(1);
    run.samples
        .iter()
        .step_by(every)
        .map(|x| (x.t, f(x)))
        .collect()
}

fn marks(cs: &ContactScenario) -> Vec<f64> {
    let mut m = Vec::new();
    if let Some(t) = cs.wall.and_then(|w| w.removed_at) {
        m.push(t);
    }
    if let Some(p) = cs.push {
        m.extend([p.on, p.off]);
    }
    m
}

fn energy<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    cs: &ContactScenario,
    runs: &[ContactRun],
) -> Result<()> {
    root.fill(&WHITE).map_err(err)?;
    let root = root
        .titled(
            &format!("{} on MuJoCo: {}", cs.name, cs.about),
            ("sans-serif", 16),
        )
        .map_err(err)?;
    let areas = root.split_evenly((5, 1));
    let m = marks(cs);
    let by = |f: &dyn Fn(&ContactSample) -> f64| -> Vec<Series> {
        runs.iter()
            .map(|r| (r.kind.name().to_string(), color(r.kind), series(r, f)))
            .collect()
    };
    let force = if cs.push.is_some() {
        (
            "applied force |F| plus contact force [N]",
            by(&|x| x.contact_force + x.applied_force),
        )
    } else {
        ("contact normal force [N]", by(&|x| x.contact_force))
    };
    let tanks: Vec<Series> = runs
        .iter()
        .filter(|r| r.kind != Kind::Classical)
        .map(|r| {
            (
                r.kind.name().to_string(),
                color(r.kind),
                series(r, |x| x.tanks),
            )
        })
        .collect();
    let panels: [(&str, &str, Vec<Series>); 5] = [
        ("force on the robot", force.0, force.1),
        (
            "storage change S(t) − S(0)",
            "J",
            by(&|x| x.storage - first_storage(x)),
        ),
        (
            "energy the environment put in, W_env(t) = ∫ q̇ᵀτ_ext dt",
            "J",
            by(&|x| x.work.env()),
        ),
        (
            "generated(t) = S(t) − S(0) − W_env(t)  (passive: ≤ 0)",
            "J",
            by(&|x| x.generated),
        ),
        ("tank energy (local: sum of the levels' tanks)", "J", tanks),
    ];
    for (area, (title, unit, lines)) in areas.iter().zip(panels.iter()) {
        panel(area, title, unit, lines, &m)?;
    }
    Ok(())
}

/// `S(0)` of the run a sample belongs to (the sample's own run: `generated
/// + W_env = S − S(0)`).
fn first_storage(x: &ContactSample) -> f64 {
    x.storage - x.generated - x.work.env()
}

/// Points of the arm (base, body origins, hand) at `q`, world frame (m).
fn arm_points(robot: Robot, q: &[f64]) -> Result<Vec<[f64; 3]>> {
    fn points<const N: usize, const F: usize>(
        model: &crate::sim::Tree<N, F>,
        q: &[f64],
    ) -> Result<Vec<[f64; 3]>> {
        use phic::model::FrameKinematics;
        let q = SVector::<f64, N>::from_iterator(q.iter().copied());
        let mut poses = [Isometry3::identity(); N];
        model
            .body_poses(&q, &mut poses)
            .map_err(|e| anyhow!("{e}"))?;
        let mut p = vec![[0.0; 3]];
        p.extend(
            poses
                .iter()
                .map(|x| -> [f64; 3] { x.translation.vector.into() }),
        );
        let hand = model
            .frame_pose(phic::model::FrameId(0), &q)
            .map_err(|e| anyhow!("{e}"))?;
        p.push(hand.translation.vector.into());
        Ok(p)
    }
    match robot {
        Robot::Panda => {
            let m = crate::sim::Tree::<7, 2>::new(crate::run::panda_desc()?)
                .map_err(|e| anyhow!("{e}"))?;
            points(&m, q)
        }
        Robot::Planar => {
            let m = crate::sim::Tree::<6, 1>::new(&phic::model::PLANAR_ARM)
                .map_err(|e| anyhow!("{e}"))?;
            points(&m, q)
        }
    }
}

fn scene<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    cs: &ContactScenario,
    runs: &[ContactRun],
) -> Result<()> {
    root.fill(&WHITE).map_err(err)?;
    let run = runs
        .iter()
        .find(|r| r.kind == Kind::LocalTanks)
        .or(runs.first())
        .ok_or_else(|| anyhow!("no run"))?;
    // The instant shown: the middle of the push, just before the wall is
    // taken away, the largest force of an impact, else the middle of the run.
    let end = run.samples.last().map_or(0.0, |x| x.t);
    let shown = match (cs.push, cs.wall.and_then(|w| w.removed_at)) {
        (Some(p), _) => Some(0.5 * (p.on + p.off)),
        (None, Some(t)) => Some(t - 0.05),
        (None, None) if cs.name.contains("impact") => None,
        (None, None) => Some(0.5 * end),
    };
    let at = match shown {
        Some(t) => run
            .samples
            .iter()
            .min_by(|a, b| (a.t - t).abs().total_cmp(&(b.t - t).abs())),
        None => run.samples.iter().max_by(|a, b| {
            (a.contact_force + a.applied_force).total_cmp(&(b.contact_force + b.applied_force))
        }),
    };
    let (first, at) = match (run.samples.first(), at) {
        (Some(f), Some(a)) => (f, a),
        _ => return Ok(()),
    };
    // The view: horizontal axis along the wall normal or the push, vertical
    // axis up (z for the Panda, y for the planar arm).
    let (up, along) = match cs.robot {
        Robot::Planar => (1, 0),
        Robot::Panda => {
            let dir = cs.push.map(|p| p.force).unwrap_or([1.0, 0.0, 0.0]);
            let a = if dir[1].abs() > dir[0].abs() { 1 } else { 0 };
            (2, cs.wall.map_or(a, |w| w.axis))
        }
    };
    let names = ["x", "y", "z"];
    let p0 = arm_points(cs.robot, &first.q)?;
    let p1 = arm_points(cs.robot, &at.q)?;
    let (mut lo_h, mut hi_h, mut lo_v, mut hi_v) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for p in p0.iter().chain(&p1) {
        lo_h = lo_h.min(p[along]);
        hi_h = hi_h.max(p[along]);
        lo_v = lo_v.min(p[up]);
        hi_v = hi_v.max(p[up]);
    }
    let span = (hi_h - lo_h).max(hi_v - lo_v) * 0.6 + 0.15;
    let (ch, cv) = (0.5 * (lo_h + hi_h), 0.5 * (lo_v + hi_v));
    let title = format!(
        "{}: start (grey) and t = {:.3} s (local tanks), force {:.1} N",
        cs.name,
        at.t,
        at.contact_force + at.applied_force
    );
    let mut chart = ChartBuilder::on(root)
        .caption(title, ("sans-serif", 17))
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(50)
        .build_cartesian_2d((ch - span)..(ch + span), (cv - span)..(cv + span))
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc(format!("{} [m]", names[along]))
        .y_desc(format!("{} [m]", names[up]))
        .light_line_style(WHITE.mix(0.0))
        .draw()
        .map_err(err)?;
    // The wall (where it was at the start: 0.1 m thick, 1 m wide, centred
    // on the hand's start, see `contact::geometry`).
    if let Some(w) = cs.wall {
        let hand0 = first.hand;
        let face = hand0[w.axis] + w.sign * w.face;
        let back = face + w.sign * 0.1;
        if w.axis == along {
            chart
                .draw_series([Rectangle::new(
                    [
                        (face.min(back), hand0[up] - 0.5),
                        (face.max(back), hand0[up] + 0.5),
                    ],
                    RGBColor(150, 150, 150).mix(0.5).filled(),
                )])
                .map_err(err)?;
        }
    }
    let proj = |p: &[f64; 3]| (p[along], p[up]);
    for (pts, c, w) in [
        (&p0, RGBColor(160, 160, 160), 3),
        (&p1, RGBColor(30, 90, 200), 4),
    ] {
        chart
            .draw_series(LineSeries::new(pts.iter().map(proj), c.stroke_width(w)))
            .map_err(err)?;
        chart
            .draw_series(pts.iter().map(|p| Circle::new(proj(p), 3, c.filled())))
            .map_err(err)?;
    }
    let hand = proj(&at.hand);
    chart
        .draw_series([Circle::new(hand, 6, RGBColor(30, 90, 200))])
        .map_err(err)?;
    // The force on the robot.
    let scale = 0.25 * span / (at.contact_force + at.applied_force).max(1e-9);
    let (origin, f) = if let (Some(p), true) = (cs.push, at.applied_force > 0.0) {
        let i = match cs.robot {
            Robot::Panda => crate::run::panda_desc()?
                .bodies
                .iter()
                .position(|b| b.name == p.body),
            Robot::Planar => phic::model::PLANAR_ARM
                .bodies
                .iter()
                .position(|b| b.name == p.body),
        };
        let o = i.and_then(|i| p1.get(i + 1)).copied().unwrap_or(at.hand);
        (o, [p.force[along] * scale, p.force[up] * scale])
    } else if let Some(w) = cs.wall {
        let mut o = at.hand;
        o[w.axis] += w.sign * HAND_RADIUS;
        let n = -w.sign * at.contact_force * scale;
        let mut f = [0.0, 0.0];
        if w.axis == along {
            f[0] = n;
        } else if w.axis == up {
            f[1] = n;
        }
        (o, f)
    } else {
        (at.hand, [0.0, 0.0])
    };
    let (ox, oy) = proj(&origin);
    let tip = (ox + f[0], oy + f[1]);
    let red = RGBColor(200, 30, 30);
    chart
        .draw_series(LineSeries::new(vec![(ox, oy), tip], red.stroke_width(4)))
        .map_err(err)?;
    let len = (f[0] * f[0] + f[1] * f[1]).sqrt();
    if len > 0.0 {
        let (ux, uy) = (f[0] / len, f[1] / len);
        let head = 0.25 * len.min(0.1 * span / 0.25);
        let a = (
            tip.0 - head * (ux - 0.5 * uy),
            tip.1 - head * (uy + 0.5 * ux),
        );
        let b = (
            tip.0 - head * (ux + 0.5 * uy),
            tip.1 - head * (uy - 0.5 * ux),
        );
        chart
            .draw_series([Polygon::new(vec![tip, a, b], red.filled())])
            .map_err(err)?;
    }
    Ok(())
}

/// Writes `<dir>/energy.{png,svg}` and `<dir>/scene.{png,svg}`; returns the files.
pub fn plots(cs: &ContactScenario, runs: &[ContactRun], dir: &Path) -> Result<Vec<String>> {
    crate::plot::font()?;
    let mut files = Vec::new();
    for (name, size) in [("energy", (1100u32, 1500u32)), ("scene", (800, 800))] {
        let png = dir.join(format!("{name}.png"));
        let svg = dir.join(format!("{name}.svg"));
        {
            let root = BitMapBackend::new(&png, size).into_drawing_area();
            if name == "energy" {
                energy(&root, cs, runs)?;
            } else {
                scene(&root, cs, runs)?;
            }
            root.present().map_err(err)?;
        }
        {
            let root = SVGBackend::new(&svg, size).into_drawing_area();
            if name == "energy" {
                energy(&root, cs, runs)?;
            } else {
                scene(&root, cs, runs)?;
            }
            root.present().map_err(err)?;
        }
        files.push(png.display().to_string());
        files.push(svg.display().to_string());
    }
    Ok(files)
}
