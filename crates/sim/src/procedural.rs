//! The built-in object generator: graspable everyday-sized shapes (each fits an 8.5 cm opening,
//! the default until stop 54, and so the 10 cm one since).
//! Sizes follow physics-notes §1 (the set that gave the heuristic 91–94 %).

use rand::Rng;
use rapier3d::prelude::*;
use std::f32::consts::FRAC_PI_2;

use crate::shape::{ObjectShape, Part};

/// The kinds the generator makes, each equally likely.
pub const KINDS: [&str; 7] = ["box", "cylinder", "capsule", "hull", "l_shape", "t_shape", "dumbbell"];

fn cm<R: Rng>(rng: &mut R, lo: f32, hi: f32) -> f32 {
    rng.random_range(lo..=hi) * 0.01
}

fn part(t: Vector, shape: SharedShape) -> Part {
    Part { pose: Pose::from_translation(t), shape }
}

/// One random object. Its resting pose is part of the shape (a random axis-aligned turn),
/// so a yaw-only drop still shows standing and lying cylinders, boxes on every face, etc.
pub fn random_object<R: Rng>(rng: &mut R) -> ObjectShape {
    let kind = KINDS[rng.random_range(0..KINDS.len())];
    let shape = match kind {
        "box" => ObjectShape::single(
            kind,
            SharedShape::cuboid(cm(rng, 2.0, 8.0) / 2.0, cm(rng, 2.0, 6.0) / 2.0, cm(rng, 2.0, 5.0) / 2.0),
        ),
        "cylinder" => ObjectShape::single(kind, SharedShape::cylinder(cm(rng, 2.0, 8.0) / 2.0, cm(rng, 1.0, 3.0))),
        "capsule" => ObjectShape::single(kind, SharedShape::capsule_y(cm(rng, 2.0, 6.0) / 2.0, cm(rng, 1.0, 2.0))),
        "hull" => {
            let axes = Vector::new(cm(rng, 1.0, 4.0), cm(rng, 1.0, 3.0), cm(rng, 1.0, 2.5));
            loop {
                let pts: Vec<Vector> = (0..14)
                    .map(|_| {
                        // A uniform direction (normalised Gaussian) scaled onto the ellipsoid.
                        let d = loop {
                            let v = Vector::new(
                                rng.random_range(-1.0..1.0),
                                rng.random_range(-1.0..1.0),
                                rng.random_range(-1.0..1.0),
                            );
                            let n = v.length();
                            if n > 0.1 && n <= 1.0 {
                                break v / n;
                            }
                        };
                        d * axes
                    })
                    .collect();
                if let Some(h) = SharedShape::convex_hull(&pts) {
                    break ObjectShape::single(kind, h);
                }
            }
        }
        "l_shape" | "t_shape" => {
            // A bar and a stem, both boxes of the same thickness.
            let thick = cm(rng, 2.0, 3.5) / 2.0;
            let bar = cm(rng, 6.0, 10.0) / 2.0;
            let stem = cm(rng, 3.0, 6.0) / 2.0;
            let w = cm(rng, 1.5, 2.5) / 2.0;
            let stem_y = if kind == "l_shape" { -bar + w } else { 0.0 };
            ObjectShape {
                name: kind.into(),
                parts: vec![
                    part(Vector::ZERO, SharedShape::cuboid(w, bar, thick)),
                    part(Vector::new(w + stem, stem_y, 0.0), SharedShape::cuboid(stem, w, thick)),
                ],
            }
        }
        _ => {
            // Dumbbell: a round bar between two discs, all along y.
            let bar_r = cm(rng, 0.7, 1.1);
            let bar_half = cm(rng, 6.0, 9.0) / 2.0;
            let disc_r = cm(rng, 1.6, 2.4);
            let disc_half = cm(rng, 1.0, 2.0) / 2.0;
            let end = bar_half + disc_half;
            ObjectShape {
                name: kind.into(),
                parts: vec![
                    part(Vector::ZERO, SharedShape::cylinder(bar_half, bar_r)),
                    part(Vector::new(0.0, end, 0.0), SharedShape::cylinder(disc_half, disc_r)),
                    part(Vector::new(0.0, -end, 0.0), SharedShape::cylinder(disc_half, disc_r)),
                ],
            }
        }
    };
    let rest = match rng.random_range(0..3) {
        0 => Rotation::IDENTITY,
        1 => Rotation::from_rotation_x(FRAC_PI_2),
        _ => Rotation::from_rotation_y(FRAC_PI_2),
    };
    shape.rotated(rest)
}
