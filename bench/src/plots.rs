//! The bench report's plots (SVG), drawn from `bench.json` alone, as the tables are: the
//! latency distribution of each stage (alone, and in the pipeline at `--speed 0`), and the
//! whole pipeline's decisions per second over the `--speed 0` run.

use std::path::{Path, PathBuf};

use plotters::prelude::*;
use serde_json::Value;

use crate::report::STAGE_ORDER;

/// Drawing failed, or `bench.json` lacks what a plot draws.
#[derive(Debug, thiserror::Error)]
#[error("plot {path}: {message}")]
pub struct PlotError {
    pub path: String,
    pub message: String,
}

/// The latency plot's file.
pub const STAGE_LATENCY: &str = "stages-latency.svg";
/// The throughput plot's file.
pub const THROUGHPUT: &str = "pipeline-throughput.svg";

/// `[quantile, microseconds]` points of one distribution, in order.
type Curve = Vec<(f64, f64)>;

fn curve(v: Option<&Value>) -> Curve {
    v.and_then(Value::as_array)
        .map(|pts| {
            pts.iter()
                .filter_map(|p| Some((p.get(0)?.as_f64()?, p.get(1)?.as_f64()?)))
                .collect()
        })
        .unwrap_or_default()
}

/// What `doc` has the figures to draw: the stages' latency curves (alone, in the pipeline)
/// and the pipeline's decision counts over time.
struct Drawable {
    alone: Vec<(String, Curve)>,
    in_pipeline: Vec<(String, Curve)>,
    over_time: Curve,
}

impl Drawable {
    fn of(doc: &Value) -> Self {
        let alone = STAGE_ORDER
            .iter()
            .filter_map(|&s| {
                let c = curve(doc.get("stages")?.get(s)?.get("quantiles_us"));
                (!c.is_empty()).then(|| (s.to_string(), c))
            })
            .collect();
        let in_pipeline = STAGE_ORDER
            .iter()
            .filter_map(|&s| {
                let st = doc.get("pipeline")?.get("speed0")?.get("stages")?.get(s)?;
                let c = curve(st.get("latency_quantiles_us"));
                (!c.is_empty()).then(|| (s.to_string(), c))
            })
            .collect();
        let over_time = curve(
            doc.get("pipeline")
                .and_then(|p| p.get("speed0"))
                .and_then(|s| s.get("decisions_over_time")),
        );
        Self {
            alone,
            in_pipeline,
            over_time,
        }
    }

    fn latency(&self) -> bool {
        !self.alone.is_empty() || !self.in_pipeline.is_empty()
    }

    fn throughput(&self) -> bool {
        self.over_time.len() >= 2
    }
}

/// The plot files [`write_all`] writes for `doc`, with what each shows (the report links them).
pub fn planned(doc: &Value) -> Vec<(&'static str, &'static str)> {
    let d = Drawable::of(doc);
    let mut out = Vec::new();
    if d.latency() {
        out.push((
            STAGE_LATENCY,
            "work per item of each stage, alone and in the pipeline",
        ));
    }
    if d.throughput() {
        out.push((THROUGHPUT, "decisions per second over the --speed 0 run"));
    }
    out
}

/// Writes every plot `doc` has the figures for into `dir`; the files written.
pub fn write_all(doc: &Value, dir: &Path) -> Result<Vec<PathBuf>, PlotError> {
    let d = Drawable::of(doc);
    let mut written = Vec::new();
    if d.latency() {
        let path = dir.join(STAGE_LATENCY);
        latency(&path, &d.alone, &d.in_pipeline)?;
        written.push(path);
    }
    if d.throughput() {
        let path = dir.join(THROUGHPUT);
        throughput(&path, &d.over_time)?;
        written.push(path);
    }
    Ok(written)
}

fn err(path: &Path) -> impl Fn(&dyn std::fmt::Display) -> PlotError + '_ {
    move |e| PlotError {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// Two panels of cumulative distributions (work per item, log scale): each stage alone, and
/// each in the pipeline at `--speed 0`.
fn latency(
    path: &Path,
    alone: &[(String, Curve)],
    in_pipeline: &[(String, Curve)],
) -> Result<(), PlotError> {
    let err = err(path);
    let root = SVGBackend::new(path, (1200, 480)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let panels = root.split_evenly((1, 2));
    let all = alone.iter().chain(in_pipeline);
    let (lo, hi) = all
        .flat_map(|(_, c)| c.iter().map(|p| p.1))
        .filter(|v| *v > 0.0)
        .fold((f64::MAX, f64::MIN), |(lo, hi), v| (lo.min(v), hi.max(v)));
    let (lo, hi) = if lo <= hi {
        (lo * 0.8, hi * 1.25)
    } else {
        (0.1, 10.0)
    };
    for (panel, (title, curves)) in panels.iter().zip([
        ("each stage alone, on recorded inputs", alone),
        ("each stage in the pipeline at --speed 0", in_pipeline),
    ]) {
        let mut chart = ChartBuilder::on(panel)
            .caption(title, ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d((lo..hi).log_scale(), 0f64..1f64)
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .x_desc("work per item (us, log scale)")
            .y_desc("fraction of items at most")
            .draw()
            .map_err(|e| err(&e))?;
        for (name, c) in curves {
            let i = STAGE_ORDER.iter().position(|s| s == name).unwrap_or(0);
            let color = Palette99::pick(i).to_rgba();
            chart
                .draw_series(LineSeries::new(
                    c.iter().map(|&(q, us)| (us.max(lo), q)),
                    color.stroke_width(2),
                ))
                .map_err(|e| err(&e))?
                .label(name.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 14, y)], color.stroke_width(2))
                });
        }
        if !curves.is_empty() {
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::LowerRight)
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .draw()
                .map_err(|e| err(&e))?;
        }
    }
    root.present().map_err(|e| err(&e))
}

/// Decisions per second over the `--speed 0` run, from the decision count sampled as it ran.
fn throughput(path: &Path, counts: &[(f64, f64)]) -> Result<(), PlotError> {
    let err = err(path);
    let rates: Vec<(f64, f64)> = counts
        .windows(2)
        .filter(|w| w[1].0 > w[0].0)
        .map(|w| {
            (
                (w[0].0 + w[1].0) / 2.0,
                (w[1].1 - w[0].1) / (w[1].0 - w[0].0),
            )
        })
        .collect();
    let t_max = counts.last().map_or(1.0, |p| p.0).max(1e-3);
    let r_max = rates.iter().map(|p| p.1).fold(1.0, f64::max) * 1.1;
    let root = SVGBackend::new(path, (1000, 420)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "the whole pipeline at --speed 0: decisions per second over the run",
            ("sans-serif", 18),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0f64..t_max, 0f64..r_max)
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc("seconds since the launch (start-up included)")
        .y_desc("decisions per second")
        .draw()
        .map_err(|e| err(&e))?;
    chart
        .draw_series(LineSeries::new(rates, BLUE.stroke_width(2)))
        .map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn both_plots_are_drawn_from_bench_json_with_their_stages() {
        let doc = serde_json::json!({
            "stages": {
                "affordance": {"quantiles_us": [[0.0, 200.0], [0.5, 300.0], [1.0, 900.0]]},
                "fusion": {"quantiles_us": [[0.0, 10.0], [0.5, 17.0], [1.0, 60.0]]}
            },
            "pipeline": {"speed0": {
                "stages": {"text-encoder": {"latency_quantiles_us": [[0.0, 20.0], [1.0, 400.0]]}},
                "decisions_over_time": [[0.0, 0.0], [1.0, 0.0], [2.0, 1500.0], [3.0, 3000.0]]
            }}
        });
        let dir = tempfile::tempdir().unwrap();
        let files = write_all(&doc, dir.path()).unwrap();
        assert_eq!(files.len(), 2);
        assert_eq!(planned(&doc).len(), 2, "the report links what is written");
        let svg = std::fs::read_to_string(dir.path().join(STAGE_LATENCY)).unwrap();
        for label in ["affordance", "fusion", "text-encoder", "each stage alone"] {
            assert!(svg.contains(label), "{label} missing");
        }
        let svg = std::fs::read_to_string(dir.path().join(THROUGHPUT)).unwrap();
        assert!(svg.contains("decisions per second"));
        assert!(
            svg.contains("<polyline") || svg.contains("<path"),
            "no line drawn"
        );
    }

    #[test]
    fn nothing_to_draw_writes_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let files = write_all(&serde_json::json!({"transport": []}), dir.path()).unwrap();
        assert!(files.is_empty());
    }
}
