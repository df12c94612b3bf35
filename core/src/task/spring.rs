//! Task springs: true potentials `V_i(x_i, x_i^d) ≥ 0` and their gradients (docs/tasks.md §5).
//!
//! The task force of (6) is `F_i = −G − D_i ẋ_i` with `G` the gradient of
//! [`Spring::potential`]; the energy bookkeeping of the tanks relies on
//! `V̇ = Gᵀ ẋ` holding exactly along every motion, which the tests check by
//! finite differences.

use nalgebra::{Matrix3, SMatrix, SVector, UnitQuaternion, Vector3};

use crate::error::{Field, Site};
use crate::{Error, Real};

/// A potential on the coordinates of one task.
pub trait Spring<T: Real, const M: usize> {
    /// Potential `V(x, x_d) ≥ 0` (J) and its gradient `G` with `V̇ = Gᵀ ẋ`
    /// (`ẋ = J q̇`).
    ///
    /// For Euclidean coordinates `G = (∂V/∂x)ᵀ`; for poses it is the co-vector
    /// of (linear velocity, world angular velocity), i.e. the (force (N),
    /// torque (N·m)) exerted by the spring, with opposite sign.
    fn potential(&self, x: &SVector<T, M>, xd: &SVector<T, M>) -> (T, SVector<T, M>);

    /// Nominal stiffness matrix at zero error (used by the modal damping design).
    fn stiffness(&self) -> SMatrix<T, M, M>;

    /// Task error measure as a user reads it: `‖x − x_d‖` (Euclidean norm) for
    /// Euclidean springs; see each implementation for the others.
    fn error(&self, x: &SVector<T, M>, xd: &SVector<T, M>) -> T;

    /// Switching function of a spring whose law changes branch on a surface
    /// in task space: a value (in the units of `x`) that changes sign exactly
    /// where the branch changes, so that an integrator can locate the switch
    /// (an event) instead of stepping across it. `None` (the default) for
    /// springs that are smooth everywhere.
    ///
    /// At most one switching surface per spring: a spring with several
    /// (a [`StackSpring`] of two one-sided springs) reports the first.
    fn switching(&self, x: &SVector<T, M>, xd: &SVector<T, M>) -> Option<T> {
        let _ = (x, xd);
        None
    }
}

/// Bisection steps of [`give_up`] at most (its work per call is bounded).
const GIVE_UP_STEPS: usize = 32;

/// The spring of a tank level gives up `debt` \[J\] of its potential, to pay
/// what its tank cannot (docs/tanks.md §9, "An empty tank"): the deviated coordinate moves
/// along the straight line to the reference,
///
/// ```text
/// x̂' = x^d + s (x̂ − x^d),   s ∈ [0, 1] the largest found with V(x̂') ≤ V(x̂) − debt
/// ```
///
/// (`s = 0`, `x̂' = x^d`, where `V(x̂)` does not cover the debt). Moving `x̂`
/// does no work on the robot: the potential it removes is dissipated
/// virtual energy. For the quadratic springs (`V(s) = s² V(x̂)`: linear,
/// one-sided) `s = sqrt(1 − debt / V)` is tried first, then once more
/// corrected by the `V` it gave (rounding); otherwise at most
/// [`GIVE_UP_STEPS`] bisection steps on `[0, s]` keep the invariant
/// `V(x̂') ≤ V(x̂) − debt` (the spring may give up slightly more, never less
/// than it can). Assumes `V` grows along the line from `x^d` (true for the
/// convex springs of tank levels, which are Euclidean).
///
/// Returns `(x̂', V(x̂'), G(x̂'), V(x̂) − V(x̂'))`.
pub(crate) fn give_up<T, Sp, const M: usize>(
    spring: &Sp,
    xhat: &SVector<T, M>,
    xd: &SVector<T, M>,
    debt: T,
) -> (SVector<T, M>, T, SVector<T, M>, T)
where
    T: Real,
    Sp: Spring<T, M> + ?Sized,
{
    let zero = T::zero();
    let (v, g) = spring.potential(xhat, xd);
    if !(debt > zero && v > zero && v.is_finite()) {
        return (*xhat, v, g, zero);
    }
    let d = xhat - xd;
    let target = v - debt;
    let at = |s: T| xd + d * s;
    if target <= zero {
        let (v0, g0) = spring.potential(xd, xd);
        return (*xd, v0, g0, v - v0);
    }
    // Close enough: within the rounding of V below the target (a sum of
    // about M² products, of x − x^d formed from x = x^d + s d, which loses
    // the digits of |x^d| / |d|).
    let terms = nalgebra::convert::<f64, T>((M * M + 1) as f64);
    let cancel = (xd.amax() + d.amax()) / d.amax();
    let eight = nalgebra::convert::<f64, T>(8.0);
    let slack = eight * (terms + cancel) * T::default_epsilon() * v;
    let half = nalgebra::convert::<f64, T>(0.5);
    // Aim half the slack below the target: rounding then lands in the window.
    let aim = target - slack * half;
    // The bracket V(x^d + lo d) ≤ target < V(x^d + hi d), and V at lo.
    let (mut lo, mut hi) = (zero, T::one());
    let mut best = None;
    // Exact for V(s) = s² V; a second guess corrects the first for the
    // rounding of V (or a spring that is nearly quadratic).
    let below_one = T::one() - nalgebra::convert::<f64, T>(4.0) * T::default_epsilon();
    // (A debt below the rounding of V: the first step below s = 1.)
    let mut guess = (aim / v).sqrt().min(below_one);
    for step in 0..2 + GIVE_UP_STEPS {
        if !(guess > lo && guess < hi) {
            guess = (lo + hi) * half;
        }
        let (vs, gs) = spring.potential(&at(guess), xd);
        let quadratic = step < 2 && vs > zero;
        let next = if quadratic {
            guess * (aim / vs).sqrt()
        } else {
            zero
        };
        if vs <= target {
            lo = guess;
            best = Some((vs, gs));
            if vs >= target - slack {
                break;
            }
        } else {
            hi = guess;
        }
        // Past the two guesses (or without one): bisection.
        guess = if quadratic { next } else { (lo + hi) * half };
    }
    let (best_v, best_g) = best.unwrap_or_else(|| spring.potential(xd, xd));
    (at(lo), best_v, best_g, v - best_v)
}

fn invalid_stiffness() -> Error {
    Error::InvalidParameter {
        site: Site::Part,
        field: Field::Stiffness,
    }
}

/// Checks that `k` is finite, symmetric and positive definite
/// ([`crate::linalg::is_spd`]).
pub(crate) fn check_spd<T: Real, const M: usize>(k: &SMatrix<T, M, M>) -> bool {
    crate::linalg::is_spd(k)
}

/// Linear Euclidean spring `V = ½ x̃ᵀ K x̃`, `x̃ = x − x_d`, `G = K x̃`.
///
/// `K` symmetric positive definite, in N/m, N·m/rad (or mixed) as the task
/// coordinates require.
///
/// Table I: level 1 `LinearSpring::<f64, 2>::isotropic(20.0)` (N/m), levels 2–4
/// `LinearSpring::<f64, 1>::isotropic(10.0 / 40.0 / 50.0)`. Sect. V-B: level 2
/// `LinearSpring::diagonal(SVector::from([150.0, 400.0, 400.0]))` (N·m/rad),
/// level 3 `diagonal` of the torso values followed by fourteen 50 N·m/rad.
#[derive(Copy, Clone, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct LinearSpring<T: Real, const M: usize> {
    k: SMatrix<T, M, M>,
}

impl<T: Real, const M: usize> LinearSpring<T, M> {
    /// A spring with stiffness matrix `K` (symmetric positive definite, finite).
    ///
    /// Errors: `Error::InvalidParameter { site: Site::Part, field: Field::Stiffness }`.
    pub fn new(k: SMatrix<T, M, M>) -> Result<Self, Error> {
        if !check_spd(&k) {
            return Err(invalid_stiffness());
        }
        Ok(Self { k })
    }

    /// `K = k I` with `k > 0`.
    pub fn isotropic(k: T) -> Result<Self, Error> {
        Self::new(SMatrix::identity() * k)
    }

    /// `K = diag(k)` with every `k_j > 0`.
    pub fn diagonal(k: SVector<T, M>) -> Result<Self, Error> {
        Self::new(SMatrix::from_diagonal(&k))
    }
}

impl<T: Real, const M: usize> Spring<T, M> for LinearSpring<T, M> {
    fn potential(&self, x: &SVector<T, M>, xd: &SVector<T, M>) -> (T, SVector<T, M>) {
        let e = x - xd;
        let g = self.k * e;
        (e.dot(&g) * nalgebra::convert::<f64, T>(0.5), g)
    }

    fn stiffness(&self) -> SMatrix<T, M, M> {
        self.k
    }

    fn error(&self, x: &SVector<T, M>, xd: &SVector<T, M>) -> T {
        (x - xd).norm()
    }
}

/// One-sided spring (singularity avoidance), `M = 1`:
/// `V = ½ K (x − x_d)²` while `x < x_d`, else `0`; `G = K (x − x_d)` resp. `0`.
///
/// `V` is C¹ (value and gradient vanish at the switch `x = x_d`). The nominal
/// stiffness is `K`. Table I level 5 (manipulability `> 0.2`):
/// `UnilateralSpring::new(100.0)` with reference `x_d = 0.2`.
#[derive(Copy, Clone, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct UnilateralSpring<T: Real> {
    k: T,
}

impl<T: Real> UnilateralSpring<T> {
    /// Stiffness `K > 0` (finite): J per (unit of `x`)², e.g. J for the dimensionless manipulability.
    ///
    /// Errors: `Error::InvalidParameter { site: Site::Part, field: Field::Stiffness }`.
    pub fn new(k: T) -> Result<Self, Error> {
        if !(k.is_finite() && k > T::zero()) {
            return Err(invalid_stiffness());
        }
        Ok(Self { k })
    }
}

impl<T: Real> Spring<T, 1> for UnilateralSpring<T> {
    fn potential(&self, x: &SVector<T, 1>, xd: &SVector<T, 1>) -> (T, SVector<T, 1>) {
        let e = x[0] - xd[0];
        if e < T::zero() {
            (
                self.k * e * e * nalgebra::convert::<f64, T>(0.5),
                SVector::from([self.k * e]),
            )
        } else {
            (T::zero(), SVector::zeros())
        }
    }

    fn stiffness(&self) -> SMatrix<T, 1, 1> {
        SMatrix::from([[self.k]])
    }

    /// The violation `max(x_d − x, 0)`.
    fn error(&self, x: &SVector<T, 1>, xd: &SVector<T, 1>) -> T {
        (xd[0] - x[0]).max(T::zero())
    }

    /// The activation value `x − x_d` (units of `x`): the spring acts while
    /// it is negative, and `V`, `G` switch branch where it changes sign (C¹:
    /// `V` and `G` are continuous there, the stiffness jumps from `K` to 0).
    fn switching(&self, x: &SVector<T, 1>, xd: &SVector<T, 1>) -> Option<T> {
        Some(x[0] - xd[0])
    }
}

/// Spring on a pose `x = [p; φ]` (position (m); rotation vector `φ = log R`
/// (rad), as produced by [`crate::task::FramePose`]).
///
/// ```text
/// V = ½ Δpᵀ K_t Δp + k_r (1 − cos θ),     Δp = p − p_d,
/// 1 − cos θ = ½ tr(I − R_dᵀ R) = 2 ‖ε‖²,  θ = angle of R_dᵀ R ∈ [0, π],
/// G = [ K_t Δp ;  ½ k_r vee(R R_dᵀ − R_d Rᵀ) ] = [ K_t Δp ; k_r sin θ · u ]
///   = [ K_t Δp ;  2 k_r η ε ],
/// ```
///
/// `R = exp(φ)`, `R_d = exp(φ_d)`, `u` the world-frame axis of `R R_dᵀ`,
/// `(η, ε)` its unit quaternion `q q_d⁻¹` (the quaternion form is what is
/// evaluated: no cancellation at small angles, and independent of the sign
/// of the quaternion).
/// With `Ṙ = [ω]× R`: `d/dt ½ tr(I − R_dᵀ R) = −½ tr(R_dᵀ [ω]× R)
/// = ½ ωᵀ vee(R R_dᵀ − R_d Rᵀ)`, so `V̇ = Gᵀ (ṗ, ω)` exactly: `G` is the
/// co-vector of (linear, world angular) velocity, and `−G` the spring's
/// (force (N), torque (N·m)). Near `θ = 0`, `V ≈ ½ k_r θ²`: the nominal
/// stiffness is `diag(K_t, k_r I₃)`. `V` is smooth on SO(3); its only other
/// critical set is `θ = π` (maximum of the rotational part).
///
/// Sect. V-B per hand: `PoseSpring::isotropic(400.0, 20.0)`.
#[derive(Copy, Clone, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct PoseSpring<T: Real> {
    kt: Matrix3<T>,
    kr: T,
}

impl<T: Real> PoseSpring<T> {
    /// Translational stiffness `K_t` (3×3 SPD, N/m) and rotational `k_r > 0`
    /// (N·m/rad).
    ///
    /// Errors: `Error::InvalidParameter { site: Site::Part, field: Field::Stiffness }`.
    pub fn new(kt: Matrix3<T>, kr: T) -> Result<Self, Error> {
        if !(check_spd(&kt) && kr.is_finite() && kr > T::zero()) {
            return Err(invalid_stiffness());
        }
        Ok(Self { kt, kr })
    }

    /// `K_t = k_t I₃` (N/m), `k_r` (N·m/rad).
    pub fn isotropic(kt: T, kr: T) -> Result<Self, Error> {
        Self::new(Matrix3::identity() * kt, kr)
    }

    fn split(x: &SVector<T, 6>) -> (Vector3<T>, UnitQuaternion<T>) {
        (
            Vector3::new(x[0], x[1], x[2]),
            UnitQuaternion::from_scaled_axis(Vector3::new(x[3], x[4], x[5])),
        )
    }
}

impl<T: Real> Spring<T, 6> for PoseSpring<T> {
    fn potential(&self, x: &SVector<T, 6>, xd: &SVector<T, 6>) -> (T, SVector<T, 6>) {
        let half = nalgebra::convert::<f64, T>(0.5);
        let (p, r) = Self::split(x);
        let (pd, rd) = Self::split(xd);
        let dp = p - pd;
        let ft = self.kt * dp;
        // World-frame error quaternion q_e = q q_d⁻¹ = (η, ε) of R R_dᵀ:
        // 1 − cos θ = 2 ‖ε‖², sin θ · u = 2 η ε (both invariant under q_e → −q_e).
        let qe = r * rd.inverse();
        let eta = qe.scalar();
        let eps = qe.imag();
        let two = nalgebra::convert::<f64, T>(2.0);
        let vt = dp.dot(&ft) * half;
        let vr = two * self.kr * eps.norm_squared();
        let tr = eps * (two * self.kr * eta);
        (
            vt + vr,
            SVector::from_iterator(ft.iter().chain(tr.iter()).copied()),
        )
    }

    fn stiffness(&self) -> SMatrix<T, 6, 6> {
        let mut k = SMatrix::<T, 6, 6>::zeros();
        k.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.kt);
        k.fixed_view_mut::<3, 3>(3, 3)
            .copy_from(&(Matrix3::identity() * self.kr));
        k
    }

    /// `sqrt(‖Δp‖² + θ²)` (m and rad mixed), `θ` the angle of `R_dᵀ R`.
    fn error(&self, x: &SVector<T, 6>, xd: &SVector<T, 6>) -> T {
        let (p, r) = Self::split(x);
        let (pd, rd) = Self::split(xd);
        let th = (rd.inverse() * r).angle();
        ((p - pd).norm_squared() + th * th).sqrt()
    }
}

/// Spring of a [`Stack`](crate::task::Stack)ed task: `V = V_A + V_B`,
/// `G = [G_A; G_B]`, nominal stiffness `diag(K_A, K_B)`, error
/// `sqrt(e_A² + e_B²)`. `MA + MB == M` is checked at compile time.
///
/// Justin level 1: `StackSpring::<_, _, 6, 6>::new(left, right)` with two
/// `PoseSpring::isotropic(400.0, 20.0)`, used as `Spring<T, 12>`.
#[derive(Copy, Clone, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct StackSpring<A, B, const MA: usize, const MB: usize> {
    /// Spring on rows `0 .. MA`.
    pub a: A,
    /// Spring on rows `MA .. MA + MB`.
    pub b: B,
}

impl<A, B, const MA: usize, const MB: usize> StackSpring<A, B, MA, MB> {
    /// Stacks `a` (first `MA` coordinates) over `b` (last `MB`).
    pub fn new(a: A, b: B) -> Self {
        Self { a, b }
    }
}

fn head<T: Real, const M: usize, const K: usize>(x: &SVector<T, M>, off: usize) -> SVector<T, K> {
    SVector::from_fn(|i, _| x[off + i])
}

impl<T, A, B, const M: usize, const MA: usize, const MB: usize> Spring<T, M>
    for StackSpring<A, B, MA, MB>
where
    T: Real,
    A: Spring<T, MA>,
    B: Spring<T, MB>,
{
    fn potential(&self, x: &SVector<T, M>, xd: &SVector<T, M>) -> (T, SVector<T, M>) {
        const { assert!(MA + MB == M, "StackSpring: MA + MB must equal M") };
        let (va, ga) = self.a.potential(&head(x, 0), &head(xd, 0));
        let (vb, gb) = self.b.potential(&head(x, MA), &head(xd, MA));
        let g = SVector::from_iterator(ga.iter().chain(gb.iter()).copied());
        (va + vb, g)
    }

    fn stiffness(&self) -> SMatrix<T, M, M> {
        const { assert!(MA + MB == M, "StackSpring: MA + MB must equal M") };
        let mut k = SMatrix::<T, M, M>::zeros();
        let (ka, kb) = (self.a.stiffness(), self.b.stiffness());
        k.fixed_view_mut::<MA, MA>(0, 0).copy_from(&ka);
        k.fixed_view_mut::<MB, MB>(MA, MA).copy_from(&kb);
        k
    }

    fn error(&self, x: &SVector<T, M>, xd: &SVector<T, M>) -> T {
        const { assert!(MA + MB == M, "StackSpring: MA + MB must equal M") };
        let ea = self.a.error(&head(x, 0), &head(xd, 0));
        let eb = self.b.error(&head(x, MA), &head(xd, MA));
        (ea * ea + eb * eb).sqrt()
    }

    /// The switching function of `A`, else that of `B`.
    fn switching(&self, x: &SVector<T, M>, xd: &SVector<T, M>) -> Option<T> {
        const { assert!(MA + MB == M, "StackSpring: MA + MB must equal M") };
        self.a
            .switching(&head(x, 0), &head(xd, 0))
            .or_else(|| self.b.switching(&head(x, MA), &head(xd, MA)))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;
    use proptest::prelude::*;

    fn err() -> Error {
        invalid_stiffness()
    }

    #[test]
    fn table_one_and_justin_settings() {
        let l1 = LinearSpring::<f64, 2>::isotropic(20.0).unwrap();
        assert_eq!(l1.stiffness(), SMatrix::<f64, 2, 2>::identity() * 20.0);
        for k in [10.0, 40.0, 50.0] {
            LinearSpring::<f64, 1>::isotropic(k).unwrap();
        }
        let l5 = UnilateralSpring::<f64>::new(100.0).unwrap();
        let (v, g) = l5.potential(&SVector::from([0.1]), &SVector::from([0.2]));
        assert!((v - 0.5).abs() < 1e-12 && (g[0] + 10.0).abs() < 1e-12);
        let (v, g) = l5.potential(&SVector::from([1.89]), &SVector::from([0.2]));
        assert_eq!((v, g[0]), (0.0, 0.0));
        let hand = PoseSpring::isotropic(400.0, 20.0).unwrap();
        let both = StackSpring::<_, _, 6, 6>::new(hand, hand);
        let k: SMatrix<f64, 12, 12> = both.stiffness();
        assert_eq!(k[(0, 0)], 400.0);
        assert_eq!(k[(9, 9)], 20.0);
        assert_eq!(k[(0, 6)], 0.0);
        LinearSpring::diagonal(SVector::from([150.0, 400.0, 400.0])).unwrap();
        let mut k17 = SVector::<f64, 17>::repeat(50.0);
        k17[0] = 150.0;
        k17[1] = 400.0;
        k17[2] = 400.0;
        LinearSpring::diagonal(k17).unwrap();
        // f32 (firmware) uses the same code path.
        LinearSpring::<f32, 3>::diagonal(SVector::from([150.0, 400.0, 400.0])).unwrap();
    }

    #[test]
    fn constructor_errors() {
        let mut k = SMatrix::<f64, 2, 2>::identity();
        k[(1, 1)] = -1.0;
        assert_eq!(LinearSpring::new(k).unwrap_err(), err());
        k[(1, 1)] = 0.0;
        assert_eq!(LinearSpring::new(k).unwrap_err(), err());
        k[(1, 1)] = f64::NAN;
        assert_eq!(LinearSpring::new(k).unwrap_err(), err());
        let mut k = SMatrix::<f64, 2, 2>::identity();
        k[(0, 1)] = 0.5; // not symmetric
        assert_eq!(LinearSpring::new(k).unwrap_err(), err());
        k[(1, 0)] = 0.5;
        assert!(LinearSpring::new(k).is_ok());
        assert_eq!(LinearSpring::<f64, 3>::isotropic(0.0).unwrap_err(), err());
        assert_eq!(UnilateralSpring::new(0.0).unwrap_err(), err());
        assert_eq!(UnilateralSpring::new(f64::INFINITY).unwrap_err(), err());
        assert_eq!(UnilateralSpring::new(f64::NAN).unwrap_err(), err());
        assert_eq!(PoseSpring::isotropic(400.0, 0.0).unwrap_err(), err());
        assert_eq!(PoseSpring::isotropic(-1.0, 20.0).unwrap_err(), err());
        assert_eq!(PoseSpring::isotropic(1.0, f64::NAN).unwrap_err(), err());
    }

    #[test]
    fn unilateral_is_c1_at_switch() {
        let s = UnilateralSpring::<f64>::new(100.0).unwrap();
        let xd = SVector::from([0.2]);
        for h in [1e-3, 1e-6, 1e-9] {
            let (vl, gl) = s.potential(&SVector::from([0.2 - h]), &xd);
            let (vr, gr) = s.potential(&SVector::from([0.2 + h]), &xd);
            assert!(vl <= 50.0 * h * h * 1.0001 && vr == 0.0);
            assert!(gl[0].abs() <= 100.0 * h * 1.0001 && gr[0] == 0.0);
        }
        let (v, g) = s.potential(&xd, &xd);
        assert_eq!((v, g[0]), (0.0, 0.0));
        assert_eq!(s.error(&SVector::from([0.15]), &xd), 0.05000000000000002);
        assert_eq!(s.error(&SVector::from([0.5]), &xd), 0.0);
    }

    fn spd3() -> impl Strategy<Value = Matrix3<f64>> {
        proptest::array::uniform9(-1.0..1.0f64).prop_map(|a| {
            let a = Matrix3::from_row_slice(&a);
            a * a.transpose() + Matrix3::identity() * 0.5
        })
    }

    fn v6() -> impl Strategy<Value = SVector<f64, 6>> {
        proptest::array::uniform6(-1.8..1.8f64).prop_map(SVector::from)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn linear_gradient(x in v6(), xd in v6(), k in spd3()) {
            let s = StackSpring::<_, _, 3, 3>::new(
                LinearSpring::new(k).unwrap(),
                LinearSpring::<f64, 3>::diagonal(SVector::from([1.0, 2.0, 3.0])).unwrap(),
            );
            let (v, g) = s.potential(&x, &xd);
            prop_assert!(v >= 0.0);
            prop_assert_eq!(s.potential(&xd, &xd).0, 0.0);
            let h = 1e-6;
            for i in 0..6 {
                let mut xp = x;
                xp[i] += h;
                let mut xm = x;
                xm[i] -= h;
                let fd = (s.potential(&xp, &xd).0 - s.potential(&xm, &xd).0) / (2.0 * h);
                prop_assert!((fd - g[i]).abs() < 1e-6 * (1.0 + g[i].abs()));
            }
            let e: f64 = s.error(&x, &xd);
            prop_assert!((e - (x - xd).norm()).abs() < 1e-12);
        }

        #[test]
        fn unilateral_gradient(x in -1.0..1.0f64, xd in -1.0..1.0f64) {
            let s = UnilateralSpring::<f64>::new(100.0).unwrap();
            let (v, g) = s.potential(&SVector::from([x]), &SVector::from([xd]));
            prop_assert!(v >= 0.0);
            let h = 1e-7;
            let fd = (s.potential(&SVector::from([x + h]), &SVector::from([xd])).0
                - s.potential(&SVector::from([x - h]), &SVector::from([xd])).0) / (2.0 * h);
            prop_assert!((fd - g[0]).abs() < 1e-5);
        }

        /// `V̇ = Gᵀ (v, ω)` along `p(ε) = p + ε v`, `R(ε) = exp(ε ω) R`.
        #[test]
        fn pose_gradient(x in v6(), xd in v6(), tw in v6(), kt in spd3(), kr in 0.1..50.0f64) {
            let s = PoseSpring::new(kt, kr).unwrap();
            let (v, g) = s.potential(&x, &xd);
            prop_assert!(v >= 0.0);
            let (v0, g0) = s.potential(&xd, &xd);
            prop_assert!(v0.abs() < 1e-12 && g0.norm() < 1e-12);
            let moved = |eps: f64| {
                let r = Rotation3::new(Vector3::new(tw[3], tw[4], tw[5]) * eps)
                    * Rotation3::new(Vector3::new(x[3], x[4], x[5]));
                let phi = r.scaled_axis();
                SVector::from([
                    x[0] + eps * tw[0], x[1] + eps * tw[1], x[2] + eps * tw[2],
                    phi[0], phi[1], phi[2],
                ])
            };
            let h = 1e-6;
            let fd = (s.potential(&moved(h), &xd).0 - s.potential(&moved(-h), &xd).0) / (2.0 * h);
            prop_assert!((fd - g.dot(&tw)).abs() < 1e-5 * (1.0 + fd.abs()), "{} {}", fd, g.dot(&tw));
            // Rotational part: k_r (1 − cos θ), torque magnitude k_r sin θ.
            let rr = Rotation3::new(Vector3::new(x[3], x[4], x[5]));
            let rd = Rotation3::new(Vector3::new(xd[3], xd[4], xd[5]));
            let th = (rd.inverse() * rr).angle();
            let dp = Vector3::new(x[0] - xd[0], x[1] - xd[1], x[2] - xd[2]);
            let vt = 0.5 * dp.dot(&(kt * dp));
            prop_assert!((v - vt - kr * (1.0 - th.cos())).abs() < 1e-9 * (1.0 + v));
            let tq = Vector3::new(g[3], g[4], g[5]).norm();
            prop_assert!((tq - kr * th.sin()).abs() < 1e-9 * (1.0 + kr));
            let e: f64 = s.error(&x, &xd);
            prop_assert!((e - (dp.norm_squared() + th * th).sqrt()).abs() < 1e-9);
        }
    }

    #[test]
    fn pose_small_rotation_stiffness() {
        let s = PoseSpring::<f64>::isotropic(400.0, 20.0).unwrap();
        let xd = SVector::from([0.1, 0.2, 0.3, 0.4, -0.2, 0.1]);
        // Rotate by a small world rotation δ: G_rot ≈ k_r δ.
        let d = Vector3::new(1e-4, -2e-4, 3e-4);
        let r = Rotation3::new(d) * Rotation3::new(Vector3::new(0.4, -0.2, 0.1));
        let phi = r.scaled_axis();
        let x = SVector::from([0.1, 0.2, 0.3, phi[0], phi[1], phi[2]]);
        let (v, g) = s.potential(&x, &xd);
        assert!((v - 0.5 * 20.0 * d.norm_squared()).abs() < 1e-12);
        for i in 0..3 {
            assert!((g[3 + i] - 20.0 * d[i]).abs() < 1e-9);
        }
    }

    /// A convex spring that is not quadratic along a line (`V = ¼ k ‖x̃‖⁴`):
    /// `give_up` must bisect.
    struct Quartic(f64);

    impl Spring<f64, 2> for Quartic {
        fn potential(&self, x: &SVector<f64, 2>, xd: &SVector<f64, 2>) -> (f64, SVector<f64, 2>) {
            let e = x - xd;
            let n2 = e.norm_squared();
            (0.25 * self.0 * n2 * n2, e * (self.0 * n2))
        }
        fn stiffness(&self) -> SMatrix<f64, 2, 2> {
            SMatrix::zeros()
        }
        fn error(&self, x: &SVector<f64, 2>, xd: &SVector<f64, 2>) -> f64 {
            (x - xd).norm()
        }
    }

    /// `give_up`'s promises: `x̂'` on the segment from `x^d` to `x̂`, the
    /// potential fallen by at least the debt (`V' ≤ V − debt`), by at most
    /// a little more (`tight` relative, beyond the rounding of `V`),
    /// everything where the debt exceeds
    /// `V`, the returned `V'`, `G'` those at `x̂'`.
    fn check_give_up<const M: usize>(
        sp: &dyn Spring<f64, M>,
        xhat: SVector<f64, M>,
        xd: SVector<f64, M>,
        debt: f64,
        tight: f64,
    ) -> Result<(), TestCaseError> {
        let (v, _) = sp.potential(&xhat, &xd);
        let (x2, v2, g2, given) = give_up(sp, &xhat, &xd, debt);
        let (v_at, g_at) = sp.potential(&x2, &xd);
        prop_assert_eq!(v2, v_at);
        prop_assert_eq!(g2, g_at);
        prop_assert_eq!(given, v - v2);
        let d = xhat - xd;
        let s = if d.norm() > 0.0 {
            (x2 - xd).dot(&d) / d.norm_squared()
        } else {
            0.0
        };
        prop_assert!((-1e-15..=1.0).contains(&s), "s = {s}");
        prop_assert!(((x2 - xd) - d * s).norm() <= 1e-12 * (1.0 + d.norm()));
        if !(debt > 0.0 && v > 0.0) {
            // Nothing owed or nothing to give.
            prop_assert_eq!(x2, xhat);
            prop_assert_eq!(given, 0.0);
        } else if debt >= v {
            prop_assert_eq!(x2, xd);
            prop_assert_eq!(v2, 0.0);
        } else {
            prop_assert!(v2 <= v - debt, "V {v} debt {debt}: V' {v2}");
            // Rounding: V is a sum of about M² products of x − x^d, formed
            // from x = x^d + s d (losing the digits of |x^d| / |d|).
            let cancel = (xd.amax() + d.amax()) / d.amax();
            let rounding = 16.0 * ((M * M + 1) as f64 + cancel) * f64::EPSILON;
            prop_assert!(
                v2 >= v - debt - (tight + rounding) * v,
                "V {v} debt {debt}: V' {v2}"
            );
        }
        Ok(())
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]

        #[test]
        fn the_spring_gives_up_what_it_owes(
            x in v6(), xd in v6(), k in spd3(), frac in 0.0..1.2f64, tiny in 0u8..4,
        ) {
            let mut k6 = SMatrix::<f64, 6, 6>::identity();
            k6.fixed_view_mut::<3, 3>(0, 0).copy_from(&k);
            let lin = LinearSpring::new(k6).unwrap();
            let (v, _) = lin.potential(&x, &xd);
            // Debts from far below the rounding of V to beyond V.
            let debt = frac * v * [1.0, 1e-9, 1e-17, 1e-30][usize::from(tiny)];
            check_give_up(&lin, x, xd, debt, 1e-12)?;
            let uni = UnilateralSpring::new(k[(0, 0)]).unwrap();
            let (x1, xd1) = (SVector::from([x[0]]), SVector::from([xd[0]]));
            let (vu, _) = uni.potential(&x1, &xd1);
            check_give_up(&uni, x1, xd1, frac * vu, 1e-12)?;
            // 32 bisection steps: within 2⁻³¹ of the crossing in s.
            let q = Quartic(k[(0, 0)]);
            let (x2, xd2) = (SVector::from([x[0], x[1]]), SVector::from([xd[0], xd[1]]));
            let (vq, _) = q.potential(&x2, &xd2);
            check_give_up(&q, x2, xd2, frac * vq, 1e-8)?;
        }
    }

    #[test]
    fn a_spring_without_potential_or_debt_gives_nothing() {
        let uni = UnilateralSpring::new(100.0).unwrap();
        // Above the one-sided spring's reference: V = 0.
        let (x, xd) = (SVector::from([0.5]), SVector::from([0.2]));
        assert_eq!(give_up(&uni, &x, &xd, 1.0), (x, 0.0, SVector::zeros(), 0.0));
        let lin = LinearSpring::<f64, 1>::isotropic(10.0).unwrap();
        let (v, g) = lin.potential(&x, &xd);
        for debt in [0.0, -1.0, f64::NAN] {
            assert_eq!(give_up(&lin, &x, &xd, debt), (x, v, g, 0.0));
        }
    }
}
