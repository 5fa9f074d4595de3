//! Writing images as PNG files (atomically: a temporary file renamed into place).

use anyhow::{Context, Result};
use std::path::Path;

use sim::Grid;

/// Writes 8-bit RGB pixels.
pub fn write_rgb(path: &Path, img: &Grid<[u8; 3]>) -> Result<()> {
    let tmp = path.with_extension("png.tmp");
    {
        let f = std::fs::File::create(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
        let mut enc = png::Encoder::new(std::io::BufWriter::new(f), img.cols as u32, img.rows as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header()?;
        let bytes: Vec<u8> = img.data.iter().flatten().copied().collect();
        w.write_image_data(&bytes)?;
    }
    std::fs::rename(&tmp, path).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

/// A perceptually ordered colour map (viridis, 5 anchors, linear in between) for t in [0, 1].
fn viridis(t: f32) -> [u8; 3] {
    const A: [[f32; 3]; 5] =
        [[68., 1., 84.], [59., 82., 139.], [33., 145., 140.], [94., 201., 98.], [253., 231., 37.]];
    let t = t.clamp(0.0, 1.0) * 4.0;
    let i = (t.floor() as usize).min(3);
    let f = t - i as f32;
    [0, 1, 2].map(|k| (A[i][k] * (1.0 - f) + A[i + 1][k] * f).round() as u8)
}

/// Colour-maps a heightmap from 0 to `max` metres.
pub fn colorize(h: &Grid<f32>, max: f32) -> Grid<[u8; 3]> {
    Grid { rows: h.rows, cols: h.cols, data: h.data.iter().map(|v| viridis(v / max)).collect() }
}

/// Distinct colours per object id (0 = black).
pub fn id_colors(ids: &Grid<u16>) -> Grid<[u8; 3]> {
    let col = |id: u16| -> [u8; 3] {
        if id == 0 {
            return [0, 0, 0];
        }
        // Golden-angle hues keep neighbouring ids apart.
        let h = (id as f32 * 137.508) % 360.0 / 60.0;
        let x = 1.0 - (h % 2.0 - 1.0).abs();
        let (r, g, b) = match h as u32 {
            0 => (1.0, x, 0.0),
            1 => (x, 1.0, 0.0),
            2 => (0.0, 1.0, x),
            3 => (0.0, x, 1.0),
            4 => (x, 0.0, 1.0),
            _ => (1.0, 0.0, x),
        };
        [r, g, b].map(|v: f32| (55.0 + 200.0 * v) as u8)
    };
    Grid { rows: ids.rows, cols: ids.cols, data: ids.data.iter().map(|&i| col(i)).collect() }
}
