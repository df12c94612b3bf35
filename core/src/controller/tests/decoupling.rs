//! Decoupling in closed loop: a lower level never disturbs a higher one.

use super::*;

/// For a level above the last, with `q̈` from the rigid-body model under the
/// controller's torque: `(‖Λ_i v̇_i + μ_ii v_i − F_i‖, scale, v̇_i)`, where
/// `v̇_i = J̄_i q̈ + J̄̇_i q̇` and `μ_ii = Z_i C Z_iᵀ − Λ_i J̄̇_i Z_iᵀ`.
fn decoupling<const N: usize, const M: usize, Tk, Sp>(
    lvl: &TaskLevel<f64, N, M, Tk, Sp>,
    c: &SMatrix<f64, N, N>,
    qd: &SVector<f64, N>,
    qdd: &SVector<f64, N>,
) -> (f64, f64, Vec<f64>)
where
    Sp: Spring<f64, M>,
{
    let h = lvl.hierarchy();
    let lambda = h.lambda().expect("level above the last");
    let zt = h.zt().expect("level above the last");
    let vdot = h.jbar() * qdd + h.jbar_dot() * qd;
    let mu = zt.transpose() * c * zt - lambda * h.jbar_dot() * zt;
    let a = lambda * vdot;
    let b = mu * h.kappa();
    let res = (a + b - lvl.force()).norm();
    let scale = a.norm() + b.norm() + lvl.force().norm();
    (res, scale, vdot.iter().copied().collect())
}

macro_rules! above_last {
    ($ctl:expr, $qd:expr, $qdd:expr; $($i:tt),+) => {
        vec![$(decoupling(&$ctl.levels().$i, &$ctl.dynamics().coriolis, $qd, $qdd)),+]
    };
}

/// Changes reference, stiffness and damping of planar level `k` (1-based, ≥ 2).
fn planar_perturb(ctl: &mut PlanarCtl, k: usize, rng: &mut Rng) {
    let l = ctl.levels_mut();
    let dr = SVector::from([rng.sym(0.5)]);
    let s = 0.5 + 3.0 * rng.unit();
    match k {
        2 => {
            l.1.set_reference(l.1.reference() + dr).expect("ref");
            l.1.set_spring(LinearSpring::isotropic(10.0 * s).expect("k"));
            l.1.set_damping(Damping::isotropic(0.7 * s).expect("d"));
        }
        3 => {
            l.2.set_reference(l.2.reference() + dr).expect("ref");
            l.2.set_spring(LinearSpring::isotropic(40.0 * s).expect("k"));
            l.2.set_damping(Damping::isotropic(0.8 * s).expect("d"));
        }
        4 => {
            l.3.set_reference(l.3.reference() + dr).expect("ref");
            l.3.set_spring(LinearSpring::isotropic(50.0 * s).expect("k"));
            l.3.set_damping(Damping::isotropic(3.0 * s).expect("d"));
        }
        _ => {
            l.4.set_reference(l.4.reference() + dr * 0.2).expect("ref");
            l.4.set_spring(UnilateralSpring::new(100.0 * s).expect("k"));
            l.4.set_damping(Damping::isotropic(2.0 * s).expect("d"));
        }
    }
}

fn justin_perturb(ctl: &mut JustinCtl, k: usize, rng: &mut Rng) {
    let l = ctl.levels_mut();
    let zeta = 0.2 + rng.unit();
    if k == 2 {
        let dr = SVector::<f64, 3>::from_fn(|_, _| rng.sym(0.3));
        let kk = SVector::<f64, 3>::from_fn(|_, _| 50.0 + 500.0 * rng.unit());
        l.1.set_reference(l.1.reference() + dr).expect("ref");
        l.1.set_spring(LinearSpring::diagonal(kk).expect("k"));
        l.1.set_damping(Damping::modal(zeta).expect("zeta"));
    } else {
        let dr = SVector::<f64, 17>::from_fn(|_, _| rng.sym(0.3));
        let kk = SVector::<f64, 17>::from_fn(|_, _| 10.0 + 300.0 * rng.unit());
        l.2.set_reference(l.2.reference() + dr).expect("ref");
        l.2.set_spring(LinearSpring::diagonal(kk).expect("k"));
        l.2.set_damping(Damping::modal(zeta).expect("zeta"));
    }
}

fn check_decoupled(d: &[(f64, f64, Vec<f64>)]) -> Result<(), TestCaseError> {
    for (i, (res, scale, _)) in d.iter().enumerate() {
        prop_assert!(
            *res <= 1e-8 * (1.0 + scale),
            "level {}: Λv̇ + μ_ii v − F = {res} (scale {scale})",
            i + 1
        );
    }
    Ok(())
}

/// Levels `1 … k−1` must not see a change of level `k` — except, when the
/// global tank sits exactly on `E^min` (`shared_switch`), the tank levels
/// `2 … k−1`: there the continuous law is the Filippov sliding solution, whose
/// one clutch `β_eq = −Σp0/Σp1` for all levels `i ≥ 2` depends on every
/// level's flow (crate::tank), so only level 1 is checked.
fn check_unchanged(
    a: &[(f64, f64, Vec<f64>)],
    b: &[(f64, f64, Vec<f64>)],
    k: usize,
    shared_switch: bool,
) -> Result<(), TestCaseError> {
    let upto = if shared_switch { 1 } else { k - 1 };
    for i in 0..upto.min(k - 1).min(a.len()) {
        let (va, vb) = (&a[i].2, &b[i].2);
        let norm = va.iter().map(|x| x * x).sum::<f64>().sqrt();
        let diff = va
            .iter()
            .zip(vb)
            .map(|(x, y)| (x - y) * (x - y))
            .sum::<f64>()
            .sqrt();
        prop_assert!(
            diff <= 1e-8 * (1.0 + norm),
            "changing level {k} changed v̇ of level {} by {diff} (‖v̇‖ {norm})",
            i + 1
        );
    }
    Ok(())
}

/// The global tank holds exactly `E^min` (the Filippov sliding set).
fn on_global_switch<Mdl, L, const N: usize>(ctl: &Controller<f64, Mdl, L, N>) -> bool
where
    Mdl: crate::model::RobotModel<f64, N> + ?Sized,
    L: crate::controller::ControlLevels<f64, Mdl, N>,
{
    ctl.global_tank()
        .is_some_and(|g| g.energy() == g.params().e_min())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 32, .. ProptestConfig::default() })]

    /// Closed loop with the planar rigid-body model, all policies: every level
    /// above the last obeys `Λ_i v̇_i + μ_ii v_i = F_i`, and changing a lower
    /// level's reference and gains leaves every higher level's `v̇_i` unchanged
    /// (level 1 only where the global tank slides on `E^min`: [`check_unchanged`]).
    #[test]
    fn decoupling_planar(seed in any::<u64>()) {
        let model = planar_model();
        let zero = SVector::<f64, 6>::zeros();
        for kind in KINDS {
            let mut rng = Rng::new(seed);
            let mut ctl = planar(kind);
            let (q, qd) = planar_random(&mut rng, &model, &mut ctl, kind, 1.5);
            let Ok(o) = ctl.evaluate(&model, &q, &qd) else { continue };
            let mut qdd = SVector::zeros();
            model.forward_dynamics(&q, &qd, &o.torque, &zero, &mut qdd).expect("fd");
            let base = above_last!(ctl, &qd, &qdd; 0, 1, 2, 3);
            check_decoupled(&base)?;
            for k in 2..=5 {
                let mut other = ctl.clone();
                planar_perturb(&mut other, k, &mut rng);
                let tau = other.evaluate(&model, &q, &qd).expect("evaluate").torque;
                let mut qdd = SVector::zeros();
            model.forward_dynamics(&q, &qd, &tau, &zero, &mut qdd).expect("fd");
                let d = above_last!(other, &qd, &qdd; 0, 1, 2, 3);
                check_decoupled(&d)?;
                check_unchanged(&base, &d, k, on_global_switch(&ctl))?;
            }
        }
    }

    /// The same on the Justin-like model (17 joints, over-full last level).
    #[test]
    fn decoupling_justin(seed in any::<u64>()) {
        let model = justin_model();
        let zero = SVector::<f64, 17>::zeros();
        for kind in KINDS {
            let mut rng = Rng::new(seed);
            let mut ctl = justin(kind, &model);
            let (q, qd) = justin_random(&mut rng, &model, &mut ctl, kind, 1.0);
            let Ok(o) = ctl.evaluate(&model, &q, &qd) else { continue };
            let mut qdd = SVector::zeros();
            model.forward_dynamics(&q, &qd, &o.torque, &zero, &mut qdd).expect("fd");
            let base = above_last!(ctl, &qd, &qdd; 0, 1);
            check_decoupled(&base)?;
            for k in 2..=3 {
                let mut other = ctl.clone();
                justin_perturb(&mut other, k, &mut rng);
                let tau = other.evaluate(&model, &q, &qd).expect("evaluate").torque;
                let mut qdd = SVector::zeros();
            model.forward_dynamics(&q, &qd, &tau, &zero, &mut qdd).expect("fd");
                let d = above_last!(other, &qd, &qdd; 0, 1);
                check_decoupled(&d)?;
                check_unchanged(&base, &d, k, on_global_switch(&ctl))?;
            }
        }
    }
}
