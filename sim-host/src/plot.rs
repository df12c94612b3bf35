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

use crate::run::{kind_name, Run};
use crate::scenario::Scenario;
use crate::sim::Sample;

/// Power above which an interval counts as "rising" in the shaded plots \[W\].
pub const RISE_POWER: f64 = 1e-3;

const FONT_PATHS: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
];

fn font() -> Result<()> {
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

const SHADE: RGBColor = RGBColor(255, 190, 190);

/// Time intervals where the series rises faster than [`RISE_POWER`].
pub fn rising_intervals(samples: &[Sample], value: impl Fn(&Sample) -> f64) -> Vec<(f64, f64)> {
    let mut out: Vec<(f64, f64)> = Vec::new();
    for w in samples.windows(2) {
        let dt = w[1].t - w[0].t;
        if w[1].segment == w[0].segment && value(&w[1]) - value(&w[0]) > RISE_POWER * dt {
            match out.last_mut() {
                Some(last) if (last.1 - w[0].t).abs() < 1e-9 => last.1 = w[1].t,
                _ => out.push((w[0].t, w[1].t)),
            }
        }
    }
    out
}

/// A line of a panel.
struct Line {
    name: String,
    color: RGBColor,
    points: Vec<(f64, f64)>,
}

fn series(samples: &[Sample], f: impl Fn(&Sample) -> f64) -> Vec<(f64, f64)> {
    let step = (samples.len() / 2000).max(1);
    samples
        .iter()
        .enumerate()
        .filter(|(k, _)| k % step == 0 || k + 1 == samples.len())
        .map(|(_, s)| (s.t, f(s)))
        .collect()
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
            if v.abs() >= 1e-3 || *v == 0.0 {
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
pub fn plots(sc: &Scenario, runs: &[Run], dir: &Path) -> Result<Vec<String>> {
    font()?;
    let mut files = Vec::new();
    match sc.scenario.as_str() {
        "planar" => planar(sc, runs, dir, &mut files)?,
        "justin" => justin(runs, dir, &mut files)?,
        other => bail!("no plots for scenario `{other}`"),
    }
    Ok(files)
}

fn label(run: &Run) -> &'static str {
    match kind_name(run.kind) {
        "classical" => "classical",
        "local" => "local tanks",
        _ => "global tank",
    }
}

fn planar(sc: &Scenario, runs: &[Run], dir: &Path, files: &mut Vec<String>) -> Result<()> {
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
                let shade = rising_intervals(&run.samples, |s| s.storage);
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
                panel(a, label(run), "S [J]", &lines, &shade, &[])?;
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
                        name: label(run).into(),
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
                    let shade = rising_intervals(&run.samples, |s| s.levels[lv].storage);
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

fn arm(sc: &Scenario, runs: &[Run], dir: &Path, files: &mut Vec<String>) -> Result<()> {
    let start = arm_points(&sc.q0)?;
    let mut configs = vec![("start (q0)".to_string(), color(4), start)];
    for (k, run) in runs.iter().enumerate() {
        if let Some(s) = run.samples.last() {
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
type Quantity = (&'static str, &'static str, Box<dyn Fn(&Sample) -> f64>);

fn justin(runs: &[Run], dir: &Path, files: &mut Vec<String>) -> Result<()> {
    let n = runs.len();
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
                let mut lines: Vec<Line> = (0..3)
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
                let shade = rising_intervals(&run.samples, |s| s.storage);
                panel(a, label(run), "[J]", &lines, &shade, &marks)?;
            }
        }
    );
    both!(dir, "fig8_deviations", (1000, 900), files, |root| {
        let area = title_area(&root, "Fig. 8 — deviations and level-3 task error")?;
        let cells = area.split_evenly((3, 1));
        let quantity: [Quantity; 3] = [
            (
                "‖x̂_2 − x_2‖ (torso)",
                "[rad]",
                Box::new(|s: &Sample| s.levels[1].deviation),
            ),
            (
                "‖x̂_3 − x_3‖ (posture)",
                "[rad]",
                Box::new(|s: &Sample| s.levels[2].deviation),
            ),
            (
                "level-3 task error ‖x_3 − x_3^d‖",
                "[rad]",
                Box::new(|s: &Sample| s.levels[2].task_error),
            ),
        ];
        for (cell, (title, unit, f)) in cells.iter().zip(quantity.iter()) {
            let lines: Vec<Line> = runs
                .iter()
                .enumerate()
                .map(|(k, run)| Line {
                    name: label(run).into(),
                    color: color(k),
                    points: series(&run.samples, f),
                })
                .collect();
            panel(cell, title, unit, &lines, &[], &marks)?;
        }
    });
    Ok(())
}
