//! Images as row-major grids, and the one pixel ↔ world convention of the whole project.
//!
//! Convention (the original code's, `original-implementation.md` §0):
//! * `grid[(row, col)]`: **row runs along world +x, column along world +y**; row 0 is at
//!   `x_min`. With z up towards the viewer this is a top view without mirroring, so a
//!   counter-clockwise world rotation about +z is a counter-clockwise rotation of the image
//!   as displayed (rows downward, columns to the right).
//! * Pixel `(r, c)` covers `[x_min + r·res, x_min + (r+1)·res) × [y_min + c·res, …)`, and
//!   its **centre** is the world point it stands for (the original used corners; centres
//!   make the image and its rotations symmetric about the workspace centre).
//! * A grasp angle θ is a yaw about +z; at θ = 0 the fingers close along world x, i.e.
//!   along image rows; positive θ turns the closing direction from +row towards +col.

use serde::{Deserialize, Serialize};

/// A dense `rows × cols` image, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Grid<T> {
    pub rows: usize,
    pub cols: usize,
    pub data: Vec<T>,
}

impl<T: Clone> Grid<T> {
    pub fn filled(rows: usize, cols: usize, value: T) -> Self {
        Grid { rows, cols, data: vec![value; rows * cols] }
    }
}

impl<T> Grid<T> {
    #[inline]
    pub fn get(&self, row: usize, col: usize) -> &T {
        &self.data[row * self.cols + col]
    }
    #[inline]
    pub fn get_mut(&mut self, row: usize, col: usize) -> &mut T {
        &mut self.data[row * self.cols + col]
    }
    /// The value at a signed position, or `None` outside the image.
    #[inline]
    pub fn get_checked(&self, row: i64, col: i64) -> Option<&T> {
        if row < 0 || col < 0 || row >= self.rows as i64 || col >= self.cols as i64 {
            None
        } else {
            Some(self.get(row as usize, col as usize))
        }
    }
}

impl Grid<bool> {
    /// The (row, col) of every true cell, row by row (e.g. the pixels of an action mask).
    pub fn true_cells(&self) -> Vec<(usize, usize)> {
        (0..self.rows).flat_map(|r| (0..self.cols).map(move |c| (r, c))).filter(|&(r, c)| *self.get(r, c)).collect()
    }
}

impl<T> std::ops::Index<(usize, usize)> for Grid<T> {
    type Output = T;
    fn index(&self, (r, c): (usize, usize)) -> &T {
        self.get(r, c)
    }
}
impl<T> std::ops::IndexMut<(usize, usize)> for Grid<T> {
    fn index_mut(&mut self, (r, c): (usize, usize)) -> &mut T {
        self.get_mut(r, c)
    }
}

/// The square top-down view: where the images are and how pixels map to the world.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct View {
    /// World (x, y) of the view centre, metres (the tray centre).
    pub center: [f32; 2],
    /// Side length of the square view, metres (the paper: 0.4).
    pub size: f32,
    /// Pixels per side (the paper: 128, i.e. 3.125 mm per pixel).
    pub pixels: usize,
    /// Border in pixels that the action region leaves out on every side (the paper: 16,
    /// so actions live in the central 96 × 96).
    pub action_border: usize,
}

impl Default for View {
    fn default() -> Self {
        View { center: [0.0, 0.0], size: 0.4, pixels: 128, action_border: 16 }
    }
}

impl View {
    pub fn resolution(&self) -> f32 {
        self.size / self.pixels as f32
    }
    pub fn x_min(&self) -> f32 {
        self.center[0] - self.size / 2.0
    }
    pub fn y_min(&self) -> f32 {
        self.center[1] - self.size / 2.0
    }
    /// World (x, y) of a (possibly fractional) pixel position; integer positions are pixel centres.
    pub fn pixel_to_world(&self, row: f32, col: f32) -> [f32; 2] {
        let res = self.resolution();
        [self.x_min() + (row + 0.5) * res, self.y_min() + (col + 0.5) * res]
    }
    /// Fractional pixel position of a world point (pixel centres at integers).
    pub fn world_to_pixel(&self, x: f32, y: f32) -> [f32; 2] {
        let res = self.resolution();
        [(x - self.x_min()) / res - 0.5, (y - self.y_min()) / res - 0.5]
    }
    /// Whether a pixel lies in the action region (the central square without the border).
    pub fn in_action_region(&self, row: usize, col: usize) -> bool {
        let lo = self.action_border;
        let hi = self.pixels - self.action_border;
        (lo..hi).contains(&row) && (lo..hi).contains(&col)
    }
    /// Whether a world point lies inside the view square.
    pub fn contains_world(&self, x: f32, y: f32) -> bool {
        let h = self.size / 2.0;
        (x - self.center[0]).abs() <= h && (y - self.center[1]).abs() <= h
    }
}

/// Centroid and major-axis angle of a set of (row, col) points by 2-D PCA; the angle is in the
/// grasp convention (from +row towards +col), in (−π/2, π/2].
pub fn principal_axis(points: &[(f32, f32)]) -> (f32, f32, f32) {
    let k = points.len().max(1) as f32;
    let (mr, mc) = points.iter().fold((0.0, 0.0), |(a, b), (r, c)| (a + r / k, b + c / k));
    let (mut srr, mut scc, mut src) = (0.0, 0.0, 0.0);
    for (r, c) in points {
        srr += (r - mr) * (r - mr);
        scc += (c - mc) * (c - mc);
        src += (r - mr) * (c - mc);
    }
    (mr, mc, 0.5 * (2.0 * src).atan2(srr - scc))
}

/// How far a grasp angle θ is from closing across the object under `id` in an id image:
/// the angle, in [0, π/2], between θ and the minor axis of that object's pixels (mod π).
/// None when no pixel carries `id`. A development measure (the agent never sees ids).
pub fn minor_axis_error(ids: &Grid<u16>, id: u16, theta: f32) -> Option<f32> {
    use std::f32::consts::{FRAC_PI_2, PI};
    let pts = object_pixels(ids, id);
    if pts.is_empty() {
        return None;
    }
    let (_, _, major) = principal_axis(&pts);
    let d = (theta - major - FRAC_PI_2).rem_euclid(PI);
    Some(if d > FRAC_PI_2 { PI - d } else { d })
}

/// The highest point of the object under `id` in a heightmap (0 where no pixel carries it).
/// A development measure, like `object_pixels` (the agent never sees ids).
pub fn object_top(heightmap: &Grid<f32>, ids: &Grid<u16>, id: u16) -> f32 {
    heightmap.data.iter().zip(&ids.data).filter(|(_, i)| **i == id).map(|(h, _)| *h).fold(0.0, f32::max)
}

/// The (row, col) positions of the pixels that carry `id` in an id image.
pub fn object_pixels(ids: &Grid<u16>, id: u16) -> Vec<(f32, f32)> {
    (0..ids.rows)
        .flat_map(|r| (0..ids.cols).map(move |c| (r, c)))
        .filter(|&(r, c)| ids[(r, c)] == id)
        .map(|(r, c)| (r as f32, c as f32))
        .collect()
}
