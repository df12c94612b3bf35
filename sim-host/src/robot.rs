//! The user's robot: a URDF file and a hierarchy template from the TOML
//! (`phic-sim compare --robot FILE.urdf --config hierarchy.toml`), and the
//! URDF tools of the command line (`codegen`, `urdf --robot`, `dynamics
//! --robot`). See docs/robots.md.

use std::path::Path;

use anyhow::{anyhow, bail, Context, Result};
use phic_urdf::{Options, RobotParts};

/// Parses `--lock joint=value` arguments.
pub fn parse_locks(locks: &[String]) -> Result<Vec<(String, f64)>> {
    locks
        .iter()
        .map(|a| {
            let (name, value) = a
                .split_once('=')
                .ok_or_else(|| anyhow!("--lock expects joint=value, got `{a}`"))?;
            let v: f64 = value
                .trim()
                .parse()
                .map_err(|_| anyhow!("--lock {a}: `{}` is not a number", value.trim()))?;
            Ok((name.trim().to_string(), v))
        })
        .collect()
}

/// Reads a URDF file.
pub fn read_urdf(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).with_context(|| format!("cannot read URDF `{}`", path.display()))
}

/// Loads `path` with `options` (any joint count).
pub fn load_parts(path: &Path, options: &Options) -> Result<RobotParts> {
    let text = read_urdf(path)?;
    phic_urdf::load_parts(&text, options).map_err(|e| anyhow!("URDF `{}`: {e}", path.display()))
}

/// `codegen`: the Rust source of a URDF robot (see [`phic_urdf::codegen`]).
pub fn codegen(path: &Path, options: &Options, name: &str, out: Option<&Path>) -> Result<()> {
    let valid = name.chars().next().is_some_and(|c| c.is_ascii_uppercase())
        && name
            .chars()
            .all(|c| c.is_ascii_uppercase() || c.is_ascii_digit() || c == '_');
    if !valid {
        bail!("--name {name}: must be an upper-case Rust identifier (A-Z, 0-9, _), e.g. PANDA");
    }
    let parts = load_parts(path, options)?;
    let src = phic_urdf::codegen::rust_source(&parts, name);
    match out {
        Some(o) => {
            std::fs::write(o, &src).with_context(|| format!("cannot write `{}`", o.display()))?;
            eprintln!(
                "phic-sim: wrote {} ({} joints, {} frames)",
                o.display(),
                parts.bodies.len(),
                parts.frames.len()
            );
        }
        None => print!("{src}"),
    }
    Ok(())
}
