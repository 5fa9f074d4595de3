//! Orthographic top-down rendering by z-buffer rasterisation of the objects' triangle
//! meshes. Ray casts are not used: parry's ray casts against cylinders and hulls are wrong
//! (physics-notes §4.1), while rasterising is exact, deterministic and takes < 1 ms.

use rapier3d::prelude::*;

use crate::grid::{Grid, View};
use crate::shape::RenderMesh;

/// What the top-down camera sees.
#[derive(Clone, Debug)]
pub struct Frame {
    /// Height above the tray floor, metres.
    pub heightmap: Grid<f32>,
    pub rgb: Grid<[u8; 3]>,
    /// 0 = tray, otherwise the object id.
    pub ids: Grid<u16>,
}

/// The tray as the camera sees it: a flat floor and walls rising at a fixed incline.
#[derive(Clone, Copy, Debug)]
pub struct TrayLook {
    pub center: [f32; 2],
    pub half_floor: f32,
    /// tan of the wall incline from the ground.
    pub wall_slope: f32,
    pub wall_height: f32,
    pub color: [f32; 3],
}

impl TrayLook {
    /// Height of the tray surface at a world point (0 on the floor).
    pub fn height(&self, x: f32, y: f32) -> f32 {
        let dx = (x - self.center[0]).abs() - self.half_floor;
        let dy = (y - self.center[1]).abs() - self.half_floor;
        (dx.max(dy).max(0.0) * self.wall_slope).min(self.wall_height)
    }
}

/// One object to draw.
pub struct Drawable<'a> {
    pub pose: Pose,
    pub mesh: &'a RenderMesh,
    pub color: [f32; 3],
    pub id: u16,
}

fn to_u8(c: [f32; 3], shade: f32) -> [u8; 3] {
    c.map(|v| (v * shade * 255.0).round().clamp(0.0, 255.0) as u8)
}

/// Draws the tray, then every object's triangles with a z-buffer that keeps the highest surface.
pub fn render<'a>(view: &View, tray: &TrayLook, objects: impl IntoIterator<Item = Drawable<'a>>) -> Frame {
    let n = view.pixels;
    let mut heightmap = Grid::filled(n, n, 0.0f32);
    let mut rgb = Grid::filled(n, n, [0u8; 3]);
    let ids = Grid::filled(n, n, 0u16);
    for r in 0..n {
        for c in 0..n {
            let [x, y] = view.pixel_to_world(r as f32, c as f32);
            let h = tray.height(x, y);
            heightmap[(r, c)] = h;
            // Walls a little darker than the floor, as under a top light.
            rgb[(r, c)] = to_u8(tray.color, if h > 0.0 { 0.85 } else { 1.0 });
        }
    }
    let mut frame = Frame { heightmap, rgb, ids };
    let inv_res = 1.0 / view.resolution();
    let (x0, y0) = (view.x_min(), view.y_min());
    let mut world: Vec<Vector> = Vec::new();
    for obj in objects {
        world.clear();
        world.extend(obj.mesh.vertices.iter().map(|v| obj.pose.transform_point(*v)));
        for tri in &obj.mesh.triangles {
            let [a, b, c] = tri.map(|i| world[i as usize]);
            raster_triangle(&mut frame, [a, b, c], x0, y0, inv_res, obj.color, obj.id);
        }
    }
    frame
}

#[allow(clippy::too_many_arguments)]
fn raster_triangle(
    frame: &mut Frame,
    v: [Vector; 3],
    x0: f32,
    y0: f32,
    inv_res: f32,
    color: [f32; 3],
    id: u16,
) {
    // Pixel-space coordinates: (row, col) with pixel centres at integers.
    let p = v.map(|w| [(w.x - x0) * inv_res - 0.5, (w.y - y0) * inv_res - 0.5]);
    let area = (p[1][0] - p[0][0]) * (p[2][1] - p[0][1]) - (p[2][0] - p[0][0]) * (p[1][1] - p[0][1]);
    if area.abs() < 1e-9 {
        return; // seen edge-on: its neighbours cover it
    }
    let n = frame.heightmap.rows as i64;
    let rmin = p.iter().map(|q| q[0]).fold(f32::INFINITY, f32::min).ceil().max(0.0) as i64;
    let rmax = (p.iter().map(|q| q[0]).fold(f32::NEG_INFINITY, f32::max).floor() as i64).min(n - 1);
    let cmin = p.iter().map(|q| q[1]).fold(f32::INFINITY, f32::min).ceil().max(0.0) as i64;
    let cmax = (p.iter().map(|q| q[1]).fold(f32::NEG_INFINITY, f32::max).floor() as i64).min(n - 1);
    if rmin > rmax || cmin > cmax {
        return;
    }
    let normal = (v[1] - v[0]).cross(v[2] - v[0]).normalize_or_zero();
    let shade = 0.6 + 0.4 * normal.z.abs();
    let pix = to_u8(color, shade);
    let inv_area = 1.0 / area;
    let edge = |a: [f32; 2], b: [f32; 2], r: f32, c: f32| (b[0] - a[0]) * (c - a[1]) - (r - a[0]) * (b[1] - a[1]);
    for r in rmin..=rmax {
        for c in cmin..=cmax {
            let (rf, cf) = (r as f32, c as f32);
            let w0 = edge(p[1], p[2], rf, cf) * inv_area;
            let w1 = edge(p[2], p[0], rf, cf) * inv_area;
            let w2 = edge(p[0], p[1], rf, cf) * inv_area;
            // Inclusive edges (small tolerance) so that shared edges leave no cracks.
            const EPS: f32 = -1e-6;
            if w0 < EPS || w1 < EPS || w2 < EPS {
                continue;
            }
            let z = w0 * v[0].z + w1 * v[1].z + w2 * v[2].z;
            let (ru, cu) = (r as usize, c as usize);
            // The heightmap starts as the tray surface, so it doubles as the z-buffer.
            if z > frame.heightmap[(ru, cu)] {
                frame.heightmap[(ru, cu)] = z;
                frame.ids[(ru, cu)] = id;
                frame.rgb[(ru, cu)] = pix;
            }
        }
    }
}
