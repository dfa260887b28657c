//! Pass 2 over a bag: decode the depth (and colour) messages that ticks chose, deproject, crop,
//! sample, and colour the sampled points.
//!
//! Depth and colour of one tick may arrive in either order; a sampled cloud (N points) waits
//! for its colour image, and a decoded colour image waits only while a chosen depth frame still
//! needs it, so memory holds a few frames at most. Finished frames leave in the order of the
//! ticks, each as soon as every earlier one has (issue 12 item 5: nothing here grows with the
//! bag).

use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::Path;
use std::sync::Arc;

use super::IngestError;
use super::pool::map_in_order;
use super::roles::{At, Kind, Roles};
use crate::bag::{Bag, Keep, RawMessage, Selector};
use crate::cloud::{CloudError, Depth, Extrinsic, FrameSampler, SampledCloud};
use crate::msg::{
    CompressedImage, DepthData, DepthImage, DepthRows, Image, RgbImage, RosMessage, color_rows,
    decode_compressed_color, decode_compressed_depth, depth_rows,
};

/// One chosen depth frame: which messages, and the extrinsic at its stamp.
#[derive(Debug, Clone)]
pub struct Wanted {
    /// Index of the depth message in its topic.
    pub depth: usize,
    /// Index of the colour message in its topic, when the pipeline stores colours.
    pub color: Option<usize>,
    pub extrinsic: Extrinsic,
}

/// What came of one wanted frame.
#[derive(Debug, Clone)]
pub enum FrameResult {
    Cloud {
        cloud: SampledCloud,
        colors: Option<Vec<[u8; 3]>>,
    },
    /// Fewer valid cropped points than `n_points` under the `drop` policy.
    TooFewPoints { valid: usize, needed: usize },
}

/// A colour frame kept to colour points: a raw `Image` message as received (checked; its pixels
/// are read only at the sampled points, issue 13 item 2), or a JPEG/PNG decoded whole.
enum ColorFrame {
    Raw(Vec<u8>),
    Decoded(RgbImage),
}

/// The colours of the sampled pixels; a pixel outside the image is an error naming it (never
/// black: a colour image shorter than its declared size must not colour points).
fn colors_of(pixels: &[u32], frame: &ColorFrame, at: &At) -> Result<Vec<[u8; 3]>, IngestError> {
    let outside = |p: u32, width: u32, height: u32, bytes: usize| {
        at.value(format!(
            "sampled pixel {p} is outside the {width}x{height} colour image ({bytes} bytes)"
        ))
    };
    match frame {
        ColorFrame::Raw(data) => {
            // Decoded and checked when it arrived (`decode_color_frame`): this re-reads the
            // header only.
            let img = Image::decode(data).map_err(|e| at.msg(e))?;
            let rows = color_rows(&img).map_err(|e| at.msg(e))?;
            pixels
                .iter()
                .map(|&p| {
                    rows.rgb(p)
                        .ok_or_else(|| outside(p, img.width, img.height, img.data.len()))
                })
                .collect()
        }
        ColorFrame::Decoded(img) => pixels
            .iter()
            .map(|&p| {
                let i = p as usize * 3;
                match img.data.get(i..i + 3) {
                    Some(c) => Ok([c[0], c[1], c[2]]),
                    None => Err(outside(p, img.width, img.height, img.data.len())),
                }
            })
            .collect(),
    }
}

/// One depth frame as decoded: a raw `Image`'s rows read in place (no copy), or a
/// compressedDepth PNG decoded into samples.
enum DepthFrame<'a> {
    Rows(DepthRows<'a>),
    Decoded(DepthImage),
}

impl DepthFrame<'_> {
    fn size(&self) -> (u32, u32) {
        match self {
            DepthFrame::Rows(r) => (r.width, r.height),
            DepthFrame::Decoded(d) => (d.width, d.height),
        }
    }

    /// The samples as the deprojection reads them.
    fn as_depth(&self, depth_scale: f64) -> Depth<'_> {
        match self {
            DepthFrame::Rows(r) if r.float => Depth::F32Rows {
                rows: r.data,
                step: r.step,
                big_endian: r.big_endian,
            },
            DepthFrame::Rows(r) => Depth::U16Rows {
                rows: r.data,
                step: r.step,
                big_endian: r.big_endian,
                depth_scale,
            },
            DepthFrame::Decoded(d) => match &d.data {
                DepthData::U16(v) => Depth::U16 {
                    data: v,
                    depth_scale,
                },
                DepthData::F32(v) => Depth::F32(v),
            },
        }
    }
}

/// Decodes one depth message, which must have the CameraInfo's size.
fn decode_depth_frame<'a>(
    m: &'a RawMessage,
    at: &At,
    size: (u32, u32),
) -> Result<DepthFrame<'a>, IngestError> {
    let depth = match at.role.kind {
        Kind::Image => Image::decode(&m.data)
            .and_then(|img| depth_rows(&img))
            .map(DepthFrame::Rows),
        _ => CompressedImage::decode(&m.data)
            .and_then(|c| decode_compressed_depth(&c))
            .map(DepthFrame::Decoded),
    }
    .map_err(|e| at.msg(e))?;
    let (width, height) = depth.size();
    if (width, height) != size {
        return Err(at.value(format!(
            "depth is {width}x{height} but CameraInfo says {}x{}",
            size.0, size.1
        )));
    }
    Ok(depth)
}

/// Checks one colour message, which must be registered to depth (same size): a raw one is
/// kept as it came (`m` is taken, not copied), a compressed one decoded.
fn decode_color_frame(m: RawMessage, at: &At, size: (u32, u32)) -> Result<ColorFrame, IngestError> {
    let (frame, (width, height)) = match at.role.kind {
        Kind::Image => {
            let got = {
                let img = Image::decode(&m.data).map_err(|e| at.msg(e))?;
                let rows = color_rows(&img).map_err(|e| at.msg(e))?;
                (rows.width, rows.height)
            };
            (ColorFrame::Raw(m.data), got)
        }
        _ => {
            let c = CompressedImage::decode(&m.data).map_err(|e| at.msg(e))?;
            let img = decode_compressed_color(&c).map_err(|e| at.msg(e))?;
            let got = (img.width, img.height);
            (ColorFrame::Decoded(img), got)
        }
    };
    if (width, height) != size {
        return Err(at.value(format!(
            "colour is {width}x{height} but depth is {}x{}: colour must be registered to depth \
             (e.g. aligned_depth_to_color) to colour the points",
            size.0, size.1
        )));
    }
    Ok(frame)
}

/// Joins sampled clouds with their colour images, holding each only as long as needed.
#[derive(Default)]
struct ColorJoin {
    /// Colour message -> wanted frames that still need it.
    need: HashMap<usize, usize>,
    /// Colour frames some waiting or future cloud needs.
    ready: HashMap<usize, ColorFrame>,
    /// Slot -> (colour message, sampled cloud) waiting for that image.
    waiting: HashMap<usize, (usize, SampledCloud)>,
}

impl ColorJoin {
    fn new(wanted: &[Wanted]) -> ColorJoin {
        let mut join = ColorJoin::default();
        for c in wanted.iter().filter_map(|w| w.color) {
            *join.need.entry(c).or_default() += 1;
        }
        join
    }

    fn needs(&self, color: usize) -> bool {
        self.need.contains_key(&color)
    }

    /// One frame that needed `color` no longer does; the image goes when nobody needs it.
    fn release(&mut self, color: usize) {
        if let Some(n) = self.need.get_mut(&color) {
            *n = n.saturating_sub(1);
            if *n == 0 {
                self.need.remove(&color);
                self.ready.remove(&color);
            }
        }
    }

    /// A sampled cloud that needs `color`: coloured now if that image is decoded, else it waits.
    fn cloud(
        &mut self,
        slot: usize,
        color: usize,
        cloud: SampledCloud,
        at: &At,
    ) -> Result<Option<FrameResult>, IngestError> {
        let Some(img) = self.ready.get(&color) else {
            self.waiting.insert(slot, (color, cloud));
            return Ok(None);
        };
        let colors = Some(colors_of(&cloud.pixel, img, at)?);
        self.release(color);
        Ok(Some(FrameResult::Cloud { cloud, colors }))
    }

    /// Colour message `color`, decoded: colours every cloud waiting for it and keeps it while
    /// a later depth frame still needs it.
    fn image(
        &mut self,
        color: usize,
        img: ColorFrame,
        at: &At,
        done: &mut InOrder<impl FnMut(usize, FrameResult) -> Result<(), IngestError>>,
    ) -> Result<(), IngestError> {
        let slots: Vec<usize> = self
            .waiting
            .iter()
            .filter(|(_, (c, _))| *c == color)
            .map(|(slot, _)| *slot)
            .collect();
        for slot in slots {
            if let Some((_, cloud)) = self.waiting.remove(&slot) {
                let colors = Some(colors_of(&cloud.pixel, &img, at)?);
                done.put(slot, FrameResult::Cloud { cloud, colors })?;
                if let Some(n) = self.need.get_mut(&color) {
                    *n = n.saturating_sub(1);
                }
            }
        }
        if self.need.get(&color).is_some_and(|n| *n > 0) {
            self.ready.insert(color, img);
        } else {
            self.need.remove(&color);
        }
        Ok(())
    }
}

/// Results handed on in the order of their slots, each as soon as every earlier one is done
/// (a frame waits only for its colour image or for a frame stamped earlier but stored later).
struct InOrder<F> {
    next: usize,
    done: BTreeMap<usize, FrameResult>,
    emit: F,
}

impl<F: FnMut(usize, FrameResult) -> Result<(), IngestError>> InOrder<F> {
    fn put(&mut self, slot: usize, result: FrameResult) -> Result<(), IngestError> {
        self.done.insert(slot, result);
        while let Some(r) = self.done.remove(&self.next) {
            (self.emit)(self.next, r)?;
            self.next += 1;
        }
        Ok(())
    }
}

/// One message pass 2 reads, as handed to a worker.
enum Job {
    /// A chosen depth message and its slot in `wanted`.
    Depth { slot: usize, m: RawMessage },
    /// A colour message some chosen frame names.
    Color { index: usize, m: RawMessage },
    /// The bag could not be read further.
    Failed(IngestError),
}

/// What a worker made of one [`Job`]: the part of a frame's work that depends on its message
/// alone (decode, deproject, crop, FPS; a colour image decoded), so that it can run on any
/// thread while the reading thread joins the results in bag order.
enum Done {
    Depth {
        slot: usize,
        cloud: Result<Sampled, IngestError>,
    },
    Color {
        index: usize,
        frame: Result<ColorFrame, IngestError>,
    },
    Failed(IngestError),
}

/// A depth frame's cloud, or why it has none under the `drop` policy.
enum Sampled {
    Cloud(SampledCloud),
    TooFewPoints { valid: usize, needed: usize },
}

/// What pass 2 needs of the bag to work on one message (shared by the workers).
pub struct FrameWork<'a> {
    path: &'a Path,
    roles: &'a Roles,
    sampler: &'a FrameSampler,
    depth_scale: f64,
    wanted: &'a [Wanted],
    size: (u32, u32),
}

impl<'a> FrameWork<'a> {
    /// The bag's decoding and sampling settings: its roles, sampler, depth scale and the
    /// chosen frames.
    pub fn new(
        path: &'a Path,
        roles: &'a Roles,
        sampler: &'a FrameSampler,
        depth_scale: f64,
        wanted: &'a [Wanted],
    ) -> FrameWork<'a> {
        let i = sampler.deprojector().intrinsics();
        FrameWork {
            path,
            roles,
            sampler,
            depth_scale,
            wanted,
            size: (i.width, i.height),
        }
    }

    fn run(&self, job: Job) -> Done {
        match job {
            Job::Depth { slot, m } => Done::Depth {
                slot,
                cloud: self.sample(slot, &m),
            },
            Job::Color { index, m } => {
                let frame = match self.roles.color.as_ref() {
                    Some(role) => {
                        let at = At {
                            path: self.path,
                            role,
                            index: m.topic_index,
                        };
                        decode_color_frame(m, &at, self.size)
                    }
                    // Colour jobs are made only for the colour role's topic.
                    None => Ok(ColorFrame::Raw(m.data)),
                };
                Done::Color { index, frame }
            }
            Job::Failed(e) => Done::Failed(e),
        }
    }

    /// Decodes, deprojects, crops and samples the depth message of `wanted[slot]`.
    fn sample(&self, slot: usize, m: &RawMessage) -> Result<Sampled, IngestError> {
        let at = At {
            path: self.path,
            role: &self.roles.depth,
            index: m.topic_index,
        };
        let depth = decode_depth_frame(m, &at, self.size)?;
        let d = depth.as_depth(self.depth_scale);
        let Some(w) = self.wanted.get(slot) else {
            return Err(at.value("no chosen frame for this depth message"));
        };
        match self.sampler.sample_with(d, &w.extrinsic) {
            Ok(c) => Ok(Sampled::Cloud(c)),
            Err(CloudError::TooFewPoints { valid, needed }) => {
                Ok(Sampled::TooFewPoints { valid, needed })
            }
            Err(source) => Err(IngestError::Cloud {
                path: self.path.to_path_buf(),
                topic: self.roles.depth.name.clone(),
                index: m.topic_index,
                source: Box::new(source),
            }),
        }
    }
}

/// Decodes and samples every wanted frame; hands each result to `emit` with its index in
/// `wanted`, in that order (one call per wanted frame: a progress count too).
///
/// The per-message work runs on `workers` threads (one: this thread alone) while this thread
/// reads the bag (`pool::map_in_order`); the results are joined here in bag order, so the
/// frames, their order and the first error are the same for any number of workers.
pub fn sample_frames(
    bag: &Bag,
    work: &FrameWork<'_>,
    workers: usize,
    emit: impl FnMut(usize, FrameResult) -> Result<(), IngestError>,
) -> Result<(), IngestError> {
    let (path, roles, wanted) = (work.path, work.roles, work.wanted);
    let mut results = InOrder {
        next: 0,
        done: BTreeMap::new(),
        emit,
    };
    let by_depth: HashMap<usize, usize> = wanted
        .iter()
        .enumerate()
        .map(|(i, w)| (w.depth, i))
        .collect();
    // Every colour message some frame names; whether one is still needed when its turn comes
    // is the join's to say (`ColorJoin::needs`), as the reader runs ahead of the join.
    let colors: HashSet<usize> = wanted.iter().filter_map(|w| w.color).collect();
    let mut join = ColorJoin::new(wanted);
    let mut topics = vec![roles.depth.topic];
    topics.extend(roles.color.iter().map(|c| c.topic));
    // Only the sampled frames' messages are read (a 30 Hz bag sampled at 10 Hz: a third).
    let select: Selector = {
        let depth_topic = roles.depth.topic;
        let depths: HashSet<u64> = by_depth.keys().map(|&d| d as u64).collect();
        let colors: HashSet<u64> = colors.iter().map(|&c| c as u64).collect();
        Arc::new(move |topic, index| {
            let wanted = if topic == depth_topic {
                depths.contains(&index)
            } else {
                colors.contains(&index)
            };
            if wanted { Keep::Whole } else { Keep::Nothing }
        })
    };
    let jobs = bag.messages_selected(&topics, select).filter_map(|m| {
        let m = match m {
            Ok(m) => m,
            Err(e) => return Some(Job::Failed(e.into())),
        };
        let index = m.topic_index as usize;
        if m.topic == roles.depth.topic {
            let slot = *by_depth.get(&index)?;
            Some(Job::Depth { slot, m })
        } else {
            colors.contains(&index).then_some(Job::Color { index, m })
        }
    });
    map_in_order(
        workers,
        jobs,
        |job| work.run(job),
        |done| match done {
            Done::Failed(e) => Err(e),
            Done::Depth { slot, cloud } => {
                let Some(w) = wanted.get(slot) else {
                    return Ok(());
                };
                let cloud = match cloud? {
                    Sampled::Cloud(c) => c,
                    Sampled::TooFewPoints { valid, needed } => {
                        results.put(slot, FrameResult::TooFewPoints { valid, needed })?;
                        if let Some(c) = w.color {
                            join.release(c);
                        }
                        return Ok(());
                    }
                };
                let result = match (w.color, roles.color.as_ref()) {
                    (Some(c), Some(role)) => {
                        let color_at = At {
                            path,
                            role,
                            index: c as u64,
                        };
                        join.cloud(slot, c, cloud, &color_at)?
                    }
                    _ => Some(FrameResult::Cloud {
                        cloud,
                        colors: None,
                    }),
                };
                match result {
                    Some(r) => results.put(slot, r),
                    None => Ok(()),
                }
            }
            Done::Color { index, frame } => {
                let Some(role) = roles.color.as_ref() else {
                    return Ok(());
                };
                if !join.needs(index) {
                    return Ok(());
                }
                let at = At {
                    path,
                    role,
                    index: index as u64,
                };
                join.image(index, frame?, &at, &mut results)
            }
        },
    )?;
    match wanted.get(results.next) {
        None => Ok(()),
        Some(w) => Err(IngestError::Value {
            path: path.to_path_buf(),
            topic: roles.depth.name.clone(),
            index: w.depth as u64,
            message: "the second pass did not find this frame (or its colour) again: \
                      was the bag modified while it was read?"
                .into(),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ingest::roles::Role;

    /// A colour image shorter than its declared size cannot colour a pixel past its end: an
    /// error naming the colour message, not a black point.
    #[test]
    fn a_pixel_outside_the_colour_image_is_an_error() {
        let role = Role {
            topic: 1,
            name: "/camera/color/image_raw".into(),
            kind: Kind::Image,
        };
        let at = At {
            path: Path::new("bag.mcap"),
            role: &role,
            index: 7,
        };
        let img = ColorFrame::Decoded(RgbImage {
            width: 2,
            height: 2,
            data: vec![10, 20, 30, 40, 50, 60],
        });
        assert_eq!(
            colors_of(&[1, 0], &img, &at).unwrap(),
            vec![[40, 50, 60], [10, 20, 30]]
        );
        let e = colors_of(&[0, 3], &img, &at).unwrap_err().to_string();
        assert!(e.contains("bag.mcap"), "{e}");
        assert!(
            e.contains("message 7 of topic /camera/color/image_raw"),
            "{e}"
        );
        assert!(e.contains("pixel 3"), "{e}");
    }
}
