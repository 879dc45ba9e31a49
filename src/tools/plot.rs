//! PNG plots (plotters): trajectories with their errors over time, and the paper's Fig. 6 for Case Study One.

use std::path::Path;

use anyhow::{anyhow, Result};
use nalgebra::Vector3;
use plotters::prelude::*;

use super::case_study_one::{RunResult, RunTrace};

const TRUTH: RGBColor = RGBColor(30, 30, 30);
const DEAD_RECKONING: RGBColor = RGBColor(220, 60, 40);
const MAP: RGBColor = RGBColor(20, 110, 220);
const EXPERIENCE: RGBColor = RGBColor(20, 160, 90);

/// Writes the Case Study One figure (like the paper's Fig. 6): the x–y view and a depth view of the truth, dead
/// reckoning, the published trajectory and the final experience map, and the position error over time with the
/// loop-closure instants marked.
pub fn case_study_one(path: &Path, trace: &RunTrace, result: &RunResult) -> Result<()> {
    let root = BitMapBackend::new(path, (1400, 1000)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_err)?;
    let title = format!(
        "Case Study One, seed {}: ATE dead reckoning {:.2} m, Hippo 3D {:.2} m ({} loop closures)",
        result.seed, result.dr_ate_rmse_m, result.map_ate_rmse_m, result.loop_closures
    );
    let root = root.titled(&title, ("sans-serif", 24)).map_err(plot_err)?;
    let (top, bottom) = root.split_vertically(560);
    let (xy, depth) = top.split_horizontally(900);

    // x–y: east to the right, north up.
    let all = trace.truth.iter().chain(&trace.dead_reckoning).chain(&trace.published).chain(&trace.experiences);
    let (lo, hi) = bounds(all);
    let mut chart = ChartBuilder::on(&xy)
        .caption("plan view (east, north)", ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(45)
        .build_cartesian_2d(lo.y..hi.y, lo.x..hi.x)
        .map_err(plot_err)?;
    chart.configure_mesh().x_desc("east [m]").y_desc("north [m]").draw().map_err(plot_err)?;
    for (series, color, label) in [
        (&trace.truth, TRUTH, "truth"),
        (&trace.dead_reckoning, DEAD_RECKONING, "dead reckoning"),
        (&trace.published, MAP, "Hippo 3D"),
    ] {
        chart
            .draw_series(LineSeries::new(series.iter().map(|p| (p.y, p.x)), color.stroke_width(2)))
            .map_err(plot_err)?
            .label(label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(3)));
    }
    chart
        .draw_series(trace.experiences.iter().map(|p| Circle::new((p.y, p.x), 2, EXPERIENCE.filled())))
        .map_err(plot_err)?
        .label("experiences")
        .legend(|(x, y)| Circle::new((x + 10, y), 3, EXPERIENCE.filled()));
    chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(plot_err)?;

    // Depth view: north against depth (down).
    let mut chart = ChartBuilder::on(&depth)
        .caption("side view (north, depth)", ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(45)
        .build_cartesian_2d(lo.x..hi.x, hi.z..lo.z)
        .map_err(plot_err)?;
    chart.configure_mesh().x_desc("north [m]").y_desc("depth from start [m]").draw().map_err(plot_err)?;
    for (series, color) in [(&trace.truth, TRUTH), (&trace.dead_reckoning, DEAD_RECKONING), (&trace.published, MAP)] {
        chart
            .draw_series(LineSeries::new(series.iter().map(|p| (p.x, p.z)), color.stroke_width(2)))
            .map_err(plot_err)?;
    }
    chart
        .draw_series(trace.experiences.iter().map(|p| Circle::new((p.x, p.z), 2, EXPERIENCE.filled())))
        .map_err(plot_err)?;

    // Error over time.
    let error = |est: &[Vector3<f64>]| -> Vec<(f64, f64)> {
        trace.t_s.iter().zip(est.iter().zip(&trace.truth)).map(|(&t, (e, g))| (t, (e - g).norm())).collect()
    };
    let dr = error(&trace.dead_reckoning);
    let map = error(&trace.published);
    let t_end = trace.t_s.last().copied().unwrap_or(1.0).max(1.0);
    let e_max = dr.iter().chain(&map).map(|p| p.1).fold(0.1, f64::max) * 1.05;
    let mut chart = ChartBuilder::on(&bottom)
        .caption("position error (loop closures marked)", ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(45)
        .build_cartesian_2d(0.0..t_end, 0.0..e_max)
        .map_err(plot_err)?;
    chart.configure_mesh().x_desc("time [s]").y_desc("error [m]").draw().map_err(plot_err)?;
    chart
        .draw_series(
            trace
                .loop_closures_s
                .iter()
                .map(|&t| PathElement::new(vec![(t, 0.0), (t, e_max * 0.04)], EXPERIENCE.stroke_width(1))),
        )
        .map_err(plot_err)?
        .label("loop closure")
        .legend(|(x, y)| PathElement::new(vec![(x + 10, y - 6), (x + 10, y + 6)], EXPERIENCE.stroke_width(2)));
    chart
        .draw_series(LineSeries::new(dr, DEAD_RECKONING.stroke_width(2)))
        .map_err(plot_err)?
        .label("dead reckoning")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], DEAD_RECKONING.stroke_width(3)));
    chart
        .draw_series(LineSeries::new(map, MAP.stroke_width(2)))
        .map_err(plot_err)?
        .label("Hippo 3D")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], MAP.stroke_width(3)));
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(plot_err)?;
    root.present().map_err(plot_err)?;
    Ok(())
}

fn bounds<'a>(points: impl Iterator<Item = &'a Vector3<f64>>) -> (Vector3<f64>, Vector3<f64>) {
    let mut lo = Vector3::repeat(f64::INFINITY);
    let mut hi = Vector3::repeat(f64::NEG_INFINITY);
    for p in points {
        lo = lo.inf(p);
        hi = hi.sup(p);
    }
    if !lo.iter().all(|v| v.is_finite()) {
        return (Vector3::repeat(-1.0), Vector3::repeat(1.0));
    }
    let pad = Vector3::repeat(1.0);
    (lo - pad, hi + pad)
}

fn plot_err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow!("plot: {e:?}")
}

/// One trajectory for [`trajectories`]: its name, positions over time (s, NED m) and error over time (s, m).
pub struct Track<'a> {
    /// Legend.
    pub name: &'a str,
    /// (t s, position NED m).
    pub positions: Vec<(f64, Vector3<f64>)>,
    /// (t s, error m); empty for the truth.
    pub error: &'a [(f64, f64)],
}

const PALETTE: [RGBColor; 5] = [DEAD_RECKONING, MAP, EXPERIENCE, RGBColor(160, 60, 200), RGBColor(230, 150, 20)];

/// Writes the evaluation figure: the plan view (east, north), depth over time, and the error over time, for the
/// truth (first track, black) and each estimate.
pub fn trajectories(path: &Path, title: &str, tracks: &[Track]) -> Result<()> {
    let root = BitMapBackend::new(path, (1400, 1000)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_err)?;
    let root = root.titled(title, ("sans-serif", 24)).map_err(plot_err)?;
    let (top, bottom) = root.split_vertically(560);
    let (xy, depth) = top.split_horizontally(800);
    let color = |i: usize| if i == 0 { TRUTH } else { PALETTE[(i - 1) % PALETTE.len()] };
    let (lo, hi) = bounds(tracks.iter().flat_map(|t| t.positions.iter().map(|p| &p.1)));
    let times = tracks.iter().flat_map(|t| t.positions.iter().map(|p| p.0));
    let (t0, t1) = times.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), t| (a.min(t), b.max(t)));
    let (t0, t1) = if t0.is_finite() && t1 > t0 { (t0, t1) } else { (0.0, 1.0) };
    let mut chart = ChartBuilder::on(&xy)
        .caption("plan view (east, north)", ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(45)
        .build_cartesian_2d(lo.y..hi.y, lo.x..hi.x)
        .map_err(plot_err)?;
    chart.configure_mesh().x_desc("east [m]").y_desc("north [m]").draw().map_err(plot_err)?;
    for (i, track) in tracks.iter().enumerate() {
        let c = color(i);
        chart
            .draw_series(LineSeries::new(track.positions.iter().map(|(_, p)| (p.y, p.x)), c.stroke_width(2)))
            .map_err(plot_err)?
            .label(track.name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(3)));
    }
    chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(plot_err)?;
    let mut chart = ChartBuilder::on(&depth)
        .caption("depth over time", ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(45)
        .build_cartesian_2d(0.0..(t1 - t0), hi.z..lo.z)
        .map_err(plot_err)?;
    chart.configure_mesh().x_desc("time [s]").y_desc("depth (NED z) [m]").draw().map_err(plot_err)?;
    for (i, track) in tracks.iter().enumerate() {
        let points = track.positions.iter().map(|(t, p)| (t - t0, p.z));
        chart.draw_series(LineSeries::new(points, color(i).stroke_width(2))).map_err(plot_err)?;
    }
    let e_max = tracks.iter().flat_map(|t| t.error.iter().map(|e| e.1)).fold(0.1, f64::max) * 1.05;
    let mut chart = ChartBuilder::on(&bottom)
        .caption("position error", ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(45)
        .build_cartesian_2d(0.0..(t1 - t0), 0.0..e_max)
        .map_err(plot_err)?;
    chart.configure_mesh().x_desc("time [s]").y_desc("error [m]").draw().map_err(plot_err)?;
    for (i, track) in tracks.iter().enumerate().skip(1) {
        let c = color(i);
        chart
            .draw_series(LineSeries::new(track.error.iter().map(|(t, e)| (t - t0, *e)), c.stroke_width(2)))
            .map_err(plot_err)?
            .label(track.name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(3)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(plot_err)?;
    root.present().map_err(plot_err)?;
    Ok(())
}
