//! Plots (PNG and SVG).

use std::path::Path;

use anyhow::Result;

use crate::run::Run;
use crate::scenario::Scenario;

/// Writes the scenario's figures into `dir`; returns the written files.
pub fn plots(_sc: &Scenario, _runs: &[Run], _dir: &Path) -> Result<Vec<String>> {
    Ok(vec![])
}
