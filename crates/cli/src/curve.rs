//! Learning-curve PNGs: one run's test success at every evaluation point and training success
//! over the last 150 grasps (`RUN/curve.png`), and the means of groups of runs with their
//! standard errors (`symgrasp summary --curve`).

use anyhow::{anyhow, Result};
use learner::summary::{GroupSummary, TRAIN_WINDOW};
use learner::train::EvalPoint;
use plotters::coord::types::RangedCoordf64;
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

type Chart<'a, 'b> = ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

fn plot_err(e: impl std::fmt::Display) -> anyhow::Error {
    anyhow!("plot: {e}")
}

/// A success-rate chart over training grasps 0..max_x: `draw` adds the labelled series. Written
/// to a temporary file and renamed, so a crash never leaves a half-written PNG at `path`.
fn success_chart(path: &Path, title: &str, max_x: f64, draw: impl FnOnce(&mut Chart) -> Result<()>) -> Result<()> {
    register_font();
    // plotters' own errors name no file, so the two common mistakes are caught here.
    if path.is_dir() {
        return Err(anyhow!("curve {}: is a folder; give the path of a .png file", path.display()));
    }
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty() && !p.is_dir()) {
        return Err(anyhow!("curve {}: the folder {} does not exist", path.display(), parent.display()));
    }
    let tmp = path.with_extension("tmp.png");
    {
        let root = BitMapBackend::new(&tmp, (800, 500)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow!("curve {}: {e}", tmp.display()))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 22))
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(0f64..max_x.max(1.0), 0f64..1f64)
            .map_err(plot_err)?;
        chart
            .configure_mesh()
            .x_desc("training grasps")
            .y_desc("success rate")
            .x_label_formatter(&|x| format!("{x:.0}"))
            .label_style(("sans-serif", 15))
            .draw()
            .map_err(plot_err)?;
        draw(&mut chart)?;
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 15))
            .draw()
            .map_err(plot_err)?;
        root.present().map_err(plot_err)?;
    }
    std::fs::rename(&tmp, path).map_err(|e| anyhow!("curve {}: {e}", path.display()))?;
    Ok(())
}

pub fn write_curve(path: &Path, title: &str, points: &[EvalPoint]) -> Result<()> {
    let max_x = points.iter().map(|p| p.grasps).max().unwrap_or(1) as f64;
    success_chart(path, title, max_x, |chart| {
        let test: Vec<(f64, f64)> = points.iter().map(|p| (p.grasps as f64, p.test_success)).collect();
        let train: Vec<(f64, f64)> = points.iter().filter(|p| p.grasps > 0).map(|p| (p.grasps as f64, p.train_success_last150)).collect();
        chart
            .draw_series(LineSeries::new(test.clone(), BLUE.stroke_width(2)))
            .map_err(plot_err)?
            .label("test success (τ_test)")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(2)));
        chart.draw_series(test.iter().map(|&p| Circle::new(p, 4, BLUE.filled()))).map_err(plot_err)?;
        chart
            .draw_series(LineSeries::new(train, RED.stroke_width(2)))
            .map_err(plot_err)?
            .label("training success, last 150")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED.stroke_width(2)));
        Ok(())
    })
}

/// Group colours that stay apart on white, lines and bands alike (plotters' palettes start
/// with pale yellows and cyans).
const GROUP_COLOURS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
];

/// Each group's mean test success (solid, shaded ± one standard error) and its mean training
/// success over 150-grasp windows, plotted at each window's end (dashed), in one colour.
pub fn write_group_curves(path: &Path, groups: &[&GroupSummary]) -> Result<()> {
    let max_x = groups
        .iter()
        .flat_map(|g| g.test_success.keys().copied().chain(g.train_success.keys().map(|w| w + TRAIN_WINDOW)))
        .max()
        .unwrap_or(1) as f64;
    let title = "test success (mean ± s.e. over seeds) and training success (dashed)";
    success_chart(path, title, max_x, |chart| {
        for (i, g) in groups.iter().enumerate() {
            let colour = GROUP_COLOURS[i % GROUP_COLOURS.len()].to_rgba();
            let mean: Vec<(f64, f64)> = g.test_success.iter().map(|(&x, s)| (x as f64, s.mean)).collect();
            let band: Vec<(f64, f64)> = g
                .test_success
                .iter()
                .map(|(&x, s)| (x as f64, s.mean + s.se.unwrap_or(0.0)))
                .chain(g.test_success.iter().rev().map(|(&x, s)| (x as f64, s.mean - s.se.unwrap_or(0.0))))
                .collect();
            chart.draw_series(std::iter::once(Polygon::new(band, colour.mix(0.2).filled()))).map_err(plot_err)?;
            chart
                .draw_series(LineSeries::new(mean.clone(), colour.stroke_width(2)))
                .map_err(plot_err)?
                .label(format!("{} (n = {})", g.name, g.seeds.len()))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2)));
            chart.draw_series(mean.iter().map(|&p| Circle::new(p, 3, colour.filled()))).map_err(plot_err)?;
            let train: Vec<(f64, f64)> = g.train_success.iter().map(|(&w, s)| ((w + TRAIN_WINDOW) as f64, s.mean)).collect();
            chart
                .draw_series(DashedLineSeries::new(train.clone(), 6, 5, colour.stroke_width(1)))
                .map_err(plot_err)?
                .label(format!("{}: training success, 150-grasp windows", g.name))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 8, y)], colour.stroke_width(1)));
            chart.draw_series(train.iter().map(|&p| Cross::new(p, 3, colour.stroke_width(1)))).map_err(plot_err)?;
        }
        Ok(())
    })
}
