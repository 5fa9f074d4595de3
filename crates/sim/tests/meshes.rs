//! Mesh loading: rescaling, compounds, and every kind of bad file reported by path.

use sim::mesh::{load_dir, load_obj, paper_scale, paper_scale_padded, MAX_AABB_VOLUME, MAX_SECOND_EDGE, MIN_EDGE};
use sim::{BinPickingEnv, GraspEnv, SimConfig};
use std::path::{Path, PathBuf};

/// A fresh folder under the system's temp dir, removed again when the test ends (pass or fail).
struct TempDir(PathBuf);

impl std::ops::Deref for TempDir {
    type Target = PathBuf;
    fn deref(&self) -> &PathBuf {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn temp_dir(name: &str) -> TempDir {
    let d = std::env::temp_dir().join(format!("symgrasp-mesh-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    TempDir(d)
}

/// An axis-aligned box as OBJ text. Face indices are relative (negative), so several boxes
/// can follow each other in one file.
fn box_obj(name: &str, lo: [f32; 3], hi: [f32; 3]) -> String {
    let mut s = format!("o {name}\n");
    for i in 0..8 {
        let p = [if i & 1 == 0 { lo[0] } else { hi[0] }, if i & 2 == 0 { lo[1] } else { hi[1] }, if i & 4 == 0 { lo[2] } else { hi[2] }];
        s += &format!("v {} {} {}\n", p[0], p[1], p[2]);
    }
    // Vertex k (1-based) is -(9 - k) counted from the end.
    for [a, b, c] in [[1, 3, 4], [1, 4, 2], [5, 6, 8], [5, 8, 7], [1, 2, 6], [1, 6, 5], [3, 7, 8], [3, 8, 4], [1, 5, 7], [1, 7, 3], [2, 4, 8], [2, 8, 6]] {
        s += &format!("f {} {} {}\n", a as i32 - 9, b as i32 - 9, c as i32 - 9);
    }
    s
}

fn extents(o: &sim::shape::ObjectShape) -> [f32; 3] {
    let (lo, hi) = o.local_aabb();
    let e = hi - lo;
    [e.x, e.y, e.z]
}

#[test]
fn rescaling_meets_the_paper_bounds_in_any_unit() {
    let d = temp_dir("units");
    // A 200 × 60 × 30 mm box written in millimetres.
    std::fs::write(d.join("mm.obj"), box_obj("a", [0.0, 0.0, 0.0], [200.0, 60.0, 30.0])).unwrap();
    let o = load_obj(&d.join("mm.obj"), 8, 16).unwrap();
    let mut e = extents(&o);
    e.sort_by(|a, b| a.total_cmp(b));
    assert!(e[1] <= MAX_SECOND_EDGE + 1e-5 && e[0] * e[1] * e[2] <= MAX_AABB_VOLUME * 1.0001 && e[0] >= MIN_EDGE - 1e-5, "{e:?}");
    // Proportions are kept.
    assert!((e[2] / e[0] - 200.0 / 30.0).abs() < 1e-3);
    // Already-fitting objects keep their size; tiny ones grow.
    assert_eq!(paper_scale([0.05, 0.04, 0.03]), Some(1.0));
    assert!(paper_scale([0.005, 0.004, 0.003]).unwrap() > 1.0);
    // Centred on the bounding-box centre.
    let (lo, hi) = o.local_aabb();
    assert!((lo + hi).length() < 1e-5);
}

#[test]
fn several_parts_make_a_compound_and_one_part_a_hull() {
    let d = temp_dir("parts");
    let two = box_obj("p0", [0.0, 0.0, 0.0], [0.02, 0.08, 0.02]) + &box_obj("p1", [0.0, 0.0, 0.02], [0.06, 0.02, 0.04]);
    std::fs::write(d.join("l.obj"), two).unwrap();
    let o = load_obj(&d.join("l.obj"), 8, 16).unwrap();
    assert_eq!(o.parts.len(), 2);
    assert!(o.parts.iter().all(|p| p.shape.as_convex_polyhedron().is_some()));
    // Capped at one part, the two merge into their joint hull.
    let one = load_obj(&d.join("l.obj"), 1, 64).unwrap();
    assert_eq!(one.parts.len(), 1);
    let e = extents(&one);
    assert!((e[0] - 0.06).abs() < 1e-4 && (e[1] - 0.08).abs() < 1e-4 && (e[2] - 0.04).abs() < 1e-4, "{e:?}");
}

#[test]
fn bad_meshes_are_reported_with_their_path() {
    let d = temp_dir("bad");
    let cases: [(&str, String, &str); 5] = [
        ("empty.obj", String::new(), "no vertices"),
        ("text.obj", "this is not an obj\nv 1 2\n".into(), "not a readable OBJ"),
        ("flat.obj", "o f\nv 0 0 0\nv 0.05 0 0\nv 0 0.05 0\nv 0.05 0.05 0\nf 1 2 4\nf 1 4 3\n".into(), "flat or cannot meet"),
        ("nan.obj", "o n\nv 0 0 0\nv nan 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 3 4\n".into(), "non-finite"),
        (
            "degenerate_part.obj",
            box_obj("ok", [0.0; 3], [0.03; 3]) + "o bad\nv 0 0 0\nv 0.01 0 0\nv 0.02 0 0\nv 0.03 0 0\nf -4 -3 -2\nf -4 -2 -1\n",
            "degenerate",
        ),
    ];
    for (name, text, _) in &cases {
        std::fs::write(d.join(name), text).unwrap();
    }
    std::fs::write(d.join("good.obj"), box_obj("g", [0.0; 3], [0.03, 0.04, 0.05])).unwrap();
    for (name, _, needle) in &cases {
        let e = load_obj(&d.join(name), 8, 16).unwrap_err().to_string();
        assert!(e.contains(name) && e.contains(needle), "{name}: {e}");
    }
    let lib = load_dir(&d, 8, 16).unwrap();
    assert_eq!(lib.objects.len(), 1, "only good.obj is usable");
    assert_eq!(lib.skipped.len(), cases.len());
    // A folder with nothing usable, and one with no meshes, are errors that name the folder.
    let only_bad = temp_dir("onlybad");
    std::fs::write(only_bad.join("x.obj"), "garbage\n").unwrap();
    let e = load_dir(&only_bad, 8, 16).err().unwrap().to_string();
    assert!(e.contains("no usable mesh"), "{e}");
    let none = temp_dir("none");
    let e = BinPickingEnv::new(SimConfig::default().with_objects(Some(none.clone()))).err().unwrap().to_string();
    assert!(e.contains("no *.obj") && e.contains(&none.display().to_string()), "{e}");
}

/// The original's box is PyBullet's `getAABB`: the scaled edges plus a margin on both sides.
/// A box that meets the bounds as it is (9.5 × 12.4 × 4.2 cm, GraspNet 000's size here:
/// 4.95e-4 m³) fails the volume bound once 3 mm are added on every side (6.3e-4 m³) and is
/// shrunk ×0.85; a box turned 45° about z measures wider and is shrunk where it would not be.
#[test]
fn the_padded_rule_measures_the_box_pybullet_reports() {
    let box000 = [0.095, 0.124, 0.042];
    assert_eq!(paper_scale_padded(box000, 0.0), paper_scale(box000));
    assert_eq!(paper_scale(box000), Some(1.0));
    let s = paper_scale_padded(box000, 0.003).unwrap();
    assert!((s - 0.85).abs() < 1e-6, "{s}");
    // 10 × 14 × 3 cm fits in its own frame; its world box at 45° of yaw is 17 × 17 cm.
    let flat = [0.10, 0.14, 0.03];
    assert_eq!(paper_scale(flat), Some(1.0));
    let turned = (0.10 + 0.14) / std::f32::consts::SQRT_2;
    assert!((paper_scale([turned, turned, 0.03]).unwrap() - 0.8).abs() < 1e-6);
    assert_eq!(paper_scale_padded(box000, f32::NAN), None);
    assert_eq!(paper_scale_padded(box000, -0.001), None);
}

/// `objects.mesh_scale_rule = "drop_pose"` sizes each dropped mesh object on its padded
/// world box: the 9.5 × 12.4 × 4.2 cm box, dropped alone, rests flat 4.2 cm tall under the
/// load-time rule and at most 0.85 of that under the original's.
#[test]
fn drop_pose_rule_shrinks_a_box_that_only_fits_unpadded() {
    let d = temp_dir("droppose");
    std::fs::write(d.join("b.obj"), box_obj("b", [0.0, 0.0, 0.0], [0.095, 0.124, 0.042])).unwrap();
    let top = |rule: &str| {
        let mut cfg: SimConfig = toml::from_str(&format!("[objects]\ncount = 1\nmesh_scale_rule = \"{rule}\"\n")).unwrap();
        cfg = cfg.with_objects(Some(d.to_path_buf()));
        let mut env = BinPickingEnv::new(cfg).unwrap();
        env.reset(3).unwrap();
        let obs = env.observe();
        sim::grid::object_top(&obs.heightmap, &obs.ids, 1)
    };
    let (frame, dropped) = (top("mesh_frame"), top("drop_pose"));
    assert!((frame - 0.042).abs() < 0.003, "flat box top {frame}");
    // At least the padding's ×0.85 at any yaw; more where the drop's yaw widens its box
    // (this seed's ×0.8 × 0.85: 2.8 cm).
    assert!(dropped < 0.85 * 0.042 + 0.002 && dropped > 0.5 * 0.042, "shrunk box top {dropped} (load-time rule: {frame})");
    let bad: Result<SimConfig, _> = toml::from_str("[objects]\nmesh_scale_rule = \"pybullet\"\n");
    assert!(bad.is_err());
    let mut cfg = SimConfig::default();
    cfg.objects.aabb_padding = 0.2;
    assert!(cfg.validate().unwrap_err().to_string().contains("objects.aabb_padding"));
}

/// The paper's 86 GraspNet-1B hulls in ../shared, or None (the test is skipped) where it is
/// absent. scripts/test.sh sets SYMGRASP_SHARED_REQUIRED where ../shared exists: then a miss
/// is a wrong path and fails.
fn graspnet_dir() -> Option<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/objects/graspnet1b");
    if !dir.is_dir() {
        assert!(std::env::var_os("SYMGRASP_SHARED_REQUIRED").is_none(), "../shared is present but {} is not found", dir.display());
        eprintln!("SKIPPED: {} is absent", dir.display());
        return None;
    }
    Some(dir)
}

/// The paper's 86 GraspNet-1B hulls (needs ../shared; skipped cleanly without it).
#[test]
fn graspnet_objects_load_and_drop() {
    let Some(dir) = graspnet_dir() else { return };
    let lib = load_dir(&dir, 8, 16).unwrap();
    assert_eq!(lib.objects.len(), 86, "skipped: {:?}", lib.skipped.iter().map(|e| e.to_string()).collect::<Vec<_>>());
    for o in &lib.objects {
        let mut e = extents(o);
        e.sort_by(|a, b| a.total_cmp(b));
        assert!(e[1] <= MAX_SECOND_EDGE + 1e-4 && e[0] >= MIN_EDGE - 1e-4, "{}: {e:?}", o.name);
        assert!(o.parts.len() <= 8);
    }
    let mut env = BinPickingEnv::new(SimConfig::default().with_objects(Some(dir))).unwrap();
    let info = env.reset(2).unwrap();
    assert!(info.objects >= 14, "{info:?}");
}

/// Why the default opening is 10 cm: GraspNet 000, rescaled in its own frame to 4.2 × 9.5 ×
/// 12.4 cm (the load-time size; the drop-pose rule of stop 57 drops it at 0.85 or less of
/// that), comes to rest flat, 9.5 cm across its narrow side. Alone in the tray and grasped at its centroid
/// across that side, the default gripper lifts it at every yaw tried; with the 8.5 cm opening
/// (the default until stop 54) it never does (needs ../shared; skipped cleanly without it).
#[test]
fn the_default_opening_lifts_graspnet_000_lying_flat() {
    use rapier3d::prelude::{Pose, Rotation, Vector};
    use sim::grid::{object_pixels, object_top, principal_axis};
    let Some(dir) = graspnet_dir() else { return };
    let cfg = SimConfig::default();
    let lib = load_dir(&dir, cfg.objects.max_mesh_parts, cfg.objects.max_part_vertices).unwrap();
    let obj = lib.objects.iter().find(|o| o.name.contains("000")).expect("GraspNet 000 is in the set");
    let lifts = |opening: f32| {
        let mut cfg = SimConfig::default();
        cfg.gripper.max_opening = opening;
        let mut env = BinPickingEnv::new(cfg.clone()).unwrap();
        let mut wins = 0;
        for (k, yaw) in [0.0f32, 2.1, 4.2, 6.3].into_iter().enumerate() {
            let pose = Pose::from_parts(Vector::new(0.0, 0.0, 0.1), Rotation::from_rotation_z(yaw));
            env.reset_with_objects(k as u64, &[(obj.clone(), pose, [0.8; 3], Some(cfg.objects.mesh_mass))]).unwrap();
            let obs = env.observe().clone();
            let top = object_top(&obs.heightmap, &obs.ids, 1);
            assert!((top - 0.042).abs() < 0.006, "000 should rest flat, its top at 4.2 cm: {top} m");
            let (r, c, major) = principal_axis(&object_pixels(&obs.ids, 1));
            let out = env.step(sim::GraspAction { row: r, col: c, theta: major + std::f32::consts::FRAC_PI_2 }).unwrap();
            wins += out.report.success as usize;
        }
        wins
    };
    assert_eq!(lifts(SimConfig::default().gripper.max_opening), 4, "the default opening should lift 000 at all 4 yaws");
    assert_eq!(lifts(0.085), 0, "an 8.5 cm opening should not fit 000's 9.5 cm");
}
