//! Workspace-level integration tests of phic (in `tests/tests/`).
//!
//! This crate has no library code of its own.
