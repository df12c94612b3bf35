//! Pins the f64 law against values captured from the code (first before the
//! speed work of issue 15, then when `step` began compensating the hold of
//! `τ_μ` (docs/tanks.md §9), then when the spring of a level began paying
//! what its empty local tank cannot (docs/tanks.md §9, "An empty tank": the
//! local-tank records changed, the others are bit-identical), last when a
//! local-tank level in debt began damping itself (same section: the
//! local-tank records changed; seven Justin-like global-tank records moved
//! by ≤ 5e-16 relative, as a regeneration at the commit before shows too,
//! an earlier rounding-level change);
//! core/tests/data/speed_reference.txt): the torques of the
//! planar and Justin-like controllers (every policy, and the planar one with
//! a fade band that switches levels) over 40 deterministic steps each must
//! equal the stored ones within 1e-12 relative (per joint, relative to the
//! largest stored torque of that step), and the reported relative
//! conditioning `c_i` of every level the same.
//!
//! Regenerate (only for an intended change of the law) with
//! `PHIC_WRITE_REFERENCE=1 cargo test -p phic --release --test speed_reference`.

use nalgebra::SVector;
use phic::model::{justin, planar_arm};
use phic::paper::{self, Kind};

use phic::testing::Rng;

const STEPS: usize = 40;
const TOL: f64 = 1e-12;
const DATA: &str = include_str!("data/speed_reference.txt");
const PATH: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/data/speed_reference.txt"
);

const KINDS: [(Kind, &str); 3] = [
    (Kind::Classical, "classical"),
    (Kind::LocalTanks, "local"),
    (Kind::GlobalTank, "global"),
];

/// One step's record: a label, the torque and the conditioning per level
/// (`NaN` where a level reports none).
struct Record {
    label: String,
    torque: Vec<f64>,
    conditioning: Vec<f64>,
}

fn record<const N: usize>(label: String, out: &phic::controller::Output<f64, N>) -> Record {
    Record {
        label,
        torque: out.torque.iter().copied().collect(),
        conditioning: out
            .diagnostics
            .levels()
            .iter()
            .map(|l| l.conditioning.unwrap_or(f64::NAN))
            .collect(),
    }
}

fn compute() -> Vec<Record> {
    let mut all = Vec::new();
    let arm = planar_arm::<f64>().expect("arm");
    let fade = paper::PlanarParams {
        fade: Some([0.999, 0.9999]),
        ..paper::PlanarParams::default()
    };
    let planar_sets = [
        (paper::PlanarParams::default(), "planar"),
        (fade, "planar-fade"),
    ];
    for (params, name) in &planar_sets {
        for (kind, kname) in KINDS {
            if *name == "planar-fade" && kind == Kind::Classical {
                continue;
            }
            let mut rng = Rng::new(11);
            let mut ctl = paper::planar_controller::<f64>(params, kind, 1e-3).expect("ctl");
            let q0 = paper::planar_q0::<f64>();
            ctl.reset(&arm, &q0).expect("reset");
            let mut q = q0;
            for k in 0..STEPS {
                let qd = SVector::<f64, 6>::from_fn(|_, _| 2.0 * rng.uniform(-1.0, 1.0));
                q += qd * 1e-3 + SVector::from_fn(|_, _| 0.01 * rng.uniform(-1.0, 1.0));
                let out = ctl.step(&arm, &q, &qd).expect("step");
                all.push(record(format!("{name} {kname} {k}"), out));
            }
        }
    }
    let model = justin::<f64>().expect("justin");
    for (kind, kname) in KINDS {
        let mut rng = Rng::new(23);
        let q0 = paper::justin_q0::<f64>();
        let mut ctl = paper::justin_controller::<f64>(
            &paper::JustinParams::default(),
            kind,
            &model,
            &q0,
            1e-3,
        )
        .expect("ctl");
        ctl.reset(&model, &q0).expect("reset");
        let mut q = q0;
        for k in 0..STEPS {
            let qd = SVector::<f64, 17>::from_fn(|_, _| rng.uniform(-1.0, 1.0));
            q += qd * 1e-3 + SVector::from_fn(|_, _| 0.02 * rng.uniform(-1.0, 1.0));
            let out = ctl.step(&model, &q, &qd).expect("step");
            all.push(record(format!("justin {kname} {k}"), out));
        }
    }
    all
}

fn hex(v: &[f64]) -> String {
    v.iter()
        .map(|x| format!("{:016x}", x.to_bits()))
        .collect::<Vec<_>>()
        .join(" ")
}

fn parse(s: &str) -> Vec<f64> {
    s.split_whitespace()
        .map(|w| f64::from_bits(u64::from_str_radix(w, 16).expect("hex")))
        .collect()
}

/// `(label, torque, conditioning)` per stored line `label | τ | c`.
fn stored() -> Vec<(String, Vec<f64>, Vec<f64>)> {
    DATA.lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let mut parts = l.split('|');
            let label = parts.next().expect("label").trim().to_string();
            let t = parse(parts.next().expect("torque"));
            let c = parse(parts.next().expect("conditioning"));
            (label, t, c)
        })
        .collect()
}

#[test]
fn torques_and_conditioning_equal_the_reference() {
    let now = compute();
    if std::env::var_os("PHIC_WRITE_REFERENCE").is_some() {
        let text: String = now
            .iter()
            .map(|r| {
                format!(
                    "{} | {} | {}\n",
                    r.label,
                    hex(&r.torque),
                    hex(&r.conditioning)
                )
            })
            .collect();
        std::fs::write(PATH, text).expect("write reference");
        return;
    }
    let reference = stored();
    assert_eq!(now.len(), reference.len(), "number of records");
    let mut worst_t: f64 = 0.0;
    let mut worst_c: f64 = 0.0;
    for (r, (label, t, c)) in now.iter().zip(&reference) {
        assert_eq!(&r.label, label);
        let scale = t.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        assert!(scale > 0.0, "{label}: zero torque");
        for (a, b) in r.torque.iter().zip(t) {
            let rel = (a - b).abs() / scale;
            worst_t = worst_t.max(rel);
            assert!(rel <= TOL, "{label}: torque {a:e} vs {b:e} ({rel:e})");
        }
        assert_eq!(r.conditioning.len(), c.len(), "{label}");
        for (a, b) in r.conditioning.iter().zip(c) {
            if b.is_nan() {
                assert!(a.is_nan(), "{label}: conditioning {a:e} vs none");
                continue;
            }
            let rel = (a - b).abs() / b.abs();
            worst_c = worst_c.max(rel);
            assert!(rel <= TOL, "{label}: conditioning {a:e} vs {b:e} ({rel:e})");
        }
    }
    println!("worst relative torque deviation {worst_t:e}, conditioning {worst_c:e}");
}
