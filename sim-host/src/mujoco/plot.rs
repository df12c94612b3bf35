//! Figures of the contact scenarios (PNG and SVG).

use std::path::Path;

use anyhow::Result;

use super::contact::{ContactRun, ContactScenario};

/// Writes the figures of a contact comparison into `dir`; returns the files.
pub fn plots(_cs: &ContactScenario, _runs: &[ContactRun], _dir: &Path) -> Result<Vec<String>> {
    anyhow::bail!("not written yet")
}
