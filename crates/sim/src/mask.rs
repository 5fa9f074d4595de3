//! The action-space mask: where a grasp is worth trying (original-implementation.md §1.10).

use crate::grid::{Grid, View};

/// Pixels of the action region within `dilation` pixels (Euclidean) of a pixel higher than
/// `threshold`, considering only heights inside the action region (as the original does).
pub fn action_mask(heightmap: &Grid<f32>, view: &View, threshold: f32, dilation: usize) -> Grid<bool> {
    let n = heightmap.rows;
    let (lo, hi) = (view.action_border, n - view.action_border);
    let mut mask = Grid::filled(n, heightmap.cols, false);
    let d = dilation as i64;
    let disk: Vec<(i64, i64)> =
        (-d..=d).flat_map(|dr| (-d..=d).map(move |dc| (dr, dc))).filter(|(a, b)| a * a + b * b <= d * d).collect();
    for r in lo..hi {
        for c in lo..hi {
            if heightmap[(r, c)] > threshold {
                for (dr, dc) in &disk {
                    let (rr, cc) = (r as i64 + dr, c as i64 + dc);
                    if rr >= lo as i64 && rr < hi as i64 && cc >= lo as i64 && cc < hi as i64 {
                        mask[(rr as usize, cc as usize)] = true;
                    }
                }
            }
        }
    }
    mask
}
