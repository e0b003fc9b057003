//! Plots of an [`Evaluation`] with plotters, each as PNG and SVG: the aligned trajectory
//! against ground truth (top and side view, equal axis scale), position and orientation error
//! over time, and NEES over time with the ideal value 3. Text uses the embedded DejaVu Sans.

use crate::{EvalError, Evaluation};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::Once;

const GT_COLOR: RGBColor = RGBColor(30, 30, 30);
const EST_COLOR: RGBColor = RGBColor(214, 39, 40);
const ORI_COLOR: RGBColor = RGBColor(31, 119, 180);
const POS_COLOR: RGBColor = RGBColor(44, 160, 44);
const IDEAL_COLOR: RGBColor = RGBColor(128, 128, 128);

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The embedded DejaVu Sans is a valid TrueType font; failure would leave text unrendered.
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            dejavu::sans::regular(),
        );
    });
}

/// One line of a chart.
struct Line<'a> {
    label: &'a str,
    color: RGBColor,
    pts: Vec<(f64, f64)>,
}

fn range(pts: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = pts
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-9);
    (lo - pad, hi + pad)
}

/// Expands the ranges so that one metre has the same length on both axes of a `w`×`h` plot.
fn equal_aspect(x: (f64, f64), y: (f64, f64), w: f64, h: f64) -> ((f64, f64), (f64, f64)) {
    let (dx, dy) = (x.1 - x.0, y.1 - y.0);
    let per_px = (dx / w).max(dy / h);
    let (cx, cy) = (0.5 * (x.0 + x.1), 0.5 * (y.0 + y.1));
    let (hx, hy) = (0.5 * per_px * w, 0.5 * per_px * h);
    ((cx - hx, cx + hx), (cy - hy, cy + hy))
}

#[allow(clippy::too_many_arguments)]
fn chart<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    title: &str,
    xlabel: &str,
    ylabel: &str,
    lines: &[Line<'_>],
    hline: Option<(f64, &str)>,
    equal: bool,
    y_from_zero: bool,
) -> Result<(), String> {
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    let mut xr = range(lines.iter().flat_map(|l| l.pts.iter().map(|p| p.0)));
    let mut yr = range(
        lines
            .iter()
            .flat_map(|l| l.pts.iter().map(|p| p.1))
            .chain(hline.map(|h| h.0)),
    );
    if y_from_zero {
        // A small margin below zero keeps the thick line at 0 visible.
        yr.0 = -0.02 * yr.1;
    }
    let (w, h) = area.dim_in_pixel();
    if equal {
        (xr, yr) = equal_aspect(xr, yr, f64::from(w) - 110.0, f64::from(h) - 110.0);
    }
    let mut c = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 26))
        .margin(12)
        .x_label_area_size(50)
        .y_label_area_size(80)
        .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)
        .map_err(e)?;
    c.configure_mesh()
        .x_desc(xlabel)
        .y_desc(ylabel)
        .label_style(("sans-serif", 16))
        .axis_desc_style(("sans-serif", 19))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(e)?;
    // Trajectories: 2 px; dense time series: 1 px.
    let width = if equal { 2 } else { 1 };
    for l in lines {
        let color = l.color;
        // NaN (skipped) values split the line.
        for seg in l.pts.split(|p| !p.1.is_finite()) {
            c.draw_series(LineSeries::new(
                seg.iter().copied(),
                color.stroke_width(width),
            ))
            .map_err(e)?;
        }
        c.draw_series(std::iter::once(PathElement::new(
            Vec::<(f64, f64)>::new(),
            color,
        )))
        .map_err(e)?
        .label(l.label)
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], color.stroke_width(3)));
    }
    if let Some((v, label)) = hline {
        c.draw_series(LineSeries::new(
            [(xr.0, v), (xr.1, v)],
            IDEAL_COLOR.stroke_width(2),
        ))
        .map_err(e)?
        .label(label)
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], IDEAL_COLOR.stroke_width(3)));
    }
    c.configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 17))
        .draw()
        .map_err(e)?;
    Ok(())
}

fn trajectory_fig<DB: DrawingBackend>(
    ev: &Evaluation,
    root: &DrawingArea<DB, Shift>,
) -> Result<(), String> {
    let s = &ev.series;
    let panels = root.split_evenly((1, 2));
    let est_label = format!(
        "estimate (aligned {})",
        ev.report
            .ate
            .as_ref()
            .map_or("none".into(), |a| a.align.to_string())
    );
    for (k, (area, (name, yl))) in panels
        .iter()
        .zip([("Top view (x-y)", "y [m]"), ("Side view (x-z)", "z [m]")])
        .enumerate()
    {
        let pick = |p: &geometry::SE3<f64>| (p.t.x, if k == 0 { p.t.y } else { p.t.z });
        let lines = [
            Line {
                label: "ground truth",
                color: GT_COLOR,
                pts: s.gt.iter().map(pick).collect(),
            },
            Line {
                label: &est_label,
                color: EST_COLOR,
                pts: s.est_aligned.iter().map(pick).collect(),
            },
        ];
        chart(area, name, "x [m]", yl, &lines, None, true, false)?;
    }
    Ok(())
}

/// (time, value) points of a per-pair series.
fn over_time(t_s: &[f64], v: &[f64]) -> Vec<(f64, f64)> {
    t_s.iter().copied().zip(v.iter().copied()).collect()
}

fn error_fig<DB: DrawingBackend>(
    ev: &Evaluation,
    root: &DrawingArea<DB, Shift>,
) -> Result<(), String> {
    let s = &ev.series;
    let panels = root.split_evenly((2, 1));
    let zip = |v: &[f64]| over_time(&s.t_s, v);
    let (pr, or) = ev
        .report
        .ate
        .as_ref()
        .map_or((0.0, 0.0), |a| (a.rmse_m, a.rmse_deg));
    chart(
        &panels[0],
        &format!("Position error (RMSE {pr:.4} m)"),
        "time [s]",
        "position error [m]",
        &[Line {
            label: "|p_gt - p_est|",
            color: POS_COLOR,
            pts: zip(&s.pos_err_m),
        }],
        None,
        false,
        true,
    )?;
    chart(
        &panels[1],
        &format!("Orientation error (RMSE {or:.4} deg)"),
        "time [s]",
        "orientation error [deg]",
        &[Line {
            label: "|Log(R_est^T R_gt)|",
            color: ORI_COLOR,
            pts: zip(&s.ori_err_deg),
        }],
        None,
        false,
        true,
    )
}

fn nees_fig<DB: DrawingBackend>(
    ev: &Evaluation,
    root: &DrawingArea<DB, Shift>,
) -> Result<(), String> {
    let s = &ev.series;
    let Some((no, np)) = &s.nees else {
        return Ok(());
    };
    let panels = root.split_evenly((2, 1));
    let zip = |v: &[f64]| over_time(&s.t_s, v);
    let (mo, mp) = ev
        .report
        .nees
        .as_ref()
        .map_or((0.0, 0.0), |n| (n.ori, n.pos));
    chart(
        &panels[0],
        &format!("Orientation NEES (mean {mo:.3})"),
        "time [s]",
        "NEES (3 DoF) [-]",
        &[Line {
            label: "orientation NEES",
            color: ORI_COLOR,
            pts: zip(no),
        }],
        Some((3.0, "ideal (3)")),
        false,
        true,
    )?;
    chart(
        &panels[1],
        &format!("Position NEES (mean {mp:.3})"),
        "time [s]",
        "NEES (3 DoF) [-]",
        &[Line {
            label: "position NEES",
            color: POS_COLOR,
            pts: zip(np),
        }],
        Some((3.0, "ideal (3)")),
        false,
        true,
    )
}

#[derive(Clone, Copy)]
enum Fig {
    Trajectory,
    Errors,
    Nees,
}

fn draw<DB: DrawingBackend>(
    fig: Fig,
    ev: &Evaluation,
    root: &DrawingArea<DB, Shift>,
) -> Result<(), String> {
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    match fig {
        Fig::Trajectory => trajectory_fig(ev, root)?,
        Fig::Errors => error_fig(ev, root)?,
        Fig::Nees => nees_fig(ev, root)?,
    }
    root.present().map_err(|e| e.to_string())
}

/// Writes `trajectory`, `errors` and (with covariances) `nees` as PNG and SVG into `dir`
/// (created if missing); returns the files written.
pub fn write_plots(ev: &Evaluation, dir: &Path) -> Result<Vec<PathBuf>, EvalError> {
    register_font();
    std::fs::create_dir_all(dir)
        .map_err(|e| EvalError::Output(format!("{}: {e}", dir.display())))?;
    let mut figs = vec![
        ("trajectory", (1600, 800), Fig::Trajectory),
        ("errors", (1400, 900), Fig::Errors),
    ];
    if ev.series.nees.is_some() {
        figs.push(("nees", (1400, 900), Fig::Nees));
    }
    let mut out = Vec::new();
    for (name, size, fig) in figs {
        let fail = |p: &Path, m: String| EvalError::Output(format!("{}: {m}", p.display()));
        let p = dir.join(format!("{name}.png"));
        draw(fig, ev, &BitMapBackend::new(&p, size).into_drawing_area())
            .map_err(|m| fail(&p, m))?;
        out.push(p);
        let p = dir.join(format!("{name}.svg"));
        draw(fig, ev, &SVGBackend::new(&p, size).into_drawing_area()).map_err(|m| fail(&p, m))?;
        out.push(p);
    }
    Ok(out)
}

const SERIES_COLORS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
];

/// One panel of [`write_series`]: a title, the y-axis label and named `(x, y)` series.
pub struct Panel<'a> {
    /// Panel title.
    pub title: &'a str,
    /// x-axis label (with units).
    pub xlabel: &'a str,
    /// y-axis label (with units).
    pub ylabel: &'a str,
    /// Named series.
    pub series: Vec<(&'a str, Vec<(f64, f64)>)>,
}

fn draw_panels<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    panels: &[Panel<'_>],
) -> Result<(), String> {
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let areas = root.split_evenly((panels.len().max(1), 1));
    for (p, area) in panels.iter().zip(&areas) {
        let lines: Vec<Line<'_>> = p
            .series
            .iter()
            .enumerate()
            .map(|(k, (label, pts))| Line {
                label,
                color: SERIES_COLORS[k % SERIES_COLORS.len()],
                pts: pts.clone(),
            })
            .collect();
        chart(
            area, p.title, p.xlabel, p.ylabel, &lines, None, false, false,
        )?;
    }
    root.present().map_err(|e| e.to_string())
}

/// Writes panels of time series stacked vertically as `<stem>.png` and `<stem>.svg` (e.g. the
/// smoother's gauge diagnostics: log10 |ΔE| per direction and the prior's smallest eigenvalue
/// over time); returns the files written.
pub fn write_series(stem: &Path, panels: &[Panel<'_>]) -> Result<Vec<PathBuf>, EvalError> {
    register_font();
    if let Some(d) = stem.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(d)
            .map_err(|e| EvalError::Output(format!("{}: {e}", d.display())))?;
    }
    let size = (1400, 450 * panels.len().max(1) as u32);
    let fail = |p: &Path, m: String| EvalError::Output(format!("{}: {m}", p.display()));
    let png = stem.with_extension("png");
    draw_panels(&BitMapBackend::new(&png, size).into_drawing_area(), panels)
        .map_err(|m| fail(&png, m))?;
    let svg = stem.with_extension("svg");
    draw_panels(&SVGBackend::new(&svg, size).into_drawing_area(), panels)
        .map_err(|m| fail(&svg, m))?;
    Ok(vec![png, svg])
}
