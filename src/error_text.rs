//! An error as one line of text, with every cause.
//!
//! Error `Display` texts in canopy do not repeat their `#[source]`: the binaries print the
//! whole chain (anyhow's `{:#}`), so a cause interpolated into its parent's text would appear
//! twice. Text that is stored or shown by the library itself (a failed bag's outcome, a skip
//! reason) must therefore walk the chain, or the cause is lost: that is [`chain`].

use std::error::Error;

/// `err` and each of its causes (`Error::source`), joined with ": " as anyhow's `{:#}` does.
pub fn chain(err: &dyn Error) -> String {
    let mut text = err.to_string();
    // Where the last segment starts in `text`.
    let mut last = 0;
    let mut cause = err.source();
    while let Some(c) = cause {
        let s = c.to_string();
        if text.ends_with(&s) {
            // A transparent wrapper's text equals its source's: print it once.
        } else if s.ends_with(&text[last..]) {
            // A cause that repeats its parent's text with more in front (rusqlite: "database
            // disk image is malformed", caused by "Error code 11: database disk image is
            // malformed"): the cause's text replaces the parent's.
            text.truncate(last);
            text.push_str(&s);
        } else {
            text.push_str(": ");
            last = text.len();
            text.push_str(&s);
        }
        cause = c.source();
    }
    text
}

#[cfg(test)]
mod tests {
    use super::chain;

    #[derive(Debug, thiserror::Error)]
    #[error("reading {path}")]
    struct Outer {
        path: String,
        #[source]
        source: std::io::Error,
    }

    #[test]
    fn every_cause_once() {
        let e = Outer {
            path: "a.db3".into(),
            source: std::io::Error::other("disk on fire"),
        };
        assert_eq!(chain(&e), "reading a.db3: disk on fire");
    }

    #[derive(Debug, thiserror::Error)]
    #[error("database disk image is malformed")]
    struct Short(#[source] Coded);

    #[derive(Debug, thiserror::Error)]
    #[error("Error code 11: database disk image is malformed")]
    struct Coded;

    #[test]
    fn a_cause_that_repeats_its_parent_with_more_replaces_it() {
        let e = Outer2 {
            path: "a.db3".into(),
            source: Short(Coded),
        };
        assert_eq!(
            chain(&e),
            "reading a.db3: Error code 11: database disk image is malformed"
        );
    }

    #[derive(Debug, thiserror::Error)]
    #[error("reading {path}")]
    struct Outer2 {
        path: String,
        #[source]
        source: Short,
    }
}
