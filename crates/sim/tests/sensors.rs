//! Rendering against analytic geometry, the image convention, the action mask and the noise model.

use rand::{Rng, SeedableRng};
use rapier3d::prelude::*;
use sim::config::SimConfig;
use sim::mask::action_mask;
use sim::render::{render, Drawable, TrayLook};
use sim::shape::ObjectShape;
use sim::{BinPickingEnv, GraspEnv, Grid, View};

fn flat_tray() -> TrayLook {
    TrayLook { center: [0.0, 0.0], half_floor: 0.15, wall_slope: 2.7, wall_height: 0.1, color: [0.3; 3] }
}

fn draw(shape: &ObjectShape, pose: Pose) -> sim::render::Frame {
    let mesh = shape.render_mesh();
    render(&View::default(), &flat_tray(), [Drawable { pose, mesh: &mesh, color: [0.9; 3], id: 1 }])
}

/// A cylinder lying along a yawed axis: every pixel well inside its footprint must show
/// the analytic surface height z0 + sqrt(r² − d²) to 1 mm (ray casts got this wrong by cm).
#[test]
fn cylinder_heights_match_the_analytic_surface() {
    let (r, half) = (0.03f32, 0.05f32);
    let shape = ObjectShape::single("cyl", SharedShape::cylinder(half, r));
    let (z0, yaw) = (r, 0.4f32);
    let pose = Pose::from_parts(Vector::new(0.01, -0.02, z0), Rotation::from_rotation_z(yaw));
    let f = draw(&shape, pose);
    let view = View::default();
    let axis = Vector::new(-yaw.sin(), yaw.cos(), 0.0); // parry's cylinder axis y, turned by yaw
    let mut checked = 0;
    for row in 0..view.pixels {
        for col in 0..view.pixels {
            let [x, y] = view.pixel_to_world(row as f32, col as f32);
            let p = Vector::new(x, y, 0.0) - Vector::new(0.01, -0.02, 0.0);
            let along = p.dot(axis);
            let d = (p - along * axis).length();
            if along.abs() < half - 0.004 && d < r - 0.004 {
                let expect = z0 + (r * r - d * d).sqrt();
                let got = f.heightmap[(row, col)];
                assert!((got - expect).abs() < 1e-3, "pixel ({row},{col}): {got} vs {expect}");
                assert_eq!(f.ids[(row, col)], 1);
                checked += 1;
            }
        }
    }
    assert!(checked > 300, "only {checked} pixels checked");
}

/// A random hull in a random pose: each covered pixel equals the lowest upward face plane
/// above it (the top of a convex body), to 1 mm; pixels outside its shadow show the tray.
#[test]
fn hull_heights_match_the_face_planes() {
    let mut rng = rand::rngs::StdRng::seed_from_u64(11);
    for trial in 0..5 {
        let pts: Vec<Vector> = (0..20)
            .map(|_| Vector::new(rng.random_range(-0.04..0.04), rng.random_range(-0.03..0.03), rng.random_range(-0.02..0.02)))
            .collect();
        let hull = SharedShape::convex_hull(&pts).unwrap();
        let poly = hull.as_convex_polyhedron().unwrap().clone();
        let q = Rotation::from_euler(glamx::EulerRot::XYZ, rng.random_range(0.0..6.3), rng.random_range(0.0..6.3), rng.random_range(0.0..6.3));
        let pose = Pose::from_parts(Vector::new(0.02, 0.01, 0.06), q);
        let f = draw(&ObjectShape::single("hull", hull), pose);
        let (verts, tris) = poly.to_trimesh();
        let w: Vec<Vector> = verts.iter().map(|v| pose.transform_point(*v)).collect();
        let centroid = w.iter().copied().sum::<Vector>() / w.len() as f32;
        // Face planes with outward normals.
        let planes: Vec<(Vector, f32)> = tris
            .iter()
            .filter_map(|t| {
                let (a, b, c) = (w[t[0] as usize], w[t[1] as usize], w[t[2] as usize]);
                let mut n = (b - a).cross(c - a).normalize_or_zero();
                if n == Vector::ZERO {
                    return None;
                }
                if n.dot(a - centroid) < 0.0 {
                    n = -n;
                }
                Some((n, n.dot(a)))
            })
            .collect();
        let view = View::default();
        let mut inside = 0;
        for row in 0..view.pixels {
            for col in 0..view.pixels {
                let [x, y] = view.pixel_to_world(row as f32, col as f32);
                // The vertical line through (x, y) meets the hull in [lo, hi] (clip by every plane).
                let (mut lo, mut hi) = (f32::NEG_INFINITY, f32::INFINITY);
                for (n, d) in &planes {
                    let rest = d - n.x * x - n.y * y;
                    if n.z > 1e-6 {
                        hi = hi.min(rest / n.z);
                    } else if n.z < -1e-6 {
                        lo = lo.max(rest / n.z);
                    } else if rest < 0.0 {
                        hi = f32::NEG_INFINITY;
                    }
                }
                let got = f.heightmap[(row, col)];
                if hi - lo > 2e-3 {
                    inside += 1;
                    assert!((got - hi).abs() < 1e-3, "trial {trial} pixel ({row},{col}): {got} vs {hi}");
                } else if hi < lo - 2e-3 {
                    assert_eq!(f.ids[(row, col)], 0, "trial {trial}: pixel ({row},{col}) outside the hull drawn as object");
                }
            }
        }
        assert!(inside > 50, "trial {trial}: only {inside} pixels inside");
    }
}

/// A box at +x, long along x, yawed by +30°: it must appear below the centre (rows grow
/// with x), centred on the middle column, with its long axis turned from +row towards +col.
#[test]
fn image_convention_with_a_known_box() {
    let shape = ObjectShape::single("box", SharedShape::cuboid(0.04, 0.01, 0.01));
    let yaw = 30f32.to_radians();
    let f = draw(&shape, Pose::from_parts(Vector::new(0.05, 0.0, 0.01), Rotation::from_rotation_z(yaw)));
    let view = View::default();
    let px = sim::grid::object_pixels(&f.ids, 1);
    let (mr, mc, angle) = sim::grid::principal_axis(&px);
    let [er, ec] = view.world_to_pixel(0.05, 0.0);
    assert!((mr - er).abs() < 0.5 && (mc - ec).abs() < 0.5, "centroid ({mr},{mc}) vs ({er},{ec})");
    assert!(mr > 63.5 + 10.0, "+x must be towards larger rows");
    assert!((angle - yaw).abs() < 0.05, "long axis at {} rad, expected {yaw}", angle);
    // Heights: top at 2 cm, RGB drawn in the object colour, floor at 0.
    let top = sim::grid::object_top(&f.heightmap, &f.ids, 1);
    assert!((top - 0.02).abs() < 1e-4, "box top {top}");
    assert!(f.heightmap[(64, 20)] == 0.0 && f.ids[(64, 20)] == 0);
}

#[test]
fn mask_is_the_dilated_action_region() {
    let view = View::default();
    let mut h = Grid::filled(128, 128, 0.0f32);
    h[(64, 64)] = 0.02; // one raised pixel in the middle
    h[(5, 5)] = 0.05; // outside the action region: ignored
    h[(16, 100)] = 0.004; // below the 5 mm threshold: ignored
    let m = action_mask(&h, &view, 0.005, 4);
    let on: Vec<(usize, usize)> = (0..128).flat_map(|r| (0..128).map(move |c| (r, c))).filter(|&(r, c)| m[(r, c)]).collect();
    assert_eq!(on.len(), 49, "a radius-4 disk has 49 pixels");
    assert!(on.iter().all(|&(r, c)| ((r as i64 - 64).pow(2) + (c as i64 - 64).pow(2)) <= 16));
    // At the region's corner the disk is clipped to the region.
    let mut h = Grid::filled(128, 128, 0.0f32);
    h[(16, 16)] = 0.02;
    let m = action_mask(&h, &view, 0.005, 4);
    let n = m.data.iter().filter(|&&b| b).count();
    assert_eq!(n, 17, "the quadrant of a radius-4 disk, axes included");
    assert!(!m[(15, 16)] && m[(16, 16)] && m[(20, 16)]);
}

#[test]
fn env_mask_covers_objects_and_only_the_action_region() {
    let mut env = BinPickingEnv::new(SimConfig::default()).unwrap();
    env.reset(3).unwrap();
    let m = env.action_mask();
    let obs = env.observe();
    let view = *env.view();
    for r in 0..128 {
        for c in 0..128 {
            if m[(r, c)] {
                assert!(view.in_action_region(r, c));
            }
            if view.in_action_region(r, c) && obs.heightmap[(r, c)] > 0.005 {
                assert!(m[(r, c)], "raised pixel ({r},{c}) not in mask");
            }
        }
    }
    assert!(m.data.iter().any(|&b| b));
}

#[test]
fn depth_noise_model_drops_and_perturbs_reproducibly() {
    let mut cfg = SimConfig::default();
    cfg.camera.noise_std = 0.002;
    cfg.camera.dropout = 0.1;
    let mut env = BinPickingEnv::new(cfg.clone()).unwrap();
    env.reset(5).unwrap();
    let noisy = env.observe().heightmap.clone();
    let mut clean_env = BinPickingEnv::new(SimConfig::default()).unwrap();
    clean_env.reset(5).unwrap();
    let clean = &clean_env.observe().heightmap;
    let n = clean.data.len() as f32;
    let zeros = noisy.data.iter().zip(&clean.data).filter(|(a, b)| **a == 0.0 && **b > 0.01).count() as f32;
    let raised = clean.data.iter().filter(|b| **b > 0.01).count() as f32;
    assert!((zeros / raised - 0.1).abs() < 0.03, "dropout fraction {}", zeros / raised);
    let diffs: Vec<f32> = noisy.data.iter().zip(&clean.data).filter(|(a, b)| **a > 0.0 && **b > 0.01).map(|(a, b)| a - b).collect();
    let sd = (diffs.iter().map(|d| d * d).sum::<f32>() / diffs.len() as f32).sqrt();
    assert!((sd - 0.002).abs() < 3e-4, "noise sd {sd}");
    assert!(n > 0.0);
    let mut again = BinPickingEnv::new(cfg).unwrap();
    again.reset(5).unwrap();
    assert_eq!(again.observe().heightmap, noisy, "noise must be seeded by the episode");
}
