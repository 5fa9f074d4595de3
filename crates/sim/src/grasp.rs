//! One grasp attempt: approach above the target, descend with a contact-force stop, close,
//! lift, and judge success by how far an object rose. Also the rule that turns the agent's
//! (x, y, θ) into a grasp height, since the agent never outputs z.

use rapier3d::prelude::*;
use serde::Serialize;
use std::collections::BTreeSet;

use crate::config::ZRule;
use crate::grid::Grid;
use crate::gripper::Gripper;
use crate::scene::Scene;

/// What happened in one attempt, physically.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct GraspReport {
    pub success: bool,
    /// The id of the lifted object (removed from the scene).
    pub object: Option<u16>,
    pub object_name: Option<String>,
    /// A finger touched the tray or an object on the way down, or the tray while closing.
    pub collision: bool,
    pub hit_tray: bool,
    pub hit_objects: Vec<u16>,
    /// The descent stopped early because the fingers pressed on something.
    pub stopped_by_force: bool,
    /// The fingers closed completely: nothing was between them.
    pub closed_empty: bool,
    /// Fingertip height aimed at, and reached.
    pub target_z: f32,
    pub reached_z: f32,
    /// Simulated time and physics steps, including the settle afterwards.
    pub sim_s: f32,
    pub steps: usize,
}

/// Contacts of the fingers this step: (vertical force in N, touched tray, touched object ids).
fn finger_contacts(scene: &Scene, objects: &mut BTreeSet<u16>) -> (f32, bool) {
    let dt = scene.world.integration_parameters.dt;
    let mut vertical = 0.0;
    let mut tray = false;
    for fc in scene.gripper.finger_colliders {
        for pair in scene.world.narrow_phase.contact_pairs_with(fc) {
            if !pair.has_any_active_contact() {
                continue;
            }
            let other = if pair.collider1 == fc { pair.collider2 } else { pair.collider1 };
            vertical += pair.total_impulse().z.abs() / dt;
            if scene.tray_colliders.contains(&other) {
                tray = true;
            } else if let Some(i) = scene.object_index(other) {
                objects.insert(scene.objects[i].id);
            }
        }
    }
    (vertical, tray)
}

impl Scene {
    /// Executes a top-down grasp with the fingertips aimed at height `z` at (x, y), closing
    /// along the direction θ (yaw; θ = 0 closes along world x).
    pub fn grasp(&mut self, x: f32, y: f32, z: f32, theta: f32) -> GraspReport {
        let g = self.config.gripper.clone();
        let hz = self.config.physics.rate_hz;
        let dt = 1.0 / hz;
        let depth = Gripper::tip_depth(&g);
        let start_steps = self.steps;
        let before: Vec<f32> = self.objects.iter().map(|o| self.world.bodies[o.body].translation().z).collect();
        let gripper = self.gripper.clone();

        // Approach: teleport above the target, fingers open.
        gripper.teleport(&mut self.world, Vector::new(x, y, z + g.approach_height + depth), theta);
        gripper.set_closing(&mut self.world, false);

        // Descend, fast then slow, stopping early when the fingers press on something.
        let mut touched = BTreeSet::new();
        let mut hit_tray = false;
        let mut stopped_by_force = false;
        let target_palm = z + depth;
        let mut palm_z = z + g.approach_height + depth;
        let max_steps = ((g.approach_height / g.descend_slow_speed) * hz).ceil() as usize + 10;
        for _ in 0..max_steps {
            if palm_z <= target_palm {
                break;
            }
            let speed = if palm_z - target_palm > g.slow_zone { g.descend_speed } else { g.descend_slow_speed };
            palm_z = (palm_z - speed * dt).max(target_palm);
            gripper.move_palm(&mut self.world, Vector::new(x, y, palm_z));
            self.step();
            let (force, tray) = finger_contacts(self, &mut touched);
            hit_tray |= tray;
            if force > g.stop_force {
                stopped_by_force = true;
                break;
            }
        }
        let reached_z = gripper.palm_position(&self.world).z - depth;
        let palm_at = gripper.palm_position(&self.world);
        gripper.move_palm(&mut self.world, palm_at);

        // Close until both fingers have stopped moving for a few steps.
        gripper.set_closing(&mut self.world, true);
        let close_limit = ((g.max_opening / g.close_speed) * hz).ceil() as usize + 48;
        let mut still = 0;
        let mut last = gripper.opening(&self.world);
        let mut ignore = BTreeSet::new();
        for _ in 0..close_limit {
            gripper.move_palm(&mut self.world, palm_at);
            self.step();
            hit_tray |= finger_contacts(self, &mut ignore).1;
            let now = gripper.opening(&self.world);
            still = if (now - last).abs() < 5e-5 { still + 1 } else { 0 };
            last = now;
            if still >= 8 {
                break;
            }
        }

        // Lift, unless the fingers closed on nothing.
        let closed_empty = last < 2e-3;
        if !closed_empty {
            let lift_steps = (g.lift_height / g.lift_speed * hz).ceil() as usize;
            let hold_steps = (g.hold_s * hz).ceil() as usize;
            for k in 1..=lift_steps + hold_steps {
                let up = (k.min(lift_steps) as f32 / lift_steps as f32) * g.lift_height;
                gripper.move_palm(&mut self.world, palm_at + Vector::new(0.0, 0.0, up));
                self.step();
            }
        }

        // Success: the object that rose the most, if it rose enough. It leaves the scene.
        let mut best: Option<(usize, f32)> = None;
        for (i, o) in self.objects.iter().enumerate() {
            let rise = self.world.bodies[o.body].translation().z - before[i];
            if rise > g.success_rise && best.is_none_or(|(_, r)| rise > r) {
                best = Some((i, rise));
            }
        }
        let lifted = best.map(|(i, _)| self.remove_object(i));
        self.park_gripper();
        let settle_max = self.config.physics.settle_max_attempt_s;
        self.settle(settle_max);

        let hit_objects: Vec<u16> = touched.into_iter().collect();
        let steps = (self.steps - start_steps) as usize;
        GraspReport {
            success: lifted.is_some(),
            object: lifted.as_ref().map(|o| o.id),
            object_name: lifted.map(|o| o.name),
            collision: hit_tray || !hit_objects.is_empty(),
            hit_tray,
            hit_objects,
            stopped_by_force,
            closed_empty,
            target_z: z,
            reached_z,
            sim_s: steps as f32 * dt,
            steps,
        }
    }
}

/// The grasp height (fingertip z) for a grasp at heightmap pixel (row, col) with angle θ.
pub fn grasp_height(heightmap: &Grid<f32>, row: f32, col: f32, theta: f32, rule: &ZRule) -> f32 {
    let (r0, c0) = (row.round() as i64, col.round() as i64);
    let at = |r: i64, c: i64| {
        let r = r.clamp(0, heightmap.rows as i64 - 1) as usize;
        let c = c.clamp(0, heightmap.cols as i64 - 1) as usize;
        heightmap[(r, c)]
    };
    match *rule {
        ZRule::Patch { half, offset, min } => {
            let h = half as i64;
            let mut sum = 0.0;
            let mut n = 0.0;
            for dr in -h..=h {
                for dc in -h..=h {
                    sum += at(r0 + dr, c0 + dc);
                    n += 1.0;
                }
            }
            (sum / n - offset).max(min)
        }
        ZRule::Strip { length, width, offset, min } => {
            // Sample the strip in its own frame: u along the closing direction, v across it.
            let (s, c) = theta.sin_cos();
            let mut vals = Vec::with_capacity(length * width);
            for i in 0..length {
                for j in 0..width {
                    let u = i as f32 - (length as f32 - 1.0) / 2.0;
                    let v = j as f32 - (width as f32 - 1.0) / 2.0;
                    let r = row + u * c - v * s;
                    let cc = col + u * s + v * c;
                    vals.push(at(r.round() as i64, cc.round() as i64));
                }
            }
            vals.sort_by(|a, b| b.total_cmp(a));
            let pick = &vals[2.min(vals.len() - 1)..12.min(vals.len())];
            let mean = if pick.is_empty() { vals[0] } else { pick.iter().sum::<f32>() / pick.len() as f32 };
            (mean - offset).max(min)
        }
    }
}
