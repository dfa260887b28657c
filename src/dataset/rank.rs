//! Exact order statistics of a stream too long to hold (issue 12 item 5): the keys at given
//! ranks among `count` keys that are read in passes, by radix narrowing 16 bits a pass.
//!
//! Keys are order-preserving unsigned integers ([`float_key`], [`int_key`]), so "the value at
//! sorted rank r" is "the key at rank r". A pass histograms the next 16 bits of the keys that
//! share the bits already known; the bucket holding rank r fixes 16 more bits. Once a bucket
//! holds at most [`COLLECT_LIMIT`] keys, the next pass collects them and sorts (a 1-hour
//! episode's per-frame columns are collected in the first pass). A `float32` cloud column
//! needs 2 passes, an `int64` one at most 4, whatever the number of values; memory is one
//! 2^16-bucket histogram per distinct prefix (at most one per target rank).

/// At most this many keys are collected and sorted instead of histogrammed.
pub const COLLECT_LIMIT: u64 = 1 << 16;

/// Bits resolved per histogram pass.
const STEP: u32 = 16;

/// The order-preserving key of a float of `bits` (32 or 64) given by its IEEE bits: the order of
/// `total_cmp` (so -0.0 sorts before +0.0, as `sort_unstable_by(f64::total_cmp)` does).
pub fn float_key(ieee: u64, bits: u32) -> u64 {
    let sign = 1u64 << (bits - 1);
    let all = if bits == 64 {
        u64::MAX
    } else {
        (1u64 << bits) - 1
    };
    if ieee & sign != 0 {
        !ieee & all
    } else {
        ieee | sign
    }
}

/// The IEEE bits of the float whose [`float_key`] is `key`.
pub fn float_of_key(key: u64, bits: u32) -> u64 {
    let sign = 1u64 << (bits - 1);
    let all = if bits == 64 {
        u64::MAX
    } else {
        (1u64 << bits) - 1
    };
    if key & sign != 0 {
        key & !sign
    } else {
        !key & all
    }
}

/// The order-preserving key of an integer of a type whose minimum is `type_min`.
pub fn int_key(v: i128, type_min: i128) -> u64 {
    // v >= type_min and the type has at most 64 bits: the difference fits.
    u64::try_from(v - type_min).unwrap_or(u64::MAX)
}

/// What is known of one target rank.
#[derive(Debug, Clone)]
enum Target {
    /// Its key is among those read into probe `probe` this pass.
    Pending {
        rank: u64,
        probe: usize,
    },
    Done(u64),
}

/// A set of keys read in a pass: those whose bits above `shift + width` equal `prefix`,
/// histogrammed by their next `width` bits, or collected.
#[derive(Debug, Clone)]
struct Probe {
    prefix: u64,
    /// Bits below the histogrammed (or collected) ones.
    shift: u32,
    /// Bits histogrammed (0: collect every candidate).
    width: u32,
    /// Keys below every candidate.
    below: u64,
    counts: Vec<u64>,
    keys: Vec<u64>,
}

impl Probe {
    fn top(&self) -> u32 {
        self.shift + self.width
    }

    fn holds(&self, key: u64) -> bool {
        key.checked_shr(self.top()).unwrap_or(0) == self.prefix
    }

    fn new(prefix: u64, shift: u32, width: u32, below: u64) -> Probe {
        Probe {
            prefix,
            shift,
            width,
            below,
            counts: if width == 0 {
                Vec::new()
            } else {
                vec![0; 1 << width]
            },
            keys: Vec::new(),
        }
    }
}

/// Finds the keys at the given ranks among `count` keys of `bits` bits, fed in passes.
#[derive(Debug, Clone)]
pub struct RankSelect {
    targets: Vec<Target>,
    probes: Vec<Probe>,
}

impl RankSelect {
    /// `ranks` below `count` (others are reported as key 0).
    pub fn new(bits: u32, count: u64, ranks: &[u64]) -> RankSelect {
        let probe = if count <= COLLECT_LIMIT {
            // prefix 0 above all `bits`: every key.
            Probe::new(0, bits, 0, 0)
        } else {
            let width = bits.min(STEP);
            Probe::new(0, bits - width, width, 0)
        };
        let targets = ranks
            .iter()
            .map(|&rank| {
                if rank < count {
                    Target::Pending { rank, probe: 0 }
                } else {
                    Target::Done(0)
                }
            })
            .collect();
        RankSelect {
            targets,
            probes: vec![probe],
        }
    }

    /// Whether another pass over the keys is needed.
    pub fn pending(&self) -> bool {
        self.targets
            .iter()
            .any(|t| matches!(t, Target::Pending { .. }))
    }

    /// One key of the current pass (every key, in any order, once a pass).
    #[inline]
    pub fn feed(&mut self, key: u64) {
        for p in &mut self.probes {
            if p.holds(key) {
                if p.width == 0 {
                    p.keys.push(key);
                } else {
                    let b = (key >> p.shift) & ((1u64 << p.width) - 1);
                    if let Some(c) = p.counts.get_mut(b as usize) {
                        *c += 1;
                    }
                }
            }
        }
    }

    /// Ends a pass: targets resolved where possible, the next pass's probes set up.
    pub fn end_pass(&mut self) {
        let mut probes = std::mem::take(&mut self.probes);
        for p in &mut probes {
            p.keys.sort_unstable();
        }
        let mut next: Vec<Probe> = Vec::new();
        for t in &mut self.targets {
            let Target::Pending { rank, probe } = *t else {
                continue;
            };
            let Some(p) = probes.get(probe) else {
                *t = Target::Done(0);
                continue;
            };
            let within = rank.saturating_sub(p.below);
            if p.width == 0 {
                let k = usize::try_from(within).unwrap_or(usize::MAX);
                *t = Target::Done(p.keys.get(k).copied().unwrap_or(0));
                continue;
            }
            // The bucket holding the rank, and the keys below it.
            let mut below = p.below;
            let mut bucket = 0u64;
            let mut in_bucket = 0u64;
            for (b, &c) in p.counts.iter().enumerate() {
                if below + c > rank {
                    bucket = b as u64;
                    in_bucket = c;
                    break;
                }
                below += c;
            }
            let prefix = (p.prefix << p.width) | bucket;
            if p.shift == 0 {
                *t = Target::Done(prefix);
                continue;
            }
            let (shift, width) = if in_bucket <= COLLECT_LIMIT {
                (p.shift, 0)
            } else {
                let w = p.shift.min(STEP);
                (p.shift - w, w)
            };
            let at = next
                .iter()
                .position(|q| q.prefix == prefix && q.top() == p.shift && q.width == width)
                .unwrap_or_else(|| {
                    next.push(Probe::new(prefix, shift, width, below));
                    next.len() - 1
                });
            *t = Target::Pending { rank, probe: at };
        }
        self.probes = next;
    }

    /// The key at each rank (after the last pass).
    pub fn keys(&self) -> Vec<u64> {
        self.targets
            .iter()
            .map(|t| match t {
                Target::Done(k) => *k,
                Target::Pending { .. } => 0,
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn select(keys: &[u64], bits: u32, ranks: &[u64]) -> (Vec<u64>, usize) {
        let mut s = RankSelect::new(bits, keys.len() as u64, ranks);
        let mut passes = 0;
        while s.pending() {
            keys.iter().for_each(|k| s.feed(*k));
            s.end_pass();
            passes += 1;
        }
        (s.keys(), passes)
    }

    #[test]
    fn keys_at_ranks_equal_a_sort_whatever_the_spread() {
        // A pseudo-random stream with many ties, wide and narrow ranges, past the collect limit.
        let mut x = 0x9E37_79B9_7F4A_7C15u64;
        let mut rnd = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        let n = 3 * COLLECT_LIMIT as usize + 17;
        let sets: Vec<(Vec<u64>, u32)> = vec![
            ((0..n).map(|_| rnd() & 0xFFFF_FFFF).collect(), 32),
            ((0..n).map(|_| rnd() % 5).collect(), 32),
            (
                (0..n)
                    .map(|_| 1_700_000_000_000_000_000 + rnd() % 1000)
                    .collect(),
                64,
            ),
            ((0..n).map(|_| rnd() & 0xFF).collect(), 8),
            ((0..100).map(|_| rnd()).collect(), 64),
        ];
        for (keys, bits) in sets {
            let mut sorted = keys.clone();
            sorted.sort_unstable();
            let m = sorted.len() as u64;
            let ranks = [0, 1, m / 100, m / 2, m / 2 + 1, m - 2, m - 1];
            let (got, passes) = select(&keys, bits, &ranks);
            let want: Vec<u64> = ranks.iter().map(|r| sorted[*r as usize]).collect();
            assert_eq!(got, want, "{bits} bits");
            assert!(
                passes <= 1 + (bits as usize).div_ceil(16),
                "{passes} passes"
            );
        }
    }

    #[test]
    fn float_keys_sort_as_total_cmp() {
        let v = [
            -1.5f64,
            -0.0,
            0.0,
            2.0,
            -3.0e-300,
            1.0e300,
            f64::MIN_POSITIVE,
        ];
        let mut by_cmp = v;
        by_cmp.sort_unstable_by(f64::total_cmp);
        let mut by_key = v;
        by_key.sort_unstable_by_key(|x| float_key(x.to_bits(), 64));
        assert_eq!(
            by_cmp.map(f64::to_bits),
            by_key.map(f64::to_bits),
            "{by_key:?}"
        );
        for x in v {
            assert_eq!(float_of_key(float_key(x.to_bits(), 64), 64), x.to_bits());
            let f = x as f32;
            let k = float_key(u64::from(f.to_bits()), 32);
            assert_eq!(float_of_key(k, 32), u64::from(f.to_bits()));
        }
        assert!(float_key((-0.0f32).to_bits().into(), 32) < float_key(0.0f32.to_bits().into(), 32));
        assert_eq!(int_key(-128, -128), 0);
        assert_eq!(
            int_key(i128::from(i64::MAX), i128::from(i64::MIN)),
            u64::MAX
        );
    }
}
