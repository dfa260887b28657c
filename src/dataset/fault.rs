//! Deterministic crash points (issue 12 item 2): `CANOPY_FAULT=after:<point>[:<n>]` ends the
//! process right after the `n`-th time (1-based, default 1) it passes `<point>`, as a kill
//! would: `std::process::exit` runs no destructors, so temporary files and scratch folders
//! stay behind exactly as they do after `kill -9`. The exit status is [`FAULT_EXIT_CODE`].
//!
//! The points are every fsync and rename of a dataset write ([`super::atomic`]) and the steps
//! of finalize's swap ([`super::finalize`]). A test runs a stage binary at each `(point, n)`
//! until `n` passes the last occurrence (the run then completes: exit status 0), and checks
//! that the output is a complete dataset or has no `info.json` and that a re-run restores it
//! (`tests/it/crash_points.rs`).
//!
//! The variable is read once; without it a point costs one atomic load.

use std::sync::OnceLock;
use std::sync::atomic::{AtomicU64, Ordering};

/// The environment variable naming the crash point.
pub const FAULT_ENV: &str = "CANOPY_FAULT";

/// The exit status of a process stopped at a crash point.
pub const FAULT_EXIT_CODE: i32 = 86;

/// A temporary file's data is fsynced, not yet renamed into place.
pub const FILE_SYNCED: &str = "file-synced";
/// A temporary file is renamed into place, its directory not yet fsynced.
pub const FILE_RENAMED: &str = "file-renamed";
/// A directory's entries are fsynced.
pub const DIR_SYNCED: &str = "dir-synced";
/// Finalize's swap: the old `meta/` moved to the trash (or there was none).
pub const SWAP_META_OUT: &str = "swap-meta-out";
/// Finalize's swap: the old `data/` moved to the trash (or there was none).
pub const SWAP_DATA_OUT: &str = "swap-data-out";
/// Finalize's swap: the new `data/` moved into the dataset.
pub const SWAP_DATA_IN: &str = "swap-data-in";
/// Finalize's swap: the new `meta/` moved into the dataset.
pub const SWAP_META_IN: &str = "swap-meta-in";
/// Finalize's swap: the trash removed, the staging folder not yet.
pub const SWAP_TRASH_REMOVED: &str = "swap-trash-removed";

/// Every crash point, in the order a write passes them.
pub const POINTS: &[&str] = &[
    FILE_SYNCED,
    FILE_RENAMED,
    DIR_SYNCED,
    SWAP_META_OUT,
    SWAP_DATA_OUT,
    SWAP_DATA_IN,
    SWAP_META_IN,
    SWAP_TRASH_REMOVED,
];

/// A parsed `CANOPY_FAULT`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Fault {
    /// Index into [`POINTS`].
    pub point: usize,
    /// Stop at this occurrence (1-based).
    pub occurrence: u64,
}

/// Parses `after:<point>` or `after:<point>:<n>`.
pub fn parse(spec: &str) -> Result<Fault, String> {
    let bad = |why: &str| {
        format!(
            "{FAULT_ENV}=`{spec}`: {why} (expected `after:<point>[:<n>]`, n >= 1, point one of {})",
            POINTS.join(", ")
        )
    };
    let rest = spec
        .strip_prefix("after:")
        .ok_or_else(|| bad("no `after:`"))?;
    let (name, occurrence) = match rest.split_once(':') {
        Some((name, n)) => match n.parse::<u64>() {
            Ok(n) if n >= 1 => (name, n),
            _ => return Err(bad("bad occurrence")),
        },
        None => (rest, 1),
    };
    let point = POINTS
        .iter()
        .position(|p| *p == name)
        .ok_or_else(|| bad("unknown point"))?;
    Ok(Fault { point, occurrence })
}

/// The armed fault, if the variable is set and valid (read once).
fn armed() -> Option<Fault> {
    static ARMED: OnceLock<Option<Fault>> = OnceLock::new();
    *ARMED.get_or_init(|| std::env::var(FAULT_ENV).ok().and_then(|s| parse(&s).ok()))
}

/// Checks the variable (for a binary to refuse a misspelled point rather than run without it).
pub fn check_env() -> Result<(), String> {
    match std::env::var(FAULT_ENV) {
        Ok(s) => parse(&s).map(|_| ()),
        Err(_) => Ok(()),
    }
}

/// How often each point was passed.
static PASSED: [AtomicU64; POINTS.len()] = [const { AtomicU64::new(0) }; POINTS.len()];

/// Marks that the process has just passed `point` (one of [`POINTS`]); ends it here if this is
/// the armed occurrence.
pub fn point(name: &'static str) {
    let Some(fault) = armed() else { return };
    let Some(i) = POINTS.iter().position(|p| *p == name) else {
        return;
    };
    if i != fault.point {
        return;
    }
    let n = PASSED
        .get(i)
        .map_or(0, |c| c.fetch_add(1, Ordering::SeqCst) + 1);
    if n == fault.occurrence {
        std::process::exit(FAULT_EXIT_CODE);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse_and_bad_ones_say_why() {
        assert_eq!(
            parse("after:file-renamed").unwrap(),
            Fault {
                point: 1,
                occurrence: 1
            }
        );
        assert_eq!(
            parse("after:swap-meta-in:3").unwrap(),
            Fault {
                point: 6,
                occurrence: 3
            }
        );
        for bad in [
            "file-renamed",
            "after:nope",
            "after:dir-synced:0",
            "after:dir-synced:x",
        ] {
            let e = parse(bad).unwrap_err();
            assert!(e.contains(bad) && e.contains("swap-data-in"), "{e}");
        }
    }
}
