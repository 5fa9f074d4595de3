//! SE(2) + flip data augmentation of stored grasps (original-implementation.md §3.6).
//!
//! A transform turns the heightmap's content by kπ/8 about the image centre (counter-clockwise
//! in the sim's convention: row→col), shifts it by (t_row, t_col) pixels, then optionally
//! mirrors the rows. The grasp goes with it: its pixel is mapped the same way and its angle
//! index i (θ = iπ/8) becomes i + k, then −(i + k) under the mirror (all mod 8).
//!
//! Decisions against the original's quirks: the rotation is always drawn from all 16 values
//! (the original fixes θ near the border, a `small_range` draw with one element), and the
//! action-pixel test keeps the whole ±5 px box inside the action region, as the original does.

use rand::Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

/// One augmentation: rotation by `rot16`·π/8, translation in pixels, optional row mirror.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Augment {
    pub rot16: u8,
    pub t_row: f32,
    pub t_col: f32,
    pub flip: bool,
}

impl Augment {
    pub const IDENTITY: Augment = Augment { rot16: 0, t_row: 0.0, t_col: 0.0, flip: false };

    fn angle(&self) -> f32 {
        self.rot16 as f32 * std::f32::consts::PI / 8.0
    }

    /// Where a (fractional) pixel position of an `n`×`n` image goes.
    pub fn map_point(&self, n: usize, row: f32, col: f32) -> (f32, f32) {
        let c = (n as f32 - 1.0) / 2.0;
        let (s, co) = self.angle().sin_cos();
        let (dr, dc) = (row - c, col - c);
        let mut r = co * dr - s * dc + c + self.t_row;
        let cc = s * dr + co * dc + c + self.t_col;
        if self.flip {
            r = n as f32 - 1.0 - r;
        }
        (r, cc)
    }

    /// The inverse map (output pixel → source pixel).
    fn source_point(&self, n: usize, row: f32, col: f32) -> (f32, f32) {
        let c = (n as f32 - 1.0) / 2.0;
        let r = if self.flip { n as f32 - 1.0 - row } else { row };
        let (dr, dc) = (r - self.t_row - c, col - self.t_col - c);
        let (s, co) = self.angle().sin_cos();
        unturn(s, co, dr, dc, c, c)
    }

    /// The angle index (of `angles` over [0, π)) of a transformed grasp.
    pub fn map_angle(&self, index: usize, angles: usize) -> usize {
        // rot16 counts steps of π/8; with `angles` over [0, π) one step is `angles/8` indices.
        let step = (self.rot16 as usize * angles) / 8;
        let turned = (index + step) % angles;
        if self.flip {
            (angles - turned) % angles
        } else {
            turned
        }
    }

    /// Warps an `n`×`n` image: nearest neighbour, zero outside (as cv2.warpAffine with
    /// INTER_NEAREST and a constant border).
    pub fn apply(&self, image: &[f32], n: usize) -> Vec<f32> {
        let mut out = vec![0.0f32; n * n];
        if *self == Augment::IDENTITY {
            out.copy_from_slice(image);
            return out;
        }
        for r in 0..n {
            for c in 0..n {
                let (sr, sc) = self.source_point(n, r as f32, c as f32);
                let (ir, ic) = (sr.round(), sc.round());
                if ir >= 0.0 && ic >= 0.0 && (ir as usize) < n && (ic as usize) < n {
                    out[r * n + c] = image[ir as usize * n + ic as usize];
                }
            }
        }
        out
    }
}

/// Draws an augmentation that keeps the grasp pixel's ±`margin` box inside the action region
/// [border, n − border), by rejection (at most 100 draws; then the identity).
pub fn sample_augment<R: Rng>(rng: &mut R, n: usize, border: usize, row: usize, col: usize, translation_std: f32, rotate: bool, flip: bool) -> Augment {
    let normal = Normal::new(0.0f32, translation_std.max(1e-6)).expect("std > 0");
    let (lo, hi) = (border as f32, (n - border) as f32 - 1.0);
    const MARGIN: f32 = 5.0;
    for _ in 0..100 {
        let a = Augment {
            rot16: if rotate { rng.random_range(0..16u8) } else { 0 },
            t_row: if translation_std > 0.0 { normal.sample(rng) } else { 0.0 },
            t_col: if translation_std > 0.0 { normal.sample(rng) } else { 0.0 },
            flip: flip && rng.random_bool(0.5),
        };
        let inside = [(-MARGIN, -MARGIN), (-MARGIN, MARGIN), (MARGIN, -MARGIN), (MARGIN, MARGIN), (0.0, 0.0)].iter().all(|(dr, dc)| {
            let (r, c) = a.map_point(n, row as f32 + dr, col as f32 + dc);
            r.round() >= lo && r.round() <= hi && c.round() >= lo && c.round() <= hi
        });
        if inside {
            return a;
        }
    }
    Augment::IDENTITY
}

/// The source point of a turn by the angle of sine `s` and cosine `co` about (cr, cc), for an
/// output point (dr, dc) away from it: the inverse of the turn (output pixel → source pixel),
/// shared by `Augment` and `turned_about` so that both turn the same way, bit for bit.
fn unturn(s: f32, co: f32, dr: f32, dc: f32, cr: f32, cc: f32) -> (f32, f32) {
    (co * dr + s * dc + cr, -s * dr + co * dc + cc)
}

/// The heightmap turned by `phi` radians about pixel (row, col), in `Augment`'s sense (counter-
/// clockwise in the simulator's convention, row towards col), nearest neighbour, the nearest
/// edge pixel outside: in the turned view the grasp at yaw θ on (row, col) is the grasp at
/// θ + phi there, and (row, col) itself stays where it is.
pub fn turned_about(hm: &[f32], n: usize, row: usize, col: usize, phi: f32) -> Vec<f32> {
    let (s, co) = phi.sin_cos();
    let (pr, pc) = (row as f32, col as f32);
    let last = n as f32 - 1.0;
    let mut out = vec![0.0f32; n * n];
    for r in 0..n {
        for c in 0..n {
            let (sr, sc) = unturn(s, co, r as f32 - pr, c as f32 - pc, pr, pc);
            out[r * n + c] = hm[sr.round().clamp(0.0, last) as usize * n + sc.round().clamp(0.0, last) as usize];
        }
    }
    out
}
