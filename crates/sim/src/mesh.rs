//! Loading user meshes. Every `*.obj` under a folder is one object: an OBJ with several
//! `o`/`g` parts is a compound of their convex hulls (the format of GraspNet-1B's
//! pre-decomposed hulls); a single-part mesh becomes its convex hull. Meshes in any unit
//! are brought to graspable size by the paper's rescaling rule (§1.4 of the reference).

use rapier3d::prelude::*;
use std::path::{Path, PathBuf};

use crate::error::{Result, SimError};
use crate::shape::{ObjectShape, Part};

/// The paper's size bounds (original-implementation.md §1.4).
pub const MAX_SECOND_EDGE: f32 = 0.15;
pub const MAX_AABB_VOLUME: f32 = 6e-4;
pub const MIN_EDGE: f32 = 0.014;

/// A part thinner than this (after rescaling) is degenerate: it cannot be simulated as a solid.
const MIN_PART_THICKNESS: f32 = 1e-4;

/// The scale factor the paper's loop arrives at for a box with these edge lengths:
/// starting from 1, shrink ×0.8 while the second-largest edge is over 0.15 m, ×0.85 while
/// the volume is over 6e-4 m³, grow ÷0.95 while the smallest edge is under 1.4 cm.
pub fn paper_scale(extents: [f32; 3]) -> Option<f32> {
    paper_scale_padded(extents, 0.0)
}

/// The same loop on a box measured as PyBullet's `getAABB` reports it: every scaled edge
/// plus `padding` on both sides (the original tests `getAABB` of the scaled body).
pub fn paper_scale_padded(extents: [f32; 3], padding: f32) -> Option<f32> {
    let mut e = extents;
    e.sort_by(|a, b| a.total_cmp(b));
    if !(e[0] > 0.0) || e.iter().any(|v| !v.is_finite()) || !(padding >= 0.0 && padding.is_finite()) {
        return None;
    }
    let grow = 2.0 * padding;
    let mut s = 1.0f32;
    for _ in 0..10_000 {
        let (a, b, c) = (e[0] * s + grow, e[1] * s + grow, e[2] * s + grow);
        if b > MAX_SECOND_EDGE {
            s *= 0.8;
        } else if a * b * c > MAX_AABB_VOLUME {
            s *= 0.85;
        } else if a < MIN_EDGE {
            s /= 0.95;
        } else {
            return Some(s);
        }
    }
    None // the bounds contradict each other for this aspect ratio
}

fn mesh_err(path: &Path, reason: impl Into<String>) -> SimError {
    SimError::Mesh { path: path.to_path_buf(), reason: reason.into() }
}

/// Volume and hull vertices of the convex hull of some points (None when degenerate).
fn hull_of(points: &[Vector]) -> Option<(f32, Vec<Vector>)> {
    let h = SharedShape::convex_hull(points)?;
    let volume = h.mass_properties(1.0).mass();
    let verts = h.as_convex_polyhedron()?.points().to_vec();
    Some((volume, verts))
}

/// Greedily merges convex parts until at most `max_parts` are left, always merging the pair
/// whose joint hull adds the least volume over the two parts (the least new concavity).
/// Contact cost in rapier grows with the number of part pairs: GraspNet-1B objects have up
/// to 118 parts, which made a grasp attempt ~20x slower than with procedural shapes.
pub fn merge_parts(parts: Vec<Vec<Vector>>, max_parts: usize) -> Vec<Vec<Vector>> {
    let mut cl: Vec<Option<(f32, Vec<Vector>)>> = parts.into_iter().map(|p| hull_of(&p)).collect();
    cl.retain(|c| c.is_some());
    let max_parts = max_parts.max(1);
    let cost = |a: &(f32, Vec<Vector>), b: &(f32, Vec<Vector>)| -> Option<(f32, (f32, Vec<Vector>))> {
        let mut pts = a.1.clone();
        pts.extend_from_slice(&b.1);
        let h = hull_of(&pts)?;
        Some((h.0 - a.0 - b.0, h))
    };
    let n = cl.len();
    // Only parts whose bounds (grown by 5 mm) touch are merge candidates: hulls are the
    // expensive part and far-apart parts make poor merges anyway.
    let bounds = |c: &(f32, Vec<Vector>)| {
        let lo = c.1.iter().fold(Vector::splat(f32::INFINITY), |a, v| a.min(*v)) - Vector::splat(0.005);
        let hi = c.1.iter().fold(Vector::splat(f32::NEG_INFINITY), |a, v| a.max(*v)) + Vector::splat(0.005);
        (lo, hi)
    };
    let near = |a: &(f32, Vec<Vector>), b: &(f32, Vec<Vector>)| {
        let ((alo, ahi), (blo, bhi)) = (bounds(a), bounds(b));
        alo.cmple(bhi).all() && blo.cmple(ahi).all()
    };
    let cost = |a: &(f32, Vec<Vector>), b: &(f32, Vec<Vector>), any: bool| -> Option<(f32, (f32, Vec<Vector>))> {
        if !any && !near(a, b) {
            return None;
        }
        cost(a, b)
    };
    let mut any = false;
    // Pairwise merge costs; recomputed only for the row of a newly merged cluster.
    let mut costs: Vec<Vec<f32>> = vec![vec![f32::INFINITY; n]; n];
    for i in 0..n {
        for j in i + 1..n {
            if let (Some(a), Some(b)) = (&cl[i], &cl[j]) {
                costs[i][j] = cost(a, b, any).map_or(f32::INFINITY, |c| c.0);
            }
        }
    }
    let mut alive = n;
    while alive > max_parts {
        let mut best = (f32::INFINITY, 0, 0);
        for i in 0..n {
            for j in i + 1..n {
                if cl[i].is_some() && cl[j].is_some() && costs[i][j] < best.0 {
                    best = (costs[i][j], i, j);
                }
            }
        }
        let (_, i, j) = best;
        if !best.0.is_finite() {
            if any {
                break;
            }
            // No touching pair is left: allow any pair from now on.
            any = true;
            for i in 0..n {
                for j in i + 1..n {
                    if let (Some(a), Some(b)) = (&cl[i], &cl[j]) {
                        costs[i][j] = cost(a, b, true).map_or(f32::INFINITY, |c| c.0);
                    }
                }
            }
            continue;
        }
        let merged = cost(cl[i].as_ref().unwrap(), cl[j].as_ref().unwrap(), true).map(|c| c.1);
        cl[i] = merged;
        cl[j] = None;
        alive -= 1;
        for k in 0..n {
            if k != i {
                let (a, b) = (k.min(i), k.max(i));
                costs[a][b] = match (&cl[i], &cl[k]) {
                    (Some(x), Some(y)) => cost(x, y, any).map_or(f32::INFINITY, |c| c.0),
                    _ => f32::INFINITY,
                };
            }
        }
    }
    cl.into_iter().flatten().map(|c| c.1).collect()
}

/// At most `max` of the points, chosen by farthest-point sampling (starting from the point
/// farthest from the centroid), so that the hull of the subset keeps the overall shape.
/// Polyhedral contacts cost time per vertex; merged GraspNet hulls reach ~100 vertices.
pub fn decimate(points: &[Vector], max: usize) -> Vec<Vector> {
    if points.len() <= max || max < 4 {
        return points.to_vec();
    }
    let c = points.iter().copied().sum::<Vector>() / points.len() as f32;
    let first = (0..points.len()).max_by(|&a, &b| (points[a] - c).length().total_cmp(&(points[b] - c).length())).unwrap();
    let mut chosen = vec![points[first]];
    let mut dist: Vec<f32> = points.iter().map(|p| (*p - points[first]).length()).collect();
    while chosen.len() < max {
        let next = (0..points.len()).max_by(|&a, &b| dist[a].total_cmp(&dist[b])).unwrap();
        chosen.push(points[next]);
        for (d, p) in dist.iter_mut().zip(points) {
            *d = d.min((*p - points[next]).length());
        }
    }
    chosen
}

/// Loads one OBJ file as an object, rescaled and centred on its bounding-box centre, with at
/// most `max_parts` convex parts (see [`merge_parts`]).
pub fn load_obj(path: &Path, max_parts: usize, max_vertices: usize) -> Result<ObjectShape> {
    load_obj_scaled(path, max_parts, max_vertices).map(|(o, _)| o)
}

/// `load_obj`, with the scale the paper's loop gave the file's own box (what the loaded
/// object's coordinates are the file's times).
pub fn load_obj_scaled(path: &Path, max_parts: usize, max_vertices: usize) -> Result<(ObjectShape, f32)> {
    let opts = tobj::LoadOptions { single_index: false, triangulate: false, ..Default::default() };
    let (models, _materials) = tobj::load_obj(path, &opts).map_err(|e| mesh_err(path, format!("not a readable OBJ file: {e}")))?;
    let mut parts_pts: Vec<Vec<Vector>> = Vec::new();
    for m in &models {
        let p = &m.mesh.positions;
        if p.is_empty() {
            continue;
        }
        if p.iter().any(|v| !v.is_finite()) {
            return Err(mesh_err(path, format!("part '{}' has a non-finite vertex coordinate", m.name)));
        }
        parts_pts.push(p.chunks_exact(3).map(|c| Vector::new(c[0], c[1], c[2])).collect());
    }
    if parts_pts.is_empty() {
        return Err(mesh_err(path, "the file has no vertices used by a face"));
    }
    let all = parts_pts.iter().flatten();
    let (mut lo, mut hi) = (Vector::splat(f32::INFINITY), Vector::splat(f32::NEG_INFINITY));
    for v in all {
        lo = lo.min(*v);
        hi = hi.max(*v);
    }
    let ext = hi - lo;
    let scale = paper_scale([ext.x, ext.y, ext.z]).ok_or_else(|| {
        mesh_err(
            path,
            format!(
                "bounding box {:.4} × {:.4} × {:.4} is flat or cannot meet the size bounds",
                ext.x, ext.y, ext.z
            ),
        )
    })?;
    let centre = (lo + hi) * 0.5;
    let mut scaled_parts = Vec::with_capacity(parts_pts.len());
    for (i, pts) in parts_pts.iter().enumerate() {
        let scaled: Vec<Vector> = pts.iter().map(|v| (*v - centre) * scale).collect();
        let hull = SharedShape::convex_hull(&scaled)
            .ok_or_else(|| mesh_err(path, format!("part {i} is degenerate (fewer than 4 non-coplanar vertices)")))?;
        let aabb = hull.compute_local_aabb();
        let thin = (aabb.maxs - aabb.mins).min_element();
        let volume = hull.mass_properties(1.0).mass();
        if !(thin > MIN_PART_THICKNESS) || !(volume > 0.0) {
            return Err(mesh_err(path, format!("part {i} is degenerate (thickness {thin:.2e} m)")));
        }
        scaled_parts.push(scaled);
    }
    let parts = merge_parts(scaled_parts, max_parts)
        .into_iter()
        .filter_map(|pts| SharedShape::convex_hull(&decimate(&pts, max_vertices)))
        .map(|shape| Part { pose: Pose::IDENTITY, shape })
        .collect();
    let name = path
        .parent()
        .filter(|_| path.file_stem().is_some_and(|s| s == "convex"))
        .and_then(|p| p.file_name())
        .or_else(|| path.file_stem())
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "mesh".into());
    Ok((ObjectShape { name, parts }, scale))
}

/// Every `*.obj` below `dir` (recursively, in sorted path order).
pub fn find_obj_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let folder_err = |reason: String| SimError::ObjectFolder { path: dir.to_path_buf(), reason };
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let rd = std::fs::read_dir(&d).map_err(|e| folder_err(format!("cannot read {}: {e}", d.display())))?;
        for entry in rd {
            let p = entry.map_err(|e| folder_err(e.to_string()))?.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|e| e.eq_ignore_ascii_case("obj")) {
                out.push(p);
            }
        }
    }
    out.sort();
    Ok(out)
}

/// The objects of a folder, plus the files that were skipped and why.
pub struct MeshLibrary {
    pub objects: Vec<ObjectShape>,
    /// Each object's scale against its file (`load_obj_scaled`), in the order of `objects`.
    pub scales: Vec<f32>,
    pub skipped: Vec<SimError>,
}

/// Loads every mesh of a folder; bad files are skipped and reported, never fatal,
/// unless no usable object is left.
pub fn load_dir(dir: &Path, max_parts: usize, max_vertices: usize) -> Result<MeshLibrary> {
    let files = find_obj_files(dir)?;
    if files.is_empty() {
        return Err(SimError::ObjectFolder { path: dir.to_path_buf(), reason: "contains no *.obj file".into() });
    }
    let mut lib = MeshLibrary { objects: Vec::new(), scales: Vec::new(), skipped: Vec::new() };
    for f in files {
        match load_obj_scaled(&f, max_parts, max_vertices) {
            Ok((o, scale)) => {
                lib.objects.push(o);
                lib.scales.push(scale);
            }
            Err(e) => lib.skipped.push(e),
        }
    }
    if lib.objects.is_empty() {
        let first = lib.skipped.first().map(|e| e.to_string()).unwrap_or_default();
        return Err(SimError::ObjectFolder {
            path: dir.to_path_buf(),
            reason: format!("no usable mesh ({} skipped; first: {first})", lib.skipped.len()),
        });
    }
    Ok(lib)
}
