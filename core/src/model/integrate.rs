//! One step of the plant for simulation on the host and in reference
//! generators: the classical Runge–Kutta method on `q̈ = a(t, q, q̇)`.

use nalgebra::SVector;

use crate::Real;

/// One classical Runge–Kutta (RK4) step of the second-order system
/// `q̈ = a(t, q, q̇)` over `h` \[s\], in place:
///
/// ```text
/// a₁ = a(0, q, v)
/// a₂ = a(h/2, q + h/2 v,  v + h/2 a₁)
/// a₃ = a(h/2, q + h/2 v₂, v + h/2 a₂)      v₂ = v + h/2 a₁
/// a₄ = a(h,   q + h v₃,   v + h a₃)        v₃ = v + h/2 a₂,  v₄ = v + h a₃
/// q ← q + h/6 (v + 2 v₂ + 2 v₃ + v₄),   v ← v + h/6 (a₁ + 2 a₂ + 2 a₃ + a₄)
/// ```
///
/// `a` gets the time offset within the step (0, h/2, h/2, h), e.g. for a
/// torque held over the step (the sampled loop) or an external force that
/// varies within it. Its first error is returned and `(q, q̇)` are then
/// unchanged.
pub fn rk4_step<T: Real, E, const N: usize>(
    q: &mut SVector<T, N>,
    qd: &mut SVector<T, N>,
    h: T,
    mut a: impl FnMut(T, &SVector<T, N>, &SVector<T, N>) -> Result<SVector<T, N>, E>,
) -> Result<(), E> {
    let two = T::one() + T::one();
    let half = h / two;
    let sixth = h / nalgebra::convert::<f64, T>(6.0);
    let a1 = a(T::zero(), q, qd)?;
    let (q2, v2) = (*q + *qd * half, *qd + a1 * half);
    let a2 = a(half, &q2, &v2)?;
    let (q3, v3) = (*q + v2 * half, *qd + a2 * half);
    let a3 = a(half, &q3, &v3)?;
    let (q4, v4) = (*q + v3 * h, *qd + a3 * h);
    let a4 = a(h, &q4, &v4)?;
    *q += (*qd + v2 * two + v3 * two + v4) * sixth;
    *qd += (a1 + a2 * two + a3 * two + a4) * sixth;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// RK4 is exact to rounding for a cubic `q(t)` (constant jerk), and its
    /// one-step error on the harmonic oscillator `q̈ = −q` is at least
    /// `O(h⁵)` (halving `h` divides it by ≥ 2⁵; from rest the position error
    /// is in fact `O(h⁶)`).
    #[test]
    fn exact_on_cubics_and_fifth_order_on_the_oscillator() {
        let (mut q, mut v) = (SVector::<f64, 1>::new(0.0), SVector::<f64, 1>::new(0.0));
        // q(t) = t³: q̈ = 6t.
        let h = 0.1;
        let r: Result<(), ()> = rk4_step(&mut q, &mut v, h, |t, _, _| Ok(SVector::from([6.0 * t])));
        assert!(r.is_ok());
        assert!((q[0] - h * h * h).abs() < 1e-15 && (v[0] - 3.0 * h * h).abs() < 1e-15);
        let err = |h: f64| {
            let (mut q, mut v) = (SVector::<f64, 1>::new(1.0), SVector::<f64, 1>::new(0.0));
            let _: Result<(), ()> = rk4_step(&mut q, &mut v, h, |_, q, _| Ok(-q));
            (q[0] - h.cos()).abs()
        };
        let ratio = err(0.2) / err(0.1);
        assert!(ratio > 30.0, "error ratio {ratio} < 2⁵");
        // An error from the acceleration leaves the state as it was.
        let (mut q, mut v) = (SVector::<f64, 1>::new(1.0), SVector::<f64, 1>::new(2.0));
        assert_eq!(
            rk4_step(&mut q, &mut v, h, |t, _, _| if t > 0.0 {
                Err(7)
            } else {
                Ok(SVector::zeros())
            }),
            Err(7)
        );
        assert_eq!((q[0], v[0]), (1.0, 2.0));
    }
}
