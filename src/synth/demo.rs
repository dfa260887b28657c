//! A scripted pick-and-place demonstration: reach, grasp a T-block, carry it, place it, retreat.
//!
//! The TCP pose is gripper-down (R = Rz(yaw) · Rx(π), a near-180° rotation, the pose real
//! tabletop demos spend most of their time in) and moves between waypoints along min-jerk
//! profiles. The block rides with the TCP between grasp and release.

use super::scene::{Scene, SceneBox};
use crate::geometry::{Mat3, Se3, Vec3, mat3_mul, rz};

/// Where the block starts and where it is placed; everything else of an episode is fixed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeLayout {
    pub block_xy: [f64; 2],
    pub block_yaw: f64,
    pub target_xy: [f64; 2],
    pub target_yaw: f64,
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

/// The full scene at one instant: static part, T-block, and the parallel gripper at the TCP.
pub fn scene_at(state: &DemoState) -> Scene {
    let mut boxes = static_scene();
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
    Scene { boxes }
}
