use nalgebra::{SMatrix, SVector};

type V3 = SVector<f64, 3>;
use proptest::prelude::*;

use super::MomentumObserver;
use crate::error::{Field, Quantity, Site};
use crate::model::{planar_arm, rk4_step, RobotModel};
use crate::paper::planar_q0;
use crate::Error;

type V6 = SVector<f64, 6>;

/// A body whose mass matrix does not depend on `q` (so `C = 0`) under a
/// constant gravity torque: over a period with `τ` held, `p_k − p_{k−1} =
/// h (τ + τ_ext − g)` exactly, so the unfiltered observer must return
/// `τ_ext` to rounding.
struct Constant<const N: usize> {
    mass: SMatrix<f64, N, N>,
    gravity: SVector<f64, N>,
}

impl<const N: usize> RobotModel<f64, N> for Constant<N> {
    fn mass_matrix(&self, _: &SVector<f64, N>, out: &mut SMatrix<f64, N, N>) -> Result<(), Error> {
        *out = self.mass;
        Ok(())
    }
    fn coriolis_matrix(
        &self,
        _: &SVector<f64, N>,
        _: &SVector<f64, N>,
        out: &mut SMatrix<f64, N, N>,
    ) -> Result<(), Error> {
        *out = SMatrix::zeros();
        Ok(())
    }
    fn gravity(&self, _: &SVector<f64, N>, out: &mut SVector<f64, N>) -> Result<(), Error> {
        *out = self.gravity;
        Ok(())
    }
    fn potential_energy(&self, q: &SVector<f64, N>) -> Result<f64, Error> {
        Ok(self.gravity.dot(q))
    }
}

fn constant_body() -> Constant<3> {
    Constant {
        mass: SMatrix::<f64, 3, 3>::new(2.0, 0.3, 0.1, 0.3, 1.5, -0.2, 0.1, -0.2, 0.8),
        gravity: SVector::from([4.0, -1.0, 0.5]),
    }
}

/// The filter: on the constant body under a constant `τ_ext` switched on
/// at the first period, `r_k = (1 − e^{−k K_O h}) τ_ext` (the exact sampling of
/// `ṙ = K_O (τ_ext − r)`), and with `K_O = ∞` `r_k = τ_ext` from the first
/// period on.
#[test]
fn a_constant_external_torque_is_followed_with_the_filters_lag() {
    let body = constant_body();
    let h = 1e-3;
    let ext = SVector::from([1.5, -0.7, 0.2]);
    let held = SVector::from([3.0, 0.5, -1.0]);
    let qdd = body
        .mass
        .cholesky()
        .unwrap()
        .solve(&(held + ext - body.gravity));
    for gain in [50.0, 400.0, f64::INFINITY] {
        let mut obs = MomentumObserver::<f64, 3>::new(gain, 0.0, h).unwrap();
        let q = V3::zeros();
        let mut qd = SVector::from([0.1, -0.2, 0.3]);
        assert_eq!(*obs.update(&body, &q, &qd, &held).unwrap(), V3::zeros());
        for k in 1..=200 {
            qd += qdd * h;
            let r = *obs.update(&body, &q, &qd, &held).unwrap();
            let share = 1.0 - (-(k as f64) * gain * h).exp();
            let want = ext * share;
            assert!(
                (r - want).norm() <= 1e-9 * ext.norm(),
                "K_O {gain}, k {k}: r {r:?}, want {want:?}"
            );
        }
    }
}

/// The planar arm (gravity, Coriolis) moving fast under a held torque and a
/// constant external torque, integrated finely within each period: the
/// unfiltered estimate is the period's external torque up to the
/// trapezoidal rule's error in `β = Cᵀ q̇ − g`, which is second order in `h`
/// (halving `h` divides it by about 4). Using `C q̇` for `Cᵀ q̇`, or
/// forgetting `g` or the held torque, leaves an error that does not shrink
/// with `h`.
#[test]
fn on_the_planar_arm_the_estimate_is_second_order_in_the_period() {
    let model = planar_arm::<f64>().unwrap();
    let ext = V6::from([2.0, -1.0, 0.5, 0.8, -0.3, 0.1]);
    let worst = |h: f64| {
        let mut obs = MomentumObserver::<f64, 6>::new(f64::INFINITY, 0.0, h).unwrap();
        let mut q = planar_q0::<f64>();
        let mut qd = V6::from([1.5, -2.0, 1.0, 2.5, -1.5, 2.0]);
        let mut held = V6::zeros();
        obs.update(&model, &q, &qd, &held).unwrap();
        let mut worst: f64 = 0.0;
        let steps = (0.2 / h).round() as usize;
        for _ in 0..steps {
            // The firmware's torque for this period: gravity and a damper.
            let mut g = V6::zeros();
            model.gravity(&q, &mut g).unwrap();
            held = g - qd * 2.0;
            let sub = 20;
            for _ in 0..sub {
                rk4_step(&mut q, &mut qd, h / f64::from(sub), |_, q, qd| {
                    let mut a = V6::zeros();
                    model
                        .forward_dynamics(q, qd, &held, &ext, &mut a)
                        .map(|_| a)
                })
                .unwrap();
            }
            let r = obs.update(&model, &q, &qd, &held).unwrap();
            worst = worst.max((r - ext).norm());
        }
        worst
    };
    let (coarse, fine) = (worst(2e-3), worst(1e-3));
    assert!(coarse < 0.05 * ext.norm(), "h = 2 ms: error {coarse}");
    let ratio = coarse / fine;
    assert!(
        (3.0..5.5).contains(&ratio),
        "error {coarse} at 2 ms, {fine} at 1 ms: ratio {ratio}, second order gives 4"
    );
}

/// Invalid gains, dead bands and periods are typed errors; `K_O = ∞` is valid.
#[test]
fn gains_and_periods_are_validated() {
    let invalid = |field| {
        Err::<MomentumObserver<f64, 2>, _>(Error::InvalidParameter {
            site: Site::Observer,
            field,
        })
    };
    for gain in [0.0, -1.0, f64::NAN, f64::NEG_INFINITY] {
        assert_eq!(
            MomentumObserver::new(gain, 0.0, 1e-3),
            invalid(Field::ObserverGain)
        );
    }
    for th in [-1e-3, f64::NAN, f64::INFINITY] {
        assert_eq!(
            MomentumObserver::new(10.0, th, 1e-3),
            invalid(Field::ObserverThreshold)
        );
    }
    for h in [0.0, -1e-3, f64::NAN, f64::INFINITY] {
        assert_eq!(MomentumObserver::new(10.0, 0.0, h), invalid(Field::Period));
    }
    let o = MomentumObserver::<f64, 2>::new(f64::INFINITY, 0.0, 1e-3).unwrap();
    assert_eq!(o.gain(), f64::INFINITY);
    assert_eq!(o.period(), 1e-3);
}

/// Non-finite inputs are errors naming the input, and leave the observer as
/// it was; a reset forgets the last sample.
#[test]
fn bad_samples_leave_the_observer_unchanged() {
    let body = constant_body();
    let mut obs = MomentumObserver::<f64, 3>::new(100.0, 0.0, 1e-3).unwrap();
    let (q, held) = (V3::zeros(), SVector::from([1.0, 2.0, 3.0]));
    obs.update(&body, &q, &V3::zeros(), &held).unwrap();
    obs.update(&body, &q, &SVector::from([0.1, 0.0, 0.0]), &held)
        .unwrap();
    let before = obs.clone();
    let nan = SVector::from([0.0, f64::NAN, 0.0]);
    let inf = SVector::from([f64::INFINITY, 0.0, 0.0]);
    assert_eq!(
        obs.update(&body, &nan, &held, &held),
        Err(Error::NonFinite(Quantity::Position))
    );
    assert_eq!(
        obs.update(&body, &q, &inf, &held),
        Err(Error::NonFinite(Quantity::Velocity))
    );
    assert_eq!(
        obs.update(&body, &q, &q, &nan),
        Err(Error::NonFinite(Quantity::AppliedTorque))
    );
    // A velocity whose momentum overflows.
    let huge = SVector::from([1e308, 1e308, 0.0]);
    assert!(obs.update(&body, &q, &huge, &held).is_err());
    assert_eq!(obs, before);
    obs.reset();
    assert_eq!(*obs.estimate(), V3::zeros());
    assert_eq!(*obs.update(&body, &q, &held, &held).unwrap(), V3::zeros());
}

proptest! {
    /// On a random constant body (SPD mass matrix, gravity) with a random
    /// held torque, external torque and start velocity, the unfiltered
    /// observer returns the external torque of an exact momentum balance,
    /// and any finite gain a convex combination of the last estimate and it.
    #[test]
    fn the_estimate_is_the_periods_momentum_balance(
        a in prop::array::uniform9(-1.0f64..1.0),
        g in prop::array::uniform3(-10.0f64..10.0),
        tau in prop::array::uniform3(-10.0f64..10.0),
        ext in prop::array::uniform3(-10.0f64..10.0),
        v0 in prop::array::uniform3(-3.0f64..3.0),
        gain in 1.0f64..1e4,
        h in 1e-4f64..1e-2,
    ) {
        let a = SMatrix::<f64, 3, 3>::from_row_slice(&a);
        let body = Constant {
            mass: a * a.transpose() + SMatrix::identity() * 0.1,
            gravity: SVector::from(g),
        };
        let (tau, ext) = (SVector::from(tau), SVector::from(ext));
        let dqd = body.mass.cholesky().unwrap().solve(&((tau + ext - body.gravity) * h));
        let q = V3::zeros();
        let v0 = SVector::from(v0);
        let mut unfiltered = MomentumObserver::<f64, 3>::new(f64::INFINITY, 0.0, h).unwrap();
        let mut filtered = MomentumObserver::<f64, 3>::new(gain, 0.0, h).unwrap();
        for o in [&mut unfiltered, &mut filtered] {
            o.update(&body, &q, &v0, &tau).unwrap();
        }
        let r = *unfiltered.update(&body, &q, &(v0 + dqd), &tau).unwrap();
        let scale = (tau + ext - body.gravity).norm() + body.mass.norm() * v0.norm() / h;
        prop_assert!((r - ext).norm() <= 1e-12 * scale, "r {:?}, ext {:?}", r, ext);
        let rf = *filtered.update(&body, &q, &(v0 + dqd), &tau).unwrap();
        let want = ext * (1.0 - (-gain * h).exp());
        prop_assert!((rf - want).norm() <= 1e-12 * scale);
    }
}

proptest! {
    /// The dead band: what is booked of an estimate `r` is `r` shrunk
    /// towards 0 by `θ` per joint: 0 where `|r_j| ≤ θ`, the same sign and
    /// `|r_j| − θ` elsewhere (so never more than `r`, never further from it
    /// than `θ`); with `θ = 0` it is `r`.
    #[test]
    fn the_dead_band_shrinks_the_estimate_by_theta(
        ext in prop::array::uniform3(-5.0f64..5.0),
        th in 0.0f64..2.0,
    ) {
        let body = constant_body();
        let held = V3::from([3.0, 0.5, -1.0]);
        let ext = V3::from(ext);
        let dqd = body.mass.cholesky().unwrap().solve(&((held + ext - body.gravity) * 1e-3));
        let q = V3::zeros();
        let v0 = V3::from([0.1, -0.2, 0.3]);
        let mut o = MomentumObserver::<f64, 3>::new(f64::INFINITY, th, 1e-3).unwrap();
        o.update(&body, &q, &v0, &held).unwrap();
        let r = *o.update(&body, &q, &(v0 + dqd), &held).unwrap();
        let booked = o.external_torque();
        for j in 0..3 {
            if r[j].abs() <= th {
                prop_assert_eq!(booked[j], 0.0);
            } else {
                prop_assert!(booked[j] * r[j] > 0.0);
                prop_assert!((booked[j].abs() - (r[j].abs() - th)).abs() <= 1e-12 * r[j].abs());
            }
        }
        let mut open = MomentumObserver::<f64, 3>::new(f64::INFINITY, 0.0, 1e-3).unwrap();
        open.update(&body, &q, &v0, &held).unwrap();
        open.update(&body, &q, &(v0 + dqd), &held).unwrap();
        prop_assert_eq!(open.external_torque(), open.estimate());
    }
}

/// The energy balance on the planar arm (gravity, Coriolis) moving fast
/// under a held damper and an external torque that changes every 30
/// periods, integrated finely within each period: `W_bal` is the external
/// torque's work `τ_extᵀ Δq` of each period (the plant's energy theorem,
/// up to the integration), and what the observer passes on never claims
/// more work than that. With a slow filter (`K_O = 20/s`) the lagging
/// estimate claims more work than was done after every change, and that
/// excess is taken back (`unconfirmed > 0`); where nothing is taken back
/// the booked torque is the estimate beyond the dead band.
#[test]
fn the_balance_is_the_external_work_and_bounds_the_booked_work() {
    let model = planar_arm::<f64>().unwrap();
    let h = 1e-3;
    let mut obs = MomentumObserver::<f64, 6>::new(20.0, 0.01, h).unwrap();
    let mut q = planar_q0::<f64>();
    let mut qd = V6::from([1.5, -2.0, 1.0, 2.5, -1.5, 2.0]);
    let mut held = V6::zeros();
    obs.update(&model, &q, &qd, &held).unwrap();
    let (mut taken_back, mut worst_balance): (f64, f64) = (0.0, 0.0);
    for k in 0..300 {
        let ext = V6::from_fn(|j, _| if (k / 30 + j) % 2 == 0 { 1.5 } else { -1.0 });
        let mut g = V6::zeros();
        model.gravity(&q, &mut g).unwrap();
        held = g - qd * 0.5;
        let q0 = q;
        for _ in 0..20 {
            rk4_step(&mut q, &mut qd, h / 20.0, |_, q, qd| {
                let mut a = V6::zeros();
                model
                    .forward_dynamics(q, qd, &held, &ext, &mut a)
                    .map(|_| a)
            })
            .unwrap();
        }
        let r = *obs.update(&model, &q, &qd, &held).unwrap();
        let dq = q - q0;
        let work = ext.dot(&dq);
        worst_balance = worst_balance.max((obs.balance() - work).abs());
        let booked = obs.external_torque().dot(&dq);
        assert!(
            booked <= obs.balance() + 1e-12,
            "period {k}: booked {booked} J, balance {} J",
            obs.balance()
        );
        let band = r.map(|x| x.signum() * (x.abs() - 0.01).max(0.0));
        if obs.unconfirmed() > 0.0 {
            assert!((booked - obs.balance()).abs() <= 1e-12, "period {k}");
            assert!((band.dot(&dq) - obs.balance() - obs.unconfirmed()).abs() <= 1e-12);
        } else {
            assert!((obs.external_torque() - band).norm() <= 1e-12 * (1.0 + r.norm()));
        }
        taken_back = taken_back.max(obs.unconfirmed());
    }
    assert!(
        worst_balance <= 1e-9,
        "W_bal against τ_extᵀΔq: {worst_balance} J"
    );
    assert!(
        taken_back > 1e-4,
        "the lag claimed at most {taken_back} J too much"
    );
}

proptest! {
    /// The confirmation moves the estimate along `M Δq` only, by what its
    /// work exceeds the balance: afterwards its work is at most the
    /// balance, and the share of the motion of every part of an
    /// `M`-orthogonal split (`Q M⁻¹`-symmetric projectors `Q`, `I − Q`, as
    /// the levels' `Q_i`) falls or stays: no level is told of more external
    /// work than before.
    #[test]
    fn the_confirmation_only_takes_work_back(
        a in prop::array::uniform9(-1.0f64..1.0),
        jac in prop::array::uniform3(-1.0f64..1.0),
        tau in prop::array::uniform3(-10.0f64..10.0),
        dq in prop::array::uniform3(-0.01f64..0.01),
        balance in -0.1f64..0.1,
    ) {
        let a = SMatrix::<f64, 3, 3>::from_row_slice(&a);
        let mass = a * a.transpose() + SMatrix::identity() * 0.1;
        let (tau, dq) = (V3::from(tau), V3::from(dq));
        let (told, excess) = super::confirmed(tau, &dq, &mass, balance);
        let claimed = tau.dot(&dq);
        let scale = 1e-12 * (1.0 + claimed.abs() + balance.abs());
        if claimed <= balance {
            prop_assert_eq!(told, tau);
            prop_assert_eq!(excess, 0.0);
        } else {
            prop_assert!((excess - (claimed - balance)).abs() <= scale);
            prop_assert!((told.dot(&dq) - balance).abs() <= scale);
        }
        // Q = M⁻¹ Jᵀ (J M⁻¹ Jᵀ)⁻¹ J for a one-row J: M Q is symmetric.
        let j = nalgebra::RowVector3::from(jac);
        let minv = mass.try_inverse().unwrap();
        let lambda = 1.0 / (j * minv * j.transpose())[(0, 0)];
        let q_level = minv * j.transpose() * j * lambda;
        for part in [q_level, SMatrix::identity() - q_level] {
            let before = tau.dot(&(part * dq));
            let after = told.dot(&(part * dq));
            prop_assert!(after <= before + scale, "share {before} → {after}");
        }
    }
}

/// In `f32`, as a firmware runs it, the balance is a difference of energies
/// of the size of `|U|`: the planar arm of
/// [`the_balance_is_the_external_work_and_bounds_the_booked_work`], the
/// plant in `f64`, the observer fed the `f32` samples. Per period `W_bal`
/// is the external torque's work to within `8 ε₃₂ (|U| + T)` (measured:
/// 1.4e-5 J, 2.5 ε₃₂ (|U| + T) with `|U| + T` ≈ 48 J), and what it takes
/// back of the unfiltered estimate stays of that size (measured 1.2e-5 J
/// in a period, against the external torque's ≈ 3e-3 J).
#[test]
fn in_f32_the_balance_is_good_to_the_rounding_of_the_energy() {
    let model = planar_arm::<f64>().unwrap();
    let model32 = planar_arm::<f32>().unwrap();
    let h = 1e-3;
    let mut obs = MomentumObserver::<f32, 6>::new(f32::INFINITY, 0.0, h as f32).unwrap();
    let mut q = planar_q0::<f64>();
    let mut qd = V6::from([1.5, -2.0, 1.0, 2.5, -1.5, 2.0]);
    let to32 = |v: &V6| SVector::<f32, 6>::from_fn(|i, _| v[i] as f32);
    let mut held32 = SVector::<f32, 6>::zeros();
    obs.update(&model32, &to32(&q), &to32(&qd), &held32)
        .unwrap();
    let (mut worst, mut taken, mut scale): (f64, f64, f64) = (0.0, 0.0, 0.0);
    for k in 0..300 {
        let ext = V6::from_fn(|j, _| if (k / 30 + j) % 2 == 0 { 1.5 } else { -1.0 });
        let mut g = V6::zeros();
        model.gravity(&q, &mut g).unwrap();
        held32 = to32(&(g - qd * 0.5));
        let held = V6::from_fn(|i, _| f64::from(held32[i]));
        let q0 = q;
        for _ in 0..20 {
            rk4_step(&mut q, &mut qd, h / 20.0, |_, q, qd| {
                let mut a = V6::zeros();
                model
                    .forward_dynamics(q, qd, &held, &ext, &mut a)
                    .map(|_| a)
            })
            .unwrap();
        }
        obs.update(&model32, &to32(&q), &to32(&qd), &held32)
            .unwrap();
        let work = ext.dot(&(q - q0));
        worst = worst.max((f64::from(obs.balance()) - work).abs());
        taken = taken.max(f64::from(obs.unconfirmed()));
        let mut d = crate::model::Dynamics::default();
        model.dynamics(&q, &qd, &mut d).unwrap();
        scale = scale.max(d.potential.abs() + 0.5 * qd.dot(&(d.mass * qd)));
    }
    let bound = 8.0 * f64::from(f32::EPSILON) * scale;
    std::println!("f32: W_bal off by at most {worst:.3e} J, taken back {taken:.3e} J, ε₃₂(|U| + T) = {:.3e} J", f64::from(f32::EPSILON) * scale);
    assert!(worst <= bound, "W_bal off by {worst} J, bound {bound} J");
    assert!(taken <= bound, "taken back {taken} J, bound {bound} J");
}
