//! Command-line side shared by the stage binaries and `canopy run` (included with `#[path]`
//! from `src/bin/*`, so printing stays out of the library).

#![allow(dead_code)]

pub mod canon;
pub mod ingest;
pub mod stages;
