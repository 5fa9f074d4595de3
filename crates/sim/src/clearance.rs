//! Whether the open fingers of a grasp land clear, read from the heightmap alone: both finger
//! footprints, centred at the grasp pixel ± the open offset along θ, must lie inside the tray
//! floor and below the grasp height plus a clearance. A robot has the same heightmap, so the
//! check is no privileged information; the scripted heuristic uses it, and the learner can
//! use it to leave out angles whose fingers would land on something (`agent.finger_clearance`).

use crate::config::SimConfig;
use crate::grasp::grasp_height;
use crate::grid::{Grid, View};
use crate::gripper::Gripper;

/// The geometry the check needs, taken from a simulator config once.
#[derive(Clone, Debug, PartialEq)]
pub struct FingerClearance {
    view: View,
    /// Open finger centre's distance from the grasp pixel, pixels.
    open_px: f32,
    /// Half the finger footprint (thickness along the closing axis, width across), pixels.
    half_thick_px: f32,
    half_wide_px: f32,
    half_floor: f32,
    z_rule: crate::config::ZRule,
    /// Footprint heights must lie below the grasp height plus this, metres.
    pub clearance: f32,
}

impl FingerClearance {
    pub fn new(config: &SimConfig, clearance: f32) -> FingerClearance {
        let res = config.view.resolution();
        let g = &config.gripper;
        FingerClearance {
            view: config.view.clone(),
            open_px: Gripper::open_offset(g) / res,
            half_thick_px: g.finger_size[0] / res / 2.0,
            half_wide_px: g.finger_size[1] / res / 2.0,
            half_floor: config.tray.floor_size / 2.0,
            z_rule: g.z_rule.clone(),
            clearance,
        }
    }

    /// Whether both open fingers of a grasp at (row, col, θ) whose fingertips aim at height
    /// `z` land on the tray floor below `z + clearance` everywhere in their footprints.
    pub fn fingers_clear(&self, heightmap: &Grid<f32>, row: f32, col: f32, theta: f32, z: f32) -> bool {
        let (s, c) = theta.sin_cos();
        let (ti, wi) = (self.half_thick_px.ceil() as i64, self.half_wide_px.ceil() as i64);
        let view = &self.view;
        [-1.0f32, 1.0].iter().all(|side| {
            let (fr, fc) = (row + side * self.open_px * c, col + side * self.open_px * s);
            (-ti..=ti).all(|u| {
                (-wi..=wi).all(|v| {
                    let r = fr + u as f32 * c - v as f32 * s;
                    let cc = fc + u as f32 * s + v as f32 * c;
                    let [x, y] = view.pixel_to_world(r, cc);
                    let inside = (x - view.center[0]).abs() < self.half_floor && (y - view.center[1]).abs() < self.half_floor;
                    inside && heightmap.get_checked(r.round() as i64, cc.round() as i64).is_some_and(|h| *h < z + self.clearance)
                })
            })
        })
    }

    /// `fingers_clear` at the height the simulator's grasp-height rule gives the grasp.
    pub fn grasp_clear(&self, heightmap: &Grid<f32>, row: f32, col: f32, theta: f32) -> bool {
        let z = grasp_height(heightmap, row, col, theta, &self.z_rule);
        self.fingers_clear(heightmap, row, col, theta, z)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A flat floor with one 4-cm-tall block; grasp heights follow the default patch rule.
    fn scene(block: impl Fn(usize, usize) -> bool) -> (SimConfig, Grid<f32>) {
        let cfg = SimConfig::default();
        let n = cfg.view.pixels;
        let mut hm = Grid::filled(n, n, 0.0f32);
        for r in 0..n {
            for c in 0..n {
                if block(r, c) {
                    hm[(r, c)] = 0.04;
                }
            }
        }
        (cfg, hm)
    }

    #[test]
    fn a_narrow_block_is_clear_across_and_blocked_along_its_length() {
        // 2 cm across the rows (6 px), 12 cm along the columns (38 px), centred at (64, 64).
        let (cfg, hm) = scene(|r, c| (61..67).contains(&r) && (45..83).contains(&c));
        let check = FingerClearance::new(&cfg, 0.005);
        // θ = 0 closes along the rows, across the 2-cm side: fingers at ±15 px land on the floor.
        assert!(check.grasp_clear(&hm, 64.0, 64.0, 0.0));
        // θ = π/2 closes along the columns: the fingers land on the block itself.
        assert!(!check.grasp_clear(&hm, 64.0, 64.0, std::f32::consts::FRAC_PI_2));
        // A larger clearance lets a finger land on the block at 4 cm when the grasp aims at 1 cm.
        assert!(FingerClearance::new(&cfg, 0.04).grasp_clear(&hm, 64.0, 64.0, std::f32::consts::FRAC_PI_2));
    }

    #[test]
    fn a_finger_outside_the_tray_floor_is_not_clear() {
        let (cfg, hm) = scene(|_, _| false);
        let check = FingerClearance::new(&cfg, 0.005);
        // The floor is 30 cm of the 40-cm view: rows below 16 are outside it, so a finger
        // 15 px towards row 0 from row 20 lands beyond the wall.
        assert!(!check.grasp_clear(&hm, 20.0, 64.0, 0.0));
        assert!(check.grasp_clear(&hm, 20.0, 64.0, std::f32::consts::FRAC_PI_2));
    }
}
