//! The reference clock: which depth frame each tick takes.

use thiserror::Error;

/// Nanoseconds per second.
const NS_PER_S: f64 = 1e9;
/// The highest rate whose ticks are still distinct integer nanoseconds.
const MAX_RATE_HZ: f64 = 1e9;
/// Steps allowed to correct the floating-point tick estimate (one or two are ever needed; the
/// bound only guarantees termination on absurd stamps).
const MAX_FIXUP_STEPS: u32 = 4096;

/// A sync parameter that cannot be used.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SyncError {
    /// `rate_hz` must be finite, > 0 and at most 1e9 (ticks at least 1 ns apart).
    #[error("rate_hz = {rate_hz}: must be finite, > 0 and <= 1e9")]
    BadRate { rate_hz: f64 },
}

/// One kept tick: tick number `k` and the depth frame it takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TickFrame {
    /// k: the tick's number, t_k = t_0 + k / rate.
    pub tick: u64,
    /// Index of the chosen frame in the input slice.
    pub frame: usize,
    /// That frame's stamp.
    pub stamp_ns: i64,
}

/// The result of [`assign_ticks`].
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct TickPlan {
    /// Kept ticks, sorted by tick (strictly increasing).
    pub frames: Vec<TickFrame>,
    /// Ticks between tick 0 and the last kept tick that took no frame (gaps).
    pub empty_ticks: u64,
    /// Input frames that no tick took (a newer frame in the same window, or a duplicate stamp).
    pub superseded_frames: u64,
    /// t_0: the earliest depth stamp (0 for an empty input).
    pub t0_ns: i64,
}

/// A tick rate that can be used: finite, > 0 and at most 1e9 Hz (ticks at least 1 ns apart).
/// The only way to [`assign_ticks`], so a bad rate is an error where it is read (the pipeline
/// file's `ingest.rate_hz`), never a silent "no tick took any frame".
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickRate(f64);

impl TickRate {
    pub fn new(rate_hz: f64) -> Result<TickRate, SyncError> {
        if rate_hz.is_finite() && rate_hz > 0.0 && rate_hz <= MAX_RATE_HZ {
            Ok(TickRate(rate_hz))
        } else {
            Err(SyncError::BadRate { rate_hz })
        }
    }

    /// Ticks per second.
    pub fn hz(self) -> f64 {
        self.0
    }
}

/// `t_k - t_0` in integer nanoseconds: `round(k * 1e9 / rate)` (one division, one rounding, so
/// 10 Hz ticks are exact multiples of 100 ms and 15 Hz ticks are within 0.5 ns of k/15 s).
/// Non-decreasing in `k`; strictly increasing for rates <= 1e9.
pub fn tick_offset_ns(k: u64, rate_hz: f64) -> i128 {
    // `as` saturates: an absurd k cannot wrap.
    (k as f64 * NS_PER_S / rate_hz).round() as i128
}

/// The tick whose window `(t_{k-1}, t_k]` holds offset `d = stamp - t_0 >= 0`: the smallest k with
/// `tick_offset_ns(k) >= d`. Estimated in f64, then corrected against the integer tick times, so a
/// stamp exactly on t_k belongs to tick k.
fn tick_of_offset(d: i128, rate_hz: f64) -> u64 {
    let mut k = (d as f64 * rate_hz / NS_PER_S).ceil().max(0.0) as u64;
    for _ in 0..MAX_FIXUP_STEPS {
        match k.checked_sub(1) {
            Some(prev) if tick_offset_ns(prev, rate_hz) >= d => k = prev,
            _ => break,
        }
    }
    for _ in 0..MAX_FIXUP_STEPS {
        if tick_offset_ns(k, rate_hz) >= d {
            break;
        }
        match k.checked_add(1) {
            Some(next) => k = next,
            None => break,
        }
    }
    k
}

/// The tick rule of ARCHITECTURE.md ("Time alignment"), for depth stamps in stream order.
///
/// - t_0 is the EARLIEST stamp (the first one of a time-ordered stream; an unsorted stream does
///   not move t_0 to a later frame), t_k = t_0 + `tick_offset_ns(k)`.
/// - Tick k takes the newest frame with stamp in the half-open window (t_k - 1/rate, t_k]: a frame
///   exactly on t_k belongs to tick k, one a nanosecond later to tick k + 1. Tick 0's window holds
///   only stamps equal to t_0.
/// - Equal stamps: the later message (higher index) wins; the other is superseded.
/// - Ticks with no frame up to the last kept tick are gaps: absent from `frames`, counted in
///   `empty_ticks`.
pub fn assign_ticks(depth_stamps: &[i64], rate: TickRate) -> TickPlan {
    let rate_hz = rate.hz();
    let Some(&t0) = depth_stamps.iter().min() else {
        return TickPlan::default();
    };
    // (tick, stamp, index): sorting puts each tick's winner (newest stamp, then latest index) last.
    let mut keyed: Vec<(u64, i64, usize)> = depth_stamps
        .iter()
        .enumerate()
        .map(|(i, &s)| {
            let d = i128::from(s) - i128::from(t0);
            (tick_of_offset(d, rate_hz), s, i)
        })
        .collect();
    keyed.sort_unstable();
    let mut frames: Vec<TickFrame> = Vec::new();
    for (w, &(tick, stamp_ns, frame)) in keyed.iter().enumerate() {
        let last_of_tick = keyed.get(w + 1).is_none_or(|next| next.0 != tick);
        if last_of_tick {
            frames.push(TickFrame {
                tick,
                frame,
                stamp_ns,
            });
        }
    }
    let kept = frames.len() as u64;
    let span = frames.last().map_or(0, |f| f.tick.saturating_add(1));
    TickPlan {
        empty_ticks: span.saturating_sub(kept),
        superseded_frames: (depth_stamps.len() as u64).saturating_sub(kept),
        frames,
        t0_ns: t0,
    }
}

/// The `timestamp` column of tick k: k / rate_hz seconds since t_0 (f64; the writer rounds it
/// once to f32).
pub fn tick_timestamp_s(tick: u64, rate_hz: f64) -> f64 {
    tick as f64 / rate_hz
}
