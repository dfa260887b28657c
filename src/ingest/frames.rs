//! Pass 2 over a bag: decode the depth (and colour) messages that ticks chose, deproject, crop,
//! sample, and colour the sampled points.
//!
//! Depth and colour of one tick may arrive in either order; a sampled cloud (N points) waits
//! for its colour image, and a decoded colour image waits only while a chosen depth frame still
//! needs it, so memory holds a few frames at most.

use std::collections::HashMap;
use std::path::Path;

use super::IngestError;
use super::roles::{Kind, Roles};
use crate::bag::Bag;
use crate::cloud::{CloudError, Depth, Extrinsic, FrameSampler, SampledCloud};
use crate::msg::{
    CompressedImage, DepthData, Image, RgbImage, RosMessage, decode_color, decode_compressed_color,
    decode_compressed_depth, decode_depth,
};

/// One chosen depth frame: which messages, and the extrinsic at its stamp.
#[derive(Debug, Clone)]
pub struct Wanted {
    /// Index of the depth message in its stream.
    pub depth: usize,
    /// Index of the colour message in its stream, when the pipeline has colour.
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
    TooFewPoints,
}

fn colors_of(cloud: &SampledCloud, img: &RgbImage) -> Vec<[u8; 3]> {
    cloud
        .pixel
        .iter()
        .map(|&p| {
            let i = p as usize * 3;
            match img.data.get(i..i + 3) {
                Some(c) => [c[0], c[1], c[2]],
                None => [0, 0, 0],
            }
        })
        .collect()
}

/// Decodes and samples every wanted frame; results in the order of `wanted`.
pub fn sample_frames(
    bag: &Bag,
    path: &Path,
    roles: &Roles,
    sampler: &FrameSampler,
    depth_scale: f64,
    wanted: &[Wanted],
    mut on_frame: impl FnMut(),
) -> Result<Vec<FrameResult>, IngestError> {
    let mut results: Vec<Option<FrameResult>> = vec![None; wanted.len()];
    let by_depth: HashMap<usize, usize> = wanted
        .iter()
        .enumerate()
        .map(|(i, w)| (w.depth, i))
        .collect();
    // How many wanted frames still need each colour message.
    let mut color_need: HashMap<usize, usize> = HashMap::new();
    for w in wanted {
        if let Some(c) = w.color {
            *color_need.entry(c).or_default() += 1;
        }
    }
    let mut colors_ready: HashMap<usize, RgbImage> = HashMap::new();
    let mut clouds_waiting: HashMap<usize, (usize, SampledCloud)> = HashMap::new(); // slot -> (colour idx, cloud)
    let (mut depth_i, mut color_i) = (0usize, 0usize);
    let mut topics = vec![roles.depth.topic];
    if let Some(c) = &roles.color {
        topics.push(c.topic);
    }
    let (w_img, h_img) = {
        let i = sampler.deprojector().intrinsics();
        (i.width, i.height)
    };
    for m in bag.messages_of(&topics) {
        let m = m?;
        if m.topic == roles.depth.topic {
            let index = depth_i;
            depth_i += 1;
            let Some(&slot) = by_depth.get(&index) else {
                continue;
            };
            let at_err = |source| IngestError::Message {
                path: path.to_path_buf(),
                topic: roles.depth.name.clone(),
                index: index as u64,
                source: Box::new(source),
            };
            let depth = match roles.depth.kind {
                Kind::Image => decode_depth(&Image::decode(&m.data).map_err(at_err)?),
                _ => decode_compressed_depth(&CompressedImage::decode(&m.data).map_err(at_err)?),
            }
            .map_err(at_err)?;
            if (depth.width, depth.height) != (w_img, h_img) {
                return Err(IngestError::Value {
                    path: path.to_path_buf(),
                    topic: roles.depth.name.clone(),
                    index: index as u64,
                    message: format!(
                        "depth is {}x{} but CameraInfo says {w_img}x{h_img}",
                        depth.width, depth.height
                    ),
                });
            }
            let d = match &depth.data {
                DepthData::U16(v) => Depth::U16 {
                    data: v,
                    depth_scale,
                },
                DepthData::F32(v) => Depth::F32(v),
            };
            on_frame();
            let cloud = match sampler.sample_with(d, &wanted[slot].extrinsic) {
                Ok(c) => c,
                Err(CloudError::TooFewPoints { .. }) => {
                    results[slot] = Some(FrameResult::TooFewPoints);
                    if let Some(c) = wanted[slot].color {
                        release(&mut color_need, &mut colors_ready, c);
                    }
                    continue;
                }
                Err(source) => {
                    return Err(IngestError::Cloud {
                        path: path.to_path_buf(),
                        topic: roles.depth.name.clone(),
                        index: index as u64,
                        source: Box::new(source),
                    });
                }
            };
            match wanted[slot].color {
                None => {
                    results[slot] = Some(FrameResult::Cloud {
                        cloud,
                        colors: None,
                    })
                }
                Some(c) => match colors_ready.get(&c) {
                    Some(img) => {
                        let colors = Some(colors_of(&cloud, img));
                        results[slot] = Some(FrameResult::Cloud { cloud, colors });
                        release(&mut color_need, &mut colors_ready, c);
                    }
                    None => {
                        clouds_waiting.insert(slot, (c, cloud));
                    }
                },
            }
        } else {
            let index = color_i;
            color_i += 1;
            if !color_need.contains_key(&index) {
                continue;
            }
            let Some(role) = roles.color.as_ref() else {
                continue;
            };
            let at_err = |source| IngestError::Message {
                path: path.to_path_buf(),
                topic: role.name.clone(),
                index: index as u64,
                source: Box::new(source),
            };
            let img = match role.kind {
                Kind::Image => decode_color(&Image::decode(&m.data).map_err(at_err)?),
                _ => decode_compressed_color(&CompressedImage::decode(&m.data).map_err(at_err)?),
            }
            .map_err(at_err)?;
            if (img.width, img.height) != (w_img, h_img) {
                return Err(IngestError::Value {
                    path: path.to_path_buf(),
                    topic: role.name.clone(),
                    index: index as u64,
                    message: format!(
                        "colour is {}x{} but depth is {w_img}x{h_img}: colour must be registered \
                         to depth (e.g. aligned_depth_to_color) to colour the points",
                        img.width, img.height
                    ),
                });
            }
            let waiting: Vec<usize> = clouds_waiting
                .iter()
                .filter(|(_, (c, _))| *c == index)
                .map(|(slot, _)| *slot)
                .collect();
            for slot in waiting {
                if let Some((_, cloud)) = clouds_waiting.remove(&slot) {
                    let colors = Some(colors_of(&cloud, &img));
                    results[slot] = Some(FrameResult::Cloud { cloud, colors });
                    if let Some(n) = color_need.get_mut(&index) {
                        *n -= 1;
                    }
                }
            }
            if color_need.get(&index).is_some_and(|n| *n > 0) {
                colors_ready.insert(index, img);
            } else {
                color_need.remove(&index);
            }
        }
    }
    results
        .into_iter()
        .enumerate()
        .map(|(slot, r)| {
            r.ok_or_else(|| IngestError::Value {
                path: path.to_path_buf(),
                topic: roles.depth.name.clone(),
                index: wanted[slot].depth as u64,
                message: "the second pass did not find this frame (or its colour) again: \
                          was the bag modified while it was read?"
                    .into(),
            })
        })
        .collect()
}

fn release(need: &mut HashMap<usize, usize>, ready: &mut HashMap<usize, RgbImage>, c: usize) {
    if let Some(n) = need.get_mut(&c) {
        *n = n.saturating_sub(1);
        if *n == 0 {
            need.remove(&c);
            ready.remove(&c);
        }
    }
}
