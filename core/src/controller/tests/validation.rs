//! Parameter validation: errors name the level and the field.

use super::*;

type Tcp = TaskLevel<f64, 6, 2, FramePosition<2>, LinearSpring<f64, 2>>;
type J1 = TaskLevel<f64, 6, 1, JointTask<f64, 6, 1>, LinearSpring<f64, 1>>;
type J6 = TaskLevel<f64, 6, 6, JointTask<f64, 6, 6>, LinearSpring<f64, 6>>;

fn tank() -> TankParams<f64> {
    TankParams::new(0.3, 0.03, 0.3, 0.0).expect("tank")
}

/// `level` with a local tank under [`Policy::LocalTanks`] (the only policy
/// that accepts one).
fn tanked<const M: usize, Tk, Sp: crate::task::Spring<f64, M>>(
    level: TaskLevel<f64, 6, M, Tk, Sp>,
    policy: &Policy<f64>,
) -> TaskLevel<f64, 6, M, Tk, Sp> {
    if matches!(policy, Policy::LocalTanks) {
        level.with_tank(tank())
    } else {
        level
    }
}

fn tcp() -> Tcp {
    TaskLevel::new(
        FramePosition::<2>::new(TCP, [0, 1]).expect("task"),
        LinearSpring::isotropic(20.0).expect("k"),
        Damping::isotropic(8.0).expect("d"),
        SVector::from([1.6, 1.8]),
    )
}

/// A `q_2` level without drift gain or tank.
fn j1_bare() -> J1 {
    TaskLevel::new(
        JointTask::select([1]).expect("task"),
        LinearSpring::isotropic(40.0).expect("k"),
        Damping::isotropic(0.8).expect("d"),
        SVector::from([-0.55]),
    )
}

fn j1(policy: &Policy<f64>) -> J1 {
    tanked(j1_bare().with_drift_gain(SMatrix::from([[10.0]])), policy)
}

fn j6_bare() -> J6 {
    TaskLevel::new(
        JointTask::identity(),
        LinearSpring::isotropic(5.0).expect("k"),
        Damping::isotropic(1.0).expect("d"),
        paper::planar_q0(),
    )
}

fn j6(policy: &Policy<f64>) -> J6 {
    tanked(
        j6_bare().with_drift_gain(SMatrix::identity() * 10.0),
        policy,
    )
}

fn build<L>(levels: L, policy: Policy<f64>) -> Result<(), Error>
where
    L: crate::controller::ControlLevels<f64, PlanarModelF, 6>,
{
    Controller::<f64, PlanarModelF, L, 6>::new(levels, policy, H).map(|_| ())
}

fn invalid(level: u8, field: Field) -> Result<(), Error> {
    Err(Error::InvalidParameter {
        site: Site::Level(level),
        field,
    })
}

#[test]
fn parameter_errors_name_level_and_field() {
    let global = Policy::GlobalTank(tank());
    let local = Policy::LocalTanks;
    // A well-formed three-level controller builds under every policy.
    for p in [Policy::Classical, local, global] {
        assert_eq!(build((tcp(), j1(&p), j6(&p)), p), Ok(()));
    }
    // Period.
    for h in [0.0, -1e-3, f64::NAN, f64::INFINITY] {
        for kind in KINDS {
            let r = paper::planar_controller::<f64>(&paper::PlanarParams::default(), kind, h);
            let period = Err(Error::InvalidParameter {
                site: Site::Controller,
                field: Field::Period,
            });
            assert_eq!(r.map(|_| ()), period, "h = {h}");
        }
    }
    // Missing drift gain on a tank level, named by level.
    let no_drift = j6_bare().with_tank(tank());
    assert_eq!(
        build((tcp(), j1(&local), no_drift), local),
        invalid(3, Field::DriftGain)
    );
    assert_eq!(
        build((tcp(), j1_bare(), j6(&global)), global),
        invalid(2, Field::DriftGain)
    );
    // ... not needed by the classical law.
    assert_eq!(
        build((tcp(), j1_bare(), j6_bare()), Policy::Classical),
        Ok(())
    );
    // Missing local tank.
    let no_tank = j1_bare().with_drift_gain(SMatrix::from([[10.0]]));
    assert_eq!(
        build((tcp(), no_tank.clone(), j6(&local)), local),
        invalid(2, Field::LocalTank)
    );
    assert_eq!(build((tcp(), no_tank, j6(&global)), global), Ok(()));
    // A tank on level 1 without a fade band, under any policy.
    for p in [Policy::Classical, local, global] {
        assert_eq!(
            build((tcp().with_tank(tank()), j1(&p), j6(&p)), p),
            invalid(1, Field::LocalTank)
        );
    }
    // A fadeable level 1 is a tank level (docs/singularities.md §2, "Level
    // 1"): its drift gain under both tank policies, its own tank under
    // local tanks; the classical law needs neither.
    let fading = || tcp().with_fade(0.01, 0.05);
    let kp = || SMatrix::<f64, 2, 2>::identity() * 10.0;
    for p in [local, global] {
        assert_eq!(
            build((tanked(fading(), &p), j1(&p), j6(&p)), p),
            invalid(1, Field::DriftGain)
        );
        assert_eq!(
            build(
                (tanked(fading().with_drift_gain(kp()), &p), j1(&p), j6(&p)),
                p
            ),
            Ok(())
        );
    }
    assert_eq!(
        build(
            (fading().with_drift_gain(kp()), j1(&local), j6(&local)),
            local
        ),
        invalid(1, Field::LocalTank)
    );
    assert_eq!(
        build(
            (
                fading().with_drift_gain(kp()).with_tank(tank()),
                j1(&global),
                j6(&global)
            ),
            global
        ),
        invalid(1, Field::LocalTank)
    );
    assert_eq!(
        build((fading(), j1_bare(), j6_bare()), Policy::Classical),
        Ok(())
    );
    // The last level never fades (it takes what is left).
    assert_eq!(
        build((tcp(), j1(&local), j6(&local).with_fade(0.01, 0.05)), local),
        invalid(3, Field::Fade)
    );
    // A local tank under a policy that would not use it is refused, not
    // silently dropped (issue: API traps).
    for p in [Policy::Classical, global] {
        assert_eq!(
            build((tcp(), j1(&local), j6(&p)), p),
            invalid(2, Field::LocalTank)
        );
    }
    // Drift gain not SPD: negative, asymmetric, NaN.
    let mut asym = SMatrix::<f64, 6, 6>::identity() * 10.0;
    asym[(0, 1)] = 3.0;
    for kp in [
        SMatrix::<f64, 6, 6>::identity() * -1.0,
        asym,
        SMatrix::<f64, 6, 6>::identity() * f64::NAN,
        SMatrix::<f64, 6, 6>::zeros(),
    ] {
        let l3 = j6_bare().with_drift_gain(kp);
        assert_eq!(
            build((tcp(), j1(&local), tanked(l3.clone(), &local)), local),
            invalid(3, Field::DriftGain)
        );
        assert_eq!(
            build((tcp(), j1(&global), l3), global),
            invalid(3, Field::DriftGain)
        );
    }
    // Non-finite reference.
    let mut bad = j1(&Policy::Classical);
    bad.params.reference = SVector::from([f64::NAN]);
    assert_eq!(
        build((tcp(), bad, j6(&Policy::Classical)), Policy::Classical),
        invalid(2, Field::Reference)
    );
    let l1 = TaskLevel::new(
        FramePosition::<2>::new(TCP, [0, 1]).expect("task"),
        LinearSpring::isotropic(20.0).expect("k"),
        Damping::isotropic(8.0).expect("d"),
        SVector::from([1.6, f64::INFINITY]),
    );
    assert_eq!(
        build((l1, j1(&local), j6(&local)), local),
        invalid(1, Field::Reference)
    );
    // A pose task (SO(3), not Euclidean) on a tank level.
    let pose = |p: &Policy<f64>| {
        tanked(
            TaskLevel::new(
                FramePose::new(TCP),
                PoseSpring::isotropic(100.0, 10.0).expect("k"),
                Damping::isotropic(1.0).expect("d"),
                SVector::<f64, 6>::zeros(),
            )
            .with_drift_gain(SMatrix::identity() * 10.0),
            p,
        )
    };
    assert_eq!(
        build((tcp(), pose(&local), j6(&local)), local),
        Err(Error::TankOnManifold { level: 2 })
    );
    assert_eq!(
        build((tcp(), pose(&global), j6(&global)), global),
        Err(Error::TankOnManifold { level: 2 })
    );
    let classical = Policy::Classical;
    assert_eq!(
        build((tcp(), pose(&classical), j6(&classical)), classical),
        Ok(())
    );
    // Manipulability (no J̇) above the last level, and as the last level.
    let manip = |p: &Policy<f64>| {
        tanked(
            TaskLevel::new(
                Manipulability::<2>::new(TCP, [0, 1]).expect("task"),
                UnilateralSpring::new(100.0).expect("k"),
                Damping::isotropic(2.0).expect("d"),
                SVector::from([0.2]),
            )
            .with_drift_gain(SMatrix::from([[10.0]])),
            p,
        )
    };
    for p in [Policy::Classical, local, global] {
        assert_eq!(
            build((tcp(), manip(&p), j6(&p)), p),
            Err(Error::MissingJacobianDerivative { level: 2 })
        );
        assert_eq!(
            build((tcp(), j1(&p), manip(&p), j6(&p)), p),
            Err(Error::MissingJacobianDerivative { level: 3 })
        );
    }
    // Last level: fine (the Table I set-up itself).
    for p in [Policy::Classical, local, global] {
        assert_eq!(build((tcp(), j1(&p), j6(&p), manip(&p)), p), Ok(()));
    }
}

/// `set_reference` rejects non-finite values, names the level, keeps the old one.
#[test]
fn set_reference_rejects_non_finite() {
    let mut ctl = planar(Kind::LocalTanks);
    let old = *ctl.levels().2.reference();
    assert_eq!(
        ctl.levels_mut().2.set_reference(SVector::from([f64::NAN])),
        invalid(3, Field::Reference)
    );
    assert_eq!(*ctl.levels().2.reference(), old);
}
