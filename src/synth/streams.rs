//! The message timeline of a synthetic recording: which topic publishes when.
//!
//! Each stream has a header stamp on its own clock (camera at `camera_hz` with ±1 ms jitter,
//! poses and gripper at their controller rates) and a receive (log) time = stamp + latency, as a
//! real recorder sees it. Events are merged by log time, so a writer streams them in order and
//! renders each image only when it is written.

use rand::RngExt;

/// What one event publishes; the index counts within its stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Publish {
    TfStatic,
    CameraInfo(usize),
    Depth(usize),
    Color(usize),
    Pose(usize),
    Gripper(usize),
}

/// One message to write: header stamp and receive time (ns since the epoch).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Event {
    pub log_ns: i64,
    pub stamp_ns: i64,
    pub what: Publish,
}

/// Rates (Hz) and latencies of the recorded streams.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rates {
    pub camera_hz: f64,
    pub pose_hz: f64,
    pub gripper_hz: f64,
}

fn ns(s: f64) -> i64 {
    (s * 1e9).round() as i64
}

/// The merged, log-time-ordered timeline of an episode of `duration_s` starting at `start_ns`.
pub fn timeline<R: rand::Rng + ?Sized>(
    start_ns: i64,
    duration_s: f64,
    rates: &Rates,
    with_color: bool,
    rng: &mut R,
) -> Vec<Event> {
    let mut events = vec![Event {
        log_ns: start_ns,
        stamp_ns: start_ns,
        what: Publish::TfStatic,
    }];
    let frames = (duration_s * rates.camera_hz).floor() as usize + 1;
    for i in 0..frames {
        let jitter = rng.random_range(-1.0e-3..1.0e-3);
        let stamp = start_ns + ns(i as f64 / rates.camera_hz + jitter + 0.005);
        // Depth and colour of one frame share a stamp (aligned streams); they arrive 20-35 ms later.
        let depth_latency = ns(rng.random_range(0.020..0.035));
        events.push(Event {
            log_ns: stamp + depth_latency,
            stamp_ns: stamp,
            what: Publish::CameraInfo(i),
        });
        events.push(Event {
            log_ns: stamp + depth_latency,
            stamp_ns: stamp,
            what: Publish::Depth(i),
        });
        if with_color {
            events.push(Event {
                log_ns: stamp + depth_latency + ns(rng.random_range(0.001..0.004)),
                stamp_ns: stamp,
                what: Publish::Color(i),
            });
        }
    }
    let poses = (duration_s * rates.pose_hz).floor() as usize + 1;
    for j in 0..poses {
        let stamp = start_ns + ns(j as f64 / rates.pose_hz);
        events.push(Event {
            log_ns: stamp + ns(rng.random_range(0.001..0.003)),
            stamp_ns: stamp,
            what: Publish::Pose(j),
        });
    }
    let grips = (duration_s * rates.gripper_hz).floor() as usize + 1;
    for j in 0..grips {
        let stamp = start_ns + ns(j as f64 / rates.gripper_hz);
        events.push(Event {
            log_ns: stamp + ns(rng.random_range(0.002..0.006)),
            stamp_ns: stamp,
            what: Publish::Gripper(j),
        });
    }
    events.sort_by_key(|e| (e.log_ns, e.what));
    events
}
