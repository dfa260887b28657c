//! A scripted pick-and-place demonstration: reach, grasp a T-block, carry it, place it, retreat.
//!
//! The TCP pose is gripper-down (R = Rz(yaw) · Rx(π), a near-180° rotation, the pose real
//! tabletop demos spend most of their time in) and moves between waypoints along min-jerk
//! profiles. The block rides with the TCP between grasp and release.
//!
//! The task layout (block, target, clutter) can be moved per episode by an SE(2) of the table
//! ([`EpisodeLayout::moved`]; issue 11, "Build" 4: the paper's seen and novel scenes), and the
//! place target drawn as a marker ([`target_marker`]); the robot's home, the table and the camera
//! stay where they are.

use super::scene::{Scene, SceneBox};
use crate::geometry::{Mat3, Se3, Vec3, mat3_mul, rz, yaw_of};

/// Where the block starts and where it is placed, and where the clutter stands; everything
/// else of an episode is fixed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeLayout {
    pub block_xy: [f64; 2],
    pub block_yaw: f64,
    pub target_xy: [f64; 2],
    pub target_yaw: f64,
    /// Moves the clutter of [`static_scene`] (identity: where it stands in the samples).
    pub clutter: Se3,
}

impl EpisodeLayout {
    /// The layout moved by a rigid motion `g` of the table plane (a rotation about z and a
    /// translation in x, y): block and target positions and yaws, and the clutter.
    pub fn moved(&self, g: &Se3) -> EpisodeLayout {
        let yaw = yaw_of(&g.rotation);
        let xy = |p: [f64; 2]| {
            let q = g.apply_point(&[p[0], p[1], 0.0]);
            [q[0], q[1]]
        };
        EpisodeLayout {
            block_xy: xy(self.block_xy),
            block_yaw: self.block_yaw + yaw,
            target_xy: xy(self.target_xy),
            target_yaw: self.target_yaw + yaw,
            clutter: g.compose(&self.clutter),
        }
    }

    /// The place target's frame on the table: the block's rest pose once placed, on the table.
    pub fn target_frame(&self) -> Se3 {
        Se3::new(
            rz(self.target_yaw),
            [self.target_xy[0], self.target_xy[1], 0.0],
        )
    }
}

/// Gripper width when open / closed on the block's 3 cm bar (m).
pub const GRIPPER_OPEN_M: f64 = 0.08;
pub const GRIPPER_CLOSED_M: f64 = 0.03;
/// Half height of the block: its centre height when it rests on the table (m).
const BLOCK_HALF_Z: f64 = 0.015;
/// Heights of the TCP (fingertip centre) above the table (m).
const HOME: Vec3 = [0.40, 0.0, 0.40];
const HOVER_Z: f64 = 0.18;
const GRASP_Z: f64 = BLOCK_HALF_Z;

/// One waypoint: time as a fraction of the episode, TCP position, yaw, gripper width.
#[derive(Debug, Clone, Copy)]
struct Waypoint {
    at: f64,
    pos: Vec3,
    yaw: f64,
    width: f64,
}

/// The demonstration of one episode.
#[derive(Debug, Clone)]
pub struct Demo {
    pub layout: EpisodeLayout,
    pub duration_s: f64,
    waypoints: Vec<Waypoint>,
    grasp_s: f64,
    release_s: f64,
}

/// State of the robot and the block at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DemoState {
    /// TCP in the base frame.
    pub tcp: Se3,
    pub gripper_width: f64,
    /// Block frame in the base frame.
    pub block: Se3,
}

fn gripper_down(yaw: f64) -> Mat3 {
    let rx_pi = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]];
    mat3_mul(&rz(yaw), &rx_pi)
}

/// Min-jerk profile: 0 -> 1 with zero velocity and acceleration at both ends.
fn min_jerk(s: f64) -> f64 {
    let s = s.clamp(0.0, 1.0);
    s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
}

impl Demo {
    pub fn new(layout: EpisodeLayout, duration_s: f64) -> Demo {
        let [bx, by] = layout.block_xy;
        let [tx, ty] = layout.target_xy;
        let (by_, ty_) = (layout.block_yaw, layout.target_yaw);
        let (o, c) = (GRIPPER_OPEN_M, GRIPPER_CLOSED_M);
        let w = |at, pos, yaw, width| Waypoint {
            at,
            pos,
            yaw,
            width,
        };
        let waypoints = vec![
            w(0.00, HOME, 0.0, o),
            w(0.20, [bx, by, HOVER_Z], by_, o),
            w(0.33, [bx, by, GRASP_Z], by_, o),
            w(0.41, [bx, by, GRASP_Z], by_, c),
            w(0.53, [bx, by, HOVER_Z], by_, c),
            w(0.73, [tx, ty, HOVER_Z], ty_, c),
            w(0.83, [tx, ty, GRASP_Z + 0.002], ty_, c),
            w(0.90, [tx, ty, GRASP_Z + 0.002], ty_, o),
            w(1.00, [tx, ty, 0.25], ty_, o),
        ];
        Demo {
            layout,
            duration_s,
            grasp_s: 0.41 * duration_s,
            release_s: 0.83 * duration_s,
            waypoints,
        }
    }

    fn tcp_at(&self, t: f64) -> (Se3, f64) {
        let f = (t / self.duration_s).clamp(0.0, 1.0);
        let wps = &self.waypoints;
        let mut i = 0;
        while i + 2 < wps.len() && f > wps[i + 1].at {
            i += 1;
        }
        let (a, b) = (wps[i], wps[i + 1]);
        let s = min_jerk((f - a.at) / (b.at - a.at));
        let lerp = |x: f64, y: f64| x + (y - x) * s;
        let pos = [
            lerp(a.pos[0], b.pos[0]),
            lerp(a.pos[1], b.pos[1]),
            lerp(a.pos[2], b.pos[2]),
        ];
        let pose = Se3 {
            rotation: gripper_down(lerp(a.yaw, b.yaw)),
            translation: pos,
        };
        (pose, lerp(a.width, b.width))
    }

    fn block_rest(&self) -> Se3 {
        Se3 {
            rotation: rz(self.layout.block_yaw),
            translation: [
                self.layout.block_xy[0],
                self.layout.block_xy[1],
                BLOCK_HALF_Z,
            ],
        }
    }

    /// Robot and block at time `t` (s from the episode start).
    pub fn state(&self, t: f64) -> DemoState {
        let (tcp, gripper_width) = self.tcp_at(t);
        let block = if t <= self.grasp_s {
            self.block_rest()
        } else {
            // Rigidly attached from the grasp on: block = TCP(t) · TCP(grasp)^-1 · block_rest.
            let (tcp_grasp, _) = self.tcp_at(self.grasp_s);
            let held = tcp_grasp.inverse().compose(&self.block_rest());
            let (tcp_hold, _) = self.tcp_at(t.min(self.release_s));
            tcp_hold.compose(&held)
        };
        DemoState {
            tcp,
            gripper_width,
            block,
        }
    }
}

fn placed(frame: &Se3, center: Vec3, half: Vec3, rgb: [u8; 3]) -> SceneBox {
    SceneBox {
        center: frame.apply_point(&center),
        rotation: frame.rotation,
        half,
        rgb,
        checker_m: 0.0,
    }
}

/// The static part of the scene: table (checkered), floor, and two pieces of clutter.
pub fn static_scene() -> Vec<SceneBox> {
    let b = |center: Vec3, half: Vec3, rgb: [u8; 3], checker_m: f64| SceneBox {
        center,
        rotation: crate::geometry::identity(),
        half,
        rgb,
        checker_m,
    };
    vec![
        b(
            [0.55, 0.0, -0.025],
            [0.45, 0.6, 0.025],
            [170, 140, 100],
            0.1,
        ),
        b([0.55, 0.0, -0.76], [3.0, 3.0, 0.01], [90, 90, 95], 0.0),
        b([0.80, 0.32, 0.04], [0.04, 0.04, 0.04], [40, 90, 200], 0.0),
        b(
            [0.30, -0.35, 0.025],
            [0.06, 0.03, 0.025],
            [60, 160, 70],
            0.0,
        ),
    ]
}

/// Indices of the clutter in [`static_scene`].
const CLUTTER: std::ops::Range<usize> = 2..4;

/// Yellow, unlike anything else in the scene.
const MARKER_RGB: [u8; 3] = [230, 200, 40];
/// Half height of the marker's bars: their tops 2 cm above the table, above the sample crop's
/// floor (`crop_min` z = 0.01 in pipelines/sample.toml), below the placed block's top (3.2 cm).
const MARKER_HALF_Z: f64 = 0.01;

/// The place target drawn on the table: a rectangular frame of four bars around the placed
/// T-block's footprint (x ±0.06, y -0.105…0.015 in the target frame), clear of the open fingers
/// (y ±0.052), with the bar beyond the stem twice as wide so that the frame shows the target's
/// yaw without the 180° ambiguity of a rectangle.
pub fn target_marker(layout: &EpisodeLayout) -> Vec<SceneBox> {
    let frame = layout.target_frame();
    let z = MARKER_HALF_Z;
    let (x_in, y_lo, y_hi) = (0.075, -0.12, 0.065);
    let bars = [
        // Far side of the bar, 1 cm wide.
        ([0.0, y_hi + 0.005, z], [x_in + 0.01, 0.005, z]),
        // Beyond the stem, 2 cm wide.
        ([0.0, y_lo - 0.01, z], [x_in + 0.01, 0.01, z]),
        // The two sides, 1 cm wide.
        (
            [x_in + 0.005, (y_lo + y_hi) / 2.0, z],
            [0.005, (y_hi - y_lo) / 2.0, z],
        ),
        (
            [-x_in - 0.005, (y_lo + y_hi) / 2.0, z],
            [0.005, (y_hi - y_lo) / 2.0, z],
        ),
    ];
    bars.iter()
        .map(|&(center, half)| placed(&frame, center, half, MARKER_RGB))
        .collect()
}

/// Whether two upright boxes (rotations about z, up to a flip of z) overlap, each grown by
/// `margin` / 2: the z ranges, then the separating axes of the two footprints.
fn upright_boxes_overlap(a: &SceneBox, b: &SceneBox, margin: f64) -> bool {
    if (a.center[2] - b.center[2]).abs() > a.half[2] + b.half[2] + margin {
        return false;
    }
    // The xy parts of the box x and y axes (the rotation's first two columns).
    let axes = |r: &Mat3| [[r[0][0], r[1][0]], [r[0][1], r[1][1]]];
    let radius = |b: &SceneBox, n: [f64; 2]| {
        let [u, v] = axes(&b.rotation);
        (n[0] * u[0] + n[1] * u[1]).abs() * b.half[0]
            + (n[0] * v[0] + n[1] * v[1]).abs() * b.half[1]
    };
    let d = [a.center[0] - b.center[0], a.center[1] - b.center[1]];
    !axes(&a.rotation)
        .into_iter()
        .chain(axes(&b.rotation))
        .any(|n| (n[0] * d[0] + n[1] * d[1]).abs() > radius(a, n) + radius(b, n) + margin)
}

/// Whether the target marker of `layout` stays 5 mm clear of everything else near the table:
/// the clutter, the block at rest with the open fingers around it at the grasp, and the placed
/// block with the opening fingers at the release.
pub fn marker_is_clear(layout: &EpisodeLayout) -> bool {
    let demo = Demo::new(*layout, 1.0);
    let marker = target_marker(layout);
    [0.33, 0.90].iter().all(|&t| {
        // Without the table and the floor.
        let scene = layout_scene_at(layout, &demo.state(t), false);
        scene.boxes[2..]
            .iter()
            .all(|b| !marker.iter().any(|m| upright_boxes_overlap(m, b, 0.005)))
    })
}

/// The scene of an episode at one instant: [`static_scene`] with the layout's clutter, the
/// target marker if asked for, the T-block and the gripper. With the identity clutter and no
/// marker it is [`scene_at`]'s scene, box for box.
pub fn layout_scene_at(layout: &EpisodeLayout, state: &DemoState, marker: bool) -> Scene {
    let mut boxes = static_scene();
    if layout.clutter != Se3::identity() {
        for b in &mut boxes[CLUTTER] {
            b.center = layout.clutter.apply_point(&b.center);
            b.rotation = mat3_mul(&layout.clutter.rotation, &b.rotation);
        }
    }
    if marker {
        boxes.extend(target_marker(layout));
    }
    push_task(&mut boxes, state);
    Scene { boxes }
}

/// The full scene at one instant: static part, T-block, and the parallel gripper at the TCP.
pub fn scene_at(state: &DemoState) -> Scene {
    let mut boxes = static_scene();
    push_task(&mut boxes, state);
    Scene { boxes }
}

/// The T-block and the gripper.
fn push_task(boxes: &mut Vec<SceneBox>, state: &DemoState) {
    let block = state.block;
    // T-block: a 12 x 3 cm bar and a 3 x 9 cm stem, 3 cm high; red like Push-T's.
    boxes.push(placed(
        &block,
        [0.0, 0.0, 0.0],
        [0.06, 0.015, BLOCK_HALF_Z],
        [200, 50, 40],
    ));
    boxes.push(placed(
        &block,
        [0.0, -0.06, 0.0],
        [0.015, 0.045, BLOCK_HALF_Z],
        [200, 50, 40],
    ));
    // Gripper in the TCP frame (z towards the fingertips): two fingers, palm, wrist link.
    let tcp = state.tcp;
    let half_w = state.gripper_width / 2.0;
    let grey = [200, 200, 205];
    for side in [-1.0, 1.0] {
        boxes.push(placed(
            &tcp,
            [0.0, side * (half_w + 0.006), -0.022],
            [0.010, 0.006, 0.022],
            grey,
        ));
    }
    boxes.push(placed(&tcp, [0.0, 0.0, -0.064], [0.025, 0.07, 0.02], grey));
    boxes.push(placed(
        &tcp,
        [0.0, 0.0, -0.16],
        [0.04, 0.04, 0.076],
        [235, 235, 235],
    ));
}
