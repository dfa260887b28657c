//! `builtin_interfaces/msg/Time`, `std_msgs/msg/Header`, `std_msgs/msg/Float32|Float64`.

use super::cdr::{CdrReader, CdrWriter};
use super::error::MsgError;
use super::{RosMessage, schema};

/// `builtin_interfaces/msg/Time`: seconds and nanoseconds since the epoch (ROS time).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    const NS_PER_S: i64 = 1_000_000_000;

    /// Nanoseconds since the epoch. A `nanosec` above 1e9 (not normalized) still adds up.
    pub fn to_nanos(self) -> i64 {
        i64::from(self.sec) * Self::NS_PER_S + i64::from(self.nanosec)
    }

    /// The time `ns` nanoseconds after the epoch, with `0 <= nanosec < 1e9` (floor division,
    /// so negative times keep a non-negative `nanosec`), or `None` if `sec` overflows `i32`.
    pub fn from_nanos(ns: i64) -> Option<Time> {
        let sec = i32::try_from(ns.div_euclid(Self::NS_PER_S)).ok()?;
        // rem_euclid is in [0, 1e9), so it fits u32.
        let nanosec = ns.rem_euclid(Self::NS_PER_S) as u32;
        Some(Time { sec, nanosec })
    }
}

impl<'a> RosMessage<'a> for Time {
    const TYPE_NAME: &'static str = "builtin_interfaces/msg/Time";
    const DEFINITION: &'static str = schema::TIME;

    fn write(&self, w: &mut CdrWriter) {
        w.i32(self.sec);
        w.u32(self.nanosec);
    }

    fn read(r: &mut CdrReader<'a>) -> Result<Self, MsgError> {
        Ok(Time {
            sec: r.i32("stamp.sec")?,
            nanosec: r.u32("stamp.nanosec")?,
        })
    }
}

/// `std_msgs/msg/Header`: acquisition stamp and coordinate frame.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

impl<'a> RosMessage<'a> for Header {
    const TYPE_NAME: &'static str = "std_msgs/msg/Header";
    const DEFINITION: &'static str = schema::HEADER;

    fn write(&self, w: &mut CdrWriter) {
        self.stamp.write(w);
        w.string(&self.frame_id);
    }

    fn read(r: &mut CdrReader<'a>) -> Result<Self, MsgError> {
        Ok(Header {
            stamp: Time::read(r)?,
            frame_id: r.string("header.frame_id")?,
        })
    }
}

/// `std_msgs/msg/Float32`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Float32 {
    pub data: f32,
}

impl<'a> RosMessage<'a> for Float32 {
    const TYPE_NAME: &'static str = "std_msgs/msg/Float32";
    const DEFINITION: &'static str = schema::FLOAT32;

    fn write(&self, w: &mut CdrWriter) {
        w.f32(self.data);
    }

    fn read(r: &mut CdrReader<'a>) -> Result<Self, MsgError> {
        Ok(Float32 {
            data: r.f32("data")?,
        })
    }
}

/// `std_msgs/msg/Float64`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Float64 {
    pub data: f64,
}

impl<'a> RosMessage<'a> for Float64 {
    const TYPE_NAME: &'static str = "std_msgs/msg/Float64";
    const DEFINITION: &'static str = schema::FLOAT64;

    fn write(&self, w: &mut CdrWriter) {
        w.f64(self.data);
    }

    fn read(r: &mut CdrReader<'a>) -> Result<Self, MsgError> {
        Ok(Float64 {
            data: r.f64("data")?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_nanos_round_trip_and_floor() {
        let t = Time::from_nanos(-1).unwrap();
        assert_eq!(
            t,
            Time {
                sec: -1,
                nanosec: 999_999_999
            }
        );
        assert_eq!(t.to_nanos(), -1);
        let t = Time::from_nanos(1_700_000_000_123_456_789).unwrap();
        assert_eq!(
            t,
            Time {
                sec: 1_700_000_000,
                nanosec: 123_456_789
            }
        );
        assert_eq!(t.to_nanos(), 1_700_000_000_123_456_789);
        assert_eq!(Time::from_nanos(i64::MAX), None);
    }
}
