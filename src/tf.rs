//! A `/tf_static` + `/tf` buffer: the camera extrinsic when `extrinsics = "tf"` (ARCHITECTURE.md,
//! "Input contract: Extrinsics"). Pure logic on frame names, stamps and poses.
//!
//! Conventions and decisions:
//! - An edge is parent -> child with `T_parent_child` (p_parent = T p_child), as a
//!   `geometry_msgs/TransformStamped` carries it (header.frame_id = parent, child_frame_id =
//!   child). As in tf2, every frame has at most one parent: the tree is stored child -> edge.
//! - Frame names are compared after stripping one leading '/' (tf2 does the same on insert;
//!   ROS 1 era bags write "/base_link").
//! - Static edges are timeless. Dynamic edges are [`PoseTrack`]s read with [`pose_at`] at the
//!   lookup time: interpolated (lerp + slerp) between the samples around t when both are within
//!   `max_age_ns`, else as-of within `max_age_ns`; never extrapolated.
//! - Re-adding an edge: a static edge replaces the child's edge (latched `/tf_static` is
//!   re-published, and the newest value wins); a dynamic sample is added to the child's track, and
//!   a repeated stamp replaces the earlier value. If a child's parent or its kind (static vs
//!   dynamic) changes, the newest add wins and the old edge is forgotten (counted in
//!   [`TfBuffer::replaced_edges`]): a tree, not a history of trees.
//! - Only the edges on the path between the two frames are evaluated, so a stale edge above their
//!   common ancestor does not fail the lookup.
//! - `lookup(f, f, ..)` is the identity for any non-empty name, as in tf2.

use crate::geometry::Se3;
use crate::sync::{Miss, PoseTrack, SyncParams, pose_at};
use std::collections::{HashMap, HashSet};
use thiserror::Error;

/// Why a transform could not be looked up. Every variant names the frames involved.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum TfError {
    /// An empty frame name (e.g. a CameraInfo without `frame_id`).
    #[error("tf lookup {target_frame} <- {source_frame}: empty {role} frame name")]
    EmptyFrame {
        role: &'static str,
        target_frame: String,
        source_frame: String,
    },
    /// A frame that no transform mentions.
    #[error(
        "tf lookup {target_frame} <- {source_frame}: {role} frame '{frame}' is in no transform (known frames: {known})"
    )]
    UnknownFrame {
        role: &'static str,
        frame: String,
        target_frame: String,
        source_frame: String,
        known: String,
    },
    /// Both frames exist but lie in different trees.
    #[error(
        "tf lookup {target_frame} <- {source_frame}: not connected ('{target_frame}' has root '{target_root}', '{source_frame}' has root '{source_root}')"
    )]
    NotConnected {
        target_frame: String,
        source_frame: String,
        target_root: String,
        source_root: String,
    },
    /// Walking up from `frame` came back to it (a malformed tree).
    #[error(
        "tf lookup {target_frame} <- {source_frame}: the parent chain of '{frame}' has a cycle"
    )]
    Cycle {
        frame: String,
        target_frame: String,
        source_frame: String,
    },
    /// A dynamic edge on the path has no usable sample at the lookup time.
    #[error(
        "tf lookup {target_frame} <- {source_frame}: link {parent} -> {child} at t = {t_ns} ns: {miss}"
    )]
    Link {
        parent: String,
        child: String,
        t_ns: i64,
        miss: Miss,
        target_frame: String,
        source_frame: String,
    },
}

impl TfError {
    /// A short, stable name of what failed, for drop counts: `unknown frame 'world'`,
    /// `link camera_link -> camera_color_optical_frame: stale (>100 ms)`. One lookup pair fails
    /// in few ways, so counting by it keeps the summary short; the full text (stamps, known
    /// frames) is the example kept beside the count.
    pub fn category(&self, max_age_ns: i64) -> String {
        match self {
            TfError::EmptyFrame { role, .. } => format!("empty {role} frame name"),
            TfError::UnknownFrame { frame, .. } => format!("unknown frame '{frame}'"),
            TfError::NotConnected { .. } => "frames not connected".to_string(),
            TfError::Cycle { frame, .. } => format!("cycle above '{frame}'"),
            TfError::Link {
                parent,
                child,
                miss,
                ..
            } => match miss {
                Miss::NoSample => format!("link {parent} -> {child}: no sample at or before"),
                Miss::Stale { .. } => format!(
                    "link {parent} -> {child}: stale (>{} ms)",
                    max_age_ns as f64 / 1e6
                ),
            },
        }
    }
}

/// The transform from a frame to its parent.
#[derive(Debug, Clone)]
enum Link {
    Static(Se3),
    Dynamic(PoseTrack),
}

#[derive(Debug, Clone)]
struct Edge {
    parent: String,
    link: Link,
}

/// The transform tree of one bag.
#[derive(Debug, Clone, Default)]
pub struct TfBuffer {
    /// child -> its edge to its parent.
    edges: HashMap<String, Edge>,
    /// Every frame seen as parent or child.
    frames: HashSet<String>,
    replaced: u64,
}

/// One leading '/' removed.
fn norm_frame(name: &str) -> &str {
    name.strip_prefix('/').unwrap_or(name)
}

/// A frame's chain of ancestors, starting with itself, ending at its root.
type Chain = Vec<String>;

impl TfBuffer {
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds `T_parent_child` (p_parent = T p_child) at `stamp_ns`; `is_static` for `/tf_static`
    /// (the stamp is then ignored). See the module docs for re-adds.
    pub fn add(&mut self, parent: &str, child: &str, stamp_ns: i64, t: Se3, is_static: bool) {
        let (parent, child) = (norm_frame(parent), norm_frame(child));
        self.frames.insert(parent.to_owned());
        self.frames.insert(child.to_owned());
        let fresh = |parent: &str| {
            let link = if is_static {
                Link::Static(t)
            } else {
                Link::Dynamic(PoseTrack::new(vec![(stamp_ns, t)]))
            };
            Edge {
                parent: parent.to_owned(),
                link,
            }
        };
        match self.edges.get_mut(child) {
            None => {
                self.edges.insert(child.to_owned(), fresh(parent));
            }
            Some(edge) => {
                let same_parent = edge.parent == parent;
                match (&mut edge.link, is_static) {
                    (Link::Dynamic(track), false) if same_parent => track.insert(stamp_ns, t),
                    (Link::Static(old), true) if same_parent => *old = t,
                    _ => {
                        *edge = fresh(parent);
                        self.replaced = self.replaced.saturating_add(1);
                    }
                }
            }
        }
    }

    /// How many times an add changed a child's parent or its static/dynamic kind.
    pub fn replaced_edges(&self) -> u64 {
        self.replaced
    }

    /// Whether any transform mentions `frame`.
    pub fn has_frame(&self, frame: &str) -> bool {
        self.frames.contains(norm_frame(frame))
    }

    /// The parent of `frame`, if it has one.
    pub fn parent_of(&self, frame: &str) -> Option<&str> {
        self.edges.get(norm_frame(frame)).map(|e| e.parent.as_str())
    }

    /// Whether `frame`'s edge to its parent is static (`None` for a root or unknown frame).
    pub fn is_static(&self, frame: &str) -> Option<bool> {
        self.edges
            .get(norm_frame(frame))
            .map(|e| matches!(e.link, Link::Static(_)))
    }

    /// Number of edges (frames with a parent).
    pub fn len(&self) -> usize {
        self.edges.len()
    }

    pub fn is_empty(&self) -> bool {
        self.edges.is_empty()
    }

    /// `frame`, its parent, ..., its root; `None` on a cycle.
    fn chain(&self, frame: &str) -> Option<Chain> {
        let mut chain = vec![frame.to_owned()];
        let mut cur = frame;
        while let Some(edge) = self.edges.get(cur) {
            // A chain longer than the number of edges must repeat a frame.
            if chain.len() > self.edges.len() {
                return None;
            }
            chain.push(edge.parent.clone());
            cur = edge.parent.as_str();
        }
        Some(chain)
    }

    /// `T_ancestor_frame` for `chain[..=upto]`: the product of the edges from `chain[0]` up to
    /// `chain[upto]` (identity for `upto = 0`), each evaluated at `t_ns`.
    fn to_ancestor(
        &self,
        chain: &[String],
        upto: usize,
        t_ns: i64,
        params: &SyncParams,
        names: (&str, &str),
    ) -> Result<Se3, TfError> {
        let mut acc = Se3::identity();
        for child in chain.iter().take(upto) {
            let Some(edge) = self.edges.get(child) else {
                continue; // unreachable: every chain entry but the root has an edge
            };
            let t_parent_child = match &edge.link {
                Link::Static(t) => *t,
                Link::Dynamic(track) => {
                    pose_at(track, t_ns, params).map_err(|miss| TfError::Link {
                        parent: edge.parent.clone(),
                        child: child.clone(),
                        t_ns,
                        miss,
                        target_frame: names.0.to_owned(),
                        source_frame: names.1.to_owned(),
                    })?
                }
            };
            acc = t_parent_child.compose(&acc);
        }
        Ok(acc)
    }

    /// `T_target_source`: maps points in `source` to `target` (e.g. base <- camera optical frame),
    /// `p_target = T p_source`, with every dynamic edge on the path evaluated at `t_ns` within
    /// `max_age_ns`. Walks up from both frames to their common ancestor.
    pub fn lookup(
        &self,
        target: &str,
        source: &str,
        t_ns: i64,
        max_age_ns: i64,
    ) -> Result<Se3, TfError> {
        let (target, source) = (norm_frame(target), norm_frame(source));
        let names = (target, source);
        let owned = || (target.to_owned(), source.to_owned());
        for (role, frame) in [("target", target), ("source", source)] {
            if frame.is_empty() {
                let (target_frame, source_frame) = owned();
                return Err(TfError::EmptyFrame {
                    role,
                    target_frame,
                    source_frame,
                });
            }
        }
        if target == source {
            return Ok(Se3::identity());
        }
        for (role, frame) in [("target", target), ("source", source)] {
            if !self.frames.contains(frame) {
                let mut known: Vec<&str> = self.frames.iter().map(String::as_str).collect();
                known.sort_unstable();
                let (target_frame, source_frame) = owned();
                return Err(TfError::UnknownFrame {
                    role,
                    frame: frame.to_owned(),
                    target_frame,
                    source_frame,
                    known: known.join(", "),
                });
            }
        }
        let cycle = |frame: &str| {
            let (target_frame, source_frame) = owned();
            TfError::Cycle {
                frame: frame.to_owned(),
                target_frame,
                source_frame,
            }
        };
        let tc = self.chain(target).ok_or_else(|| cycle(target))?;
        let sc = self.chain(source).ok_or_else(|| cycle(source))?;
        // The lowest common ancestor: the first frame of the target's chain that is also in the
        // source's chain.
        let in_source: HashMap<&str, usize> = sc
            .iter()
            .enumerate()
            .map(|(i, f)| (f.as_str(), i))
            .collect();
        let common = tc
            .iter()
            .enumerate()
            .find_map(|(i, f)| in_source.get(f.as_str()).map(|&j| (i, j)));
        let Some((ti, si)) = common else {
            let root = |c: &Chain| c.last().cloned().unwrap_or_default();
            let (target_frame, source_frame) = owned();
            return Err(TfError::NotConnected {
                target_frame,
                source_frame,
                target_root: root(&tc),
                source_root: root(&sc),
            });
        };
        let params = SyncParams {
            rate_hz: 1.0, // unused by pose_at
            max_age_ns,
            interpolate_poses: true,
        };
        let anc_source = self.to_ancestor(&sc, si, t_ns, &params, names)?;
        let anc_target = self.to_ancestor(&tc, ti, t_ns, &params, names)?;
        Ok(anc_target.inverse().compose(&anc_source))
    }
}
