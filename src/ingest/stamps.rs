//! Warnings about a depth stream's stamps (issue 12 item 1): out of order, or shared. Ticks are
//! assigned from the stamps sorted, and of equal stamps the later message wins
//! ([`crate::sync`]), so such a bag converts; but not silently: each is a warning naming the
//! file, the topic and the first message concerned.

use std::path::Path;

/// The warnings for `stamps` (ns, message `i` of `topic` at index `i`): one for messages
/// stamped earlier than the one before them, one for messages sharing a stamp.
pub fn stamp_warnings(path: &Path, topic: &str, stamps: &[i64]) -> Vec<String> {
    let mut warnings = Vec::new();
    let back: Vec<usize> = (1..stamps.len())
        .filter(|&i| stamps.get(i) < stamps.get(i - 1))
        .collect();
    if let Some(&i) = back.first() {
        let dt = stamps[i - 1].saturating_sub(stamps[i]) as f64 / 1e6;
        warnings.push(format!(
            "{}: topic {topic}: {} message(s) stamped earlier than the one before (e.g. message \
             {i}, {dt:.1} ms before message {}); ticks take the frames in stamp order",
            path.display(),
            back.len(),
            i - 1
        ));
    }
    let mut order: Vec<usize> = (0..stamps.len()).collect();
    order.sort_by_key(|&i| (stamps[i], i));
    let shared: Vec<(usize, usize)> = order
        .windows(2)
        .filter_map(|w| match w {
            [a, b] if stamps[*a] == stamps[*b] => Some((*a, *b)),
            _ => None,
        })
        .collect();
    if let Some(&(a, b)) = shared.first() {
        warnings.push(format!(
            "{}: topic {topic}: {} message(s) share the stamp of an earlier one (e.g. messages {a} \
             and {b}, {} ns); the later one is used, the other counted as superseded",
            path.display(),
            shared.len(),
            stamps[a]
        ));
    }
    warnings
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn out_of_order_and_shared_stamps_are_named() {
        let p = Path::new("b.mcap");
        assert!(stamp_warnings(p, "/d", &[1, 2, 3]).is_empty());
        let w = stamp_warnings(
            p,
            "/d",
            &[10, 30_000_000, 20_000_000, 40_000_000, 40_000_000],
        );
        assert_eq!(w.len(), 2, "{w:?}");
        assert_eq!(
            w[0],
            "b.mcap: topic /d: 1 message(s) stamped earlier than the one before (e.g. message 2, \
             10.0 ms before message 1); ticks take the frames in stamp order"
        );
        assert!(w[1].starts_with("b.mcap: topic /d: 1 message(s) share the stamp of an earlier one (e.g. messages 3 and 4, 40000000 ns)"), "{}", w[1]);
    }
}
