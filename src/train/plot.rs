//! `RUN/loss.png` (issue 10 "Training"): the training loss of every step and the validation loss
//! of every checkpoint against the step, from 0 on a linear axis, redrawn from `metrics.csv` at each
//! checkpoint (so a killed run's plot shows what its last checkpoint knew).
//!
//! Drawn with `plotters`' bitmap backend into memory, encoded with the `png` crate canopy already
//! uses, written atomically. Text uses the DejaVu Sans font embedded in the binary
//! (`assets/fonts`, Bitstream Vera licence): plotters' system-font path (font-kit) would need
//! fontconfig and FreeType on every machine.

use std::path::Path;
use std::sync::OnceLock;

use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};

use super::TrainError;
use super::metrics::MetricsRow;
use crate::dataset::atomic::write_atomic;

/// The figure's size in pixels.
pub const WIDTH: u32 = 960;
pub const HEIGHT: u32 = 600;

/// The family name the embedded font is registered under.
const FAMILY: &str = "sans-serif";
static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// What the figure shows, besides the rows.
#[derive(Debug, Clone)]
pub struct PlotLabels {
    /// The title, e.g. the run's directory name.
    pub title: String,
    /// The loss axis, e.g. "L1 loss (normalized actions)".
    pub loss: String,
}

/// Registers the embedded font once; `Err` if plotters refuses it (a corrupt build).
fn font() -> Result<(), String> {
    static REGISTERED: OnceLock<Result<(), String>> = OnceLock::new();
    REGISTERED
        .get_or_init(|| {
            register_font(FAMILY, FontStyle::Normal, FONT)
                .map_err(|_| "the embedded DejaVu Sans font does not parse".to_string())
        })
        .clone()
}

/// Draws the loss curves of `rows` and writes them to `path` as a PNG (temp file + rename).
/// Rows without a loss (or with a non-finite one) are skipped.
pub fn write_loss_plot(
    path: &Path,
    labels: &PlotLabels,
    rows: &[MetricsRow],
) -> Result<(), TrainError> {
    let plot_error = |message: String| TrainError::Plot {
        path: path.to_path_buf(),
        message,
    };
    let png = render(labels, rows).map_err(plot_error)?;
    write_atomic(path, &png).map_err(TrainError::RunFile)?;
    Ok(())
}

/// The figure as PNG bytes.
pub fn render(labels: &PlotLabels, rows: &[MetricsRow]) -> Result<Vec<u8>, String> {
    font()?;
    let positive = |v: Option<f64>| v.filter(|v| v.is_finite());
    let train: Vec<(f64, f64)> = rows
        .iter()
        .filter_map(|r| positive(r.train_loss).map(|l| (r.step as f64, l)))
        .collect();
    let val: Vec<(f64, f64)> = rows
        .iter()
        .filter_map(|r| positive(r.val_loss).map(|l| (r.step as f64, l)))
        .collect();
    let losses = || train.iter().chain(&val).map(|p| p.1);
    let Some(hi) = losses().reduce(f64::max) else {
        return Err("metrics.csv has no loss to plot yet".into());
    };
    // From 0 (losses are >= 0), so the eye reads ratios of heights as ratios of losses.
    let (lo, hi) = (losses().fold(0f64, f64::min), hi.max(1e-12) * 1.05);
    let last_step = rows.iter().map(|r| r.step).max().unwrap_or(0).max(1) as f64;

    let mut rgb = vec![0u8; (WIDTH * HEIGHT * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (WIDTH, HEIGHT)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let mut chart = ChartBuilder::on(&root)
            .caption(&labels.title, (FAMILY, 24))
            .margin(16)
            .x_label_area_size(48)
            .y_label_area_size(72)
            .build_cartesian_2d(0f64..last_step, lo..hi)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc("step")
            .y_desc(labels.loss.as_str())
            .x_labels(10)
            .y_labels(8)
            .x_label_formatter(&|x| format!("{x:.0}"))
            .light_line_style(RGBColor(238, 238, 238))
            .label_style((FAMILY, 15))
            .axis_desc_style((FAMILY, 17))
            .draw()
            .map_err(|e| e.to_string())?;
        let train_colour = RGBColor(31, 119, 180);
        let val_colour = RGBColor(214, 39, 40);
        chart
            .draw_series(LineSeries::new(train.iter().copied(), train_colour))
            .map_err(|e| e.to_string())?
            .label("training loss (one batch)")
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], train_colour));
        chart
            .draw_series(LineSeries::new(
                val.iter().copied(),
                val_colour.stroke_width(2),
            ))
            .map_err(|e| e.to_string())?
            .label("validation loss (EMA weights)")
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 24, y)], val_colour.stroke_width(2))
            });
        chart
            .draw_series(val.iter().map(|&p| Circle::new(p, 4, val_colour.filled())))
            .map_err(|e| e.to_string())?;
        chart
            .configure_series_labels()
            .label_font((FAMILY, 15))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(|e| e.to_string())?;
        root.present().map_err(|e| e.to_string())?;
    }
    let mut png = Vec::new();
    crate::inspect::render::write_rgb_png(&mut png, WIDTH, HEIGHT, &rgb)
        .map_err(|e| format!("png: {e}"))?;
    Ok(png)
}
