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
    let mut cause = err.source();
    while let Some(c) = cause {
        let s = c.to_string();
        // A transparent wrapper's text equals its source's: print it once.
        if !text.ends_with(&s) {
            text.push_str(": ");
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
}
