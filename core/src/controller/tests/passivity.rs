//! Passivity (24) per level and in total on random states and parameters.

use super::*;

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, .. ProptestConfig::default() })]

    /// (24) with local tanks, every level, planar set-up.
    #[test]
    fn passivity_local_tanks_planar(seed in any::<u64>()) {
        let r = planar_balance(seed, Kind::LocalTanks);
        prop_assume!(r.is_some());
        let (terms, _) = r.expect("some");
        check_local(&terms)?;
    }

    /// (24) with local tanks, every level, Justin-like set-up.
    #[test]
    fn passivity_local_tanks_justin(seed in any::<u64>()) {
        let r = justin_balance(seed, Kind::LocalTanks);
        prop_assume!(r.is_some());
        let (terms, _) = r.expect("some");
        check_local(&terms)?;
    }

    /// The global-tank counterpart on the levels `i ≥ 2` together.
    #[test]
    fn passivity_global_tank(seed in any::<u64>()) {
        let r = planar_balance(seed, Kind::GlobalTank);
        prop_assume!(r.is_some());
        let (terms, eg) = r.expect("some");
        check_global(&terms, eg)?;
        let r = justin_balance(seed, Kind::GlobalTank);
        prop_assume!(r.is_some());
        let (terms, eg) = r.expect("some");
        check_global(&terms, eg)?;
    }
}

/// The check above can fail: the classical law violates (24) on some level
/// at some states of a fixed random set (planar and Justin).
#[test]
fn classical_law_violates_level_passivity() {
    let violated = |terms: &[(f64, f64, f64)]| {
        terms
            .iter()
            .any(|&(v, p, e)| v + e + p > 1e-3 + tol(&[v, e, p]))
    };
    let planar_hits = (0..100u64)
        .filter_map(|s| planar_balance(s, Kind::Classical))
        .filter(|(t, _)| violated(t))
        .count();
    let justin_hits = (0..40u64)
        .filter_map(|s| justin_balance(s, Kind::Classical))
        .filter(|(t, _)| violated(t))
        .count();
    assert!(planar_hits > 0, "no classical violation found (planar)");
    assert!(justin_hits > 0, "no classical violation found (Justin)");
    // And the tank controllers are passive at exactly those states.
    for s in 0..100u64 {
        if let Some((t, _)) = planar_balance(s, Kind::LocalTanks) {
            assert!(!violated(&t), "local tanks violate (24) at seed {s}");
        }
    }
}
