//! The learning-curve PNG: test success at every evaluation point, and training success over
//! the last 150 grasps.

use anyhow::{anyhow, Result};
use learner::train::EvalPoint;
use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

static FONT: Once = Once::new();

/// plotters draws text with ab_glyph from a registered font; the font ships inside a crate
/// (Ubuntu Light, Ubuntu Font Licence), so no system font is needed.
fn register_font() {
    FONT.call_once(|| {
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, epaint_default_fonts::UBUNTU_LIGHT);
    });
}

pub fn write_curve(path: &Path, title: &str, points: &[EvalPoint]) -> Result<()> {
    register_font();
    let tmp = path.with_extension("tmp.png");
    {
        let root = BitMapBackend::new(&tmp, (800, 500)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow!("plot: {e}"))?;
        let max_x = points.iter().map(|p| p.grasps).max().unwrap_or(1).max(1) as f64;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 22))
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(0f64..max_x, 0f64..1f64)
            .map_err(|e| anyhow!("plot: {e}"))?;
        chart
            .configure_mesh()
            .x_desc("training grasps")
            .y_desc("success rate")
            .label_style(("sans-serif", 15))
            .draw()
            .map_err(|e| anyhow!("plot: {e}"))?;
        let test: Vec<(f64, f64)> = points.iter().map(|p| (p.grasps as f64, p.test_success)).collect();
        let train: Vec<(f64, f64)> = points.iter().filter(|p| p.grasps > 0).map(|p| (p.grasps as f64, p.train_success_last150)).collect();
        chart
            .draw_series(LineSeries::new(test.clone(), BLUE.stroke_width(2)))
            .map_err(|e| anyhow!("plot: {e}"))?
            .label("test success (τ_test)")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(2)));
        chart.draw_series(test.iter().map(|&p| Circle::new(p, 4, BLUE.filled()))).map_err(|e| anyhow!("plot: {e}"))?;
        chart
            .draw_series(LineSeries::new(train, RED.stroke_width(2)))
            .map_err(|e| anyhow!("plot: {e}"))?
            .label("training success, last 150")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED.stroke_width(2)));
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 15))
            .draw()
            .map_err(|e| anyhow!("plot: {e}"))?;
        root.present().map_err(|e| anyhow!("plot: {e}"))?;
    }
    std::fs::rename(&tmp, path)?;
    Ok(())
}
