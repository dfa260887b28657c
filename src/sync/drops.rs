//! Per-reason drop counts for the ingest summary.

use super::track::Miss;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// A depth frame that no tick took (a newer frame in the same tick window, or a duplicate stamp):
/// not a dropped tick, but reported beside them.
pub const REASON_SUPERSEDED: &str = "superseded depth frame";
/// An episode's last kept frame: no next state to make its action from.
pub const REASON_LAST_FRAME: &str = "last frame (no next state)";

/// The stable reason name for a stream missing at a frame: `"no ee pose"`,
/// `"stale gripper (>100 ms)"`. `stream` is a short lower-case name ("ee pose", "gripper",
/// "target pose", "tf"); the max age is printed in ms as the pipeline file gives it.
pub fn miss_reason(stream: &str, miss: &Miss, max_age_ns: i64) -> String {
    match miss {
        Miss::NoSample => format!("no {stream}"),
        Miss::Stale { .. } => format!("stale {stream} (>{} ms)", max_age_ns as f64 / 1e6),
    }
}

/// How many ticks (or frames) were dropped, per reason, with one example message per reason
/// where the reason has detail worth showing (the first TF failure's full text, say). Iterates
/// and serializes in name order (a JSON object `{reason: count}`; examples are not serialized),
/// so summaries are deterministic.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct DropCounts {
    counts: BTreeMap<String, u64>,
    #[serde(skip)]
    examples: BTreeMap<String, String>,
}

impl DropCounts {
    pub fn new() -> Self {
        Self::default()
    }

    /// Counts one drop for `reason`.
    pub fn add(&mut self, reason: &str) {
        self.add_n(reason, 1);
    }

    /// Counts one drop for `reason` and keeps `example` if the reason has none yet (the text is
    /// made only then).
    pub fn add_with_example(&mut self, reason: &str, example: impl FnOnce() -> String) {
        self.add(reason);
        if !self.examples.contains_key(reason) {
            self.examples.insert(reason.to_owned(), example());
        }
    }

    /// Counts `n` drops for `reason` (`n = 0` still lists the reason, with 0).
    pub fn add_n(&mut self, reason: &str, n: u64) {
        let c = self.counts.entry(reason.to_owned()).or_insert(0);
        *c = c.saturating_add(n);
    }

    /// Adds every count of `other` (e.g. one bag's counts into the run's); an example is kept
    /// from the first that has one.
    pub fn merge(&mut self, other: &DropCounts) {
        for (reason, n) in other.iter() {
            self.add_n(reason, n);
        }
        for (reason, e) in &other.examples {
            if !self.examples.contains_key(reason) {
                self.examples.insert(reason.clone(), e.clone());
            }
        }
    }

    /// The count for one reason (0 if never added).
    pub fn get(&self, reason: &str) -> u64 {
        self.counts.get(reason).copied().unwrap_or(0)
    }

    /// The example message kept for `reason`, if any.
    pub fn example(&self, reason: &str) -> Option<&str> {
        self.examples.get(reason).map(String::as_str)
    }

    /// Sum over all reasons.
    pub fn total(&self) -> u64 {
        self.counts.values().fold(0u64, |a, &b| a.saturating_add(b))
    }

    pub fn is_empty(&self) -> bool {
        self.counts.is_empty()
    }

    /// `(reason, count)` in reason-name order.
    pub fn iter(&self) -> impl Iterator<Item = (&str, u64)> {
        self.counts.iter().map(|(k, v)| (k.as_str(), *v))
    }

    /// `reason: count` for each reason, and after it ` (e.g. example)` where one was kept:
    /// the text of summaries and of the "no frame survived" error.
    pub fn describe(&self) -> Vec<String> {
        self.iter()
            .map(|(r, n)| match self.example(r) {
                Some(e) => format!("{r}: {n} (e.g. {e})"),
                None => format!("{r}: {n}"),
            })
            .collect()
    }
}
