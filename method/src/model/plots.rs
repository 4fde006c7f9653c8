//! The reproduction's plots (SVG): the gate per fold per configuration, top-1 by tier, top-1 by
//! reference type.

use std::path::Path;

use plotters::prelude::*;
use serde_json::Value;

/// Drawing failed.
#[derive(Debug, thiserror::Error)]
#[error("plot {path}: {message}")]
pub struct PlotError {
    pub path: String,
    pub message: String,
}

/// A grouped bar chart: one group per x label, one bar per series in each group.
pub fn grouped_bars(
    path: &Path,
    title: &str,
    y_label: &str,
    groups: &[String],
    series: &[(String, Vec<f64>)],
    y_max: f64,
) -> Result<(), PlotError> {
    let err = |e: &dyn std::fmt::Display| PlotError {
        path: path.display().to_string(),
        message: e.to_string(),
    };
    let root = SVGBackend::new(path, (1000, 520)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0f64..groups.len().max(1) as f64, 0f64..y_max)
        .map_err(|e| err(&e))?;
    let labels = groups.to_vec();
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(groups.len().max(1) * 2 + 1)
        .x_label_formatter(&|x| {
            let i = x.floor() as usize;
            if (x - i as f64 - 0.5).abs() < 0.26 {
                labels.get(i).cloned().unwrap_or_default()
            } else {
                String::new()
            }
        })
        .y_desc(y_label)
        .draw()
        .map_err(|e| err(&e))?;
    let w = 0.8 / series.len().max(1) as f64;
    for (si, (name, vals)) in series.iter().enumerate() {
        let color = Palette99::pick(si).to_rgba();
        chart
            .draw_series(
                vals.iter()
                    .enumerate()
                    .filter(|(_, v)| v.is_finite())
                    .map(|(gi, v)| {
                        let x0 = gi as f64 + 0.1 + si as f64 * w;
                        Rectangle::new([(x0, 0.0), (x0 + w * 0.9, *v)], color.filled())
                    }),
            )
            .map_err(|e| err(&e))?
            .label(name.clone())
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 12, y + 5)], color.filled()));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))
}

fn grouped_from(table: &Value, key: &str) -> (Vec<String>, Vec<(String, Vec<f64>)>) {
    let Some(groups) = table[key].as_object() else {
        return (Vec::new(), Vec::new());
    };
    let names: Vec<String> = groups.keys().cloned().collect();
    let series = super::tables::grouped_configs(table, key)
        .iter()
        .map(|c| {
            (
                c.clone(),
                names
                    .iter()
                    .map(|n| groups[n]["rows"][c]["mean"].as_f64().unwrap_or(f64::NAN))
                    .collect(),
            )
        })
        .collect();
    (names, series)
}

/// Writes `gate_per_fold.svg`, `top1_by_tier.svg` and `top1_by_type.svg`.
pub fn write_all(out: &Path, t1: &Value, t2: &Value, t3: &Value) -> Result<(), PlotError> {
    let folds: Vec<String> = t1["fold_rooms"]
        .as_array()
        .map(|v| {
            v.iter()
                .filter_map(|x| x.as_str().map(String::from))
                .collect()
        })
        .unwrap_or_default();
    let series: Vec<(String, Vec<f64>)> = t1["rows"]
        .as_object()
        .map(|rows| {
            rows.iter()
                .filter_map(|(n, r)| {
                    let v: Vec<f64> = r.get("alpha")?["per_fold"]
                        .as_array()?
                        .iter()
                        .map(|x| x.as_f64().unwrap_or(f64::NAN))
                        .collect();
                    Some((n.clone(), v))
                })
                .collect()
        })
        .unwrap_or_default();
    grouped_bars(
        &out.join("gate_per_fold.svg"),
        "Gate a (weight of pose) per held-out room",
        "a",
        &folds,
        &series,
        1.0,
    )?;
    let (tiers, s2) = grouped_from(t2, "tiers");
    grouped_bars(
        &out.join("top1_by_tier.svg"),
        "Top-1 by gesture tier",
        "top-1 (%)",
        &tiers,
        &s2,
        100.0,
    )?;
    let (types, s3) = grouped_from(t3, "types");
    grouped_bars(
        &out.join("top1_by_type.svg"),
        "Top-1 by reference type",
        "top-1 (%)",
        &types,
        &s3,
        100.0,
    )
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn writes_an_svg_with_its_labels() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.svg");
        grouped_bars(
            &p,
            "Title here",
            "y",
            &["T1".into(), "T2".into()],
            &[
                ("P".into(), vec![10.0, 20.0]),
                ("T".into(), vec![5.0, f64::NAN]),
            ],
            100.0,
        )
        .unwrap();
        let s = std::fs::read_to_string(&p).unwrap();
        assert!(
            s.starts_with("<svg")
                && s.contains("Title here")
                && s.contains("T1")
                && s.contains("<rect"),
            "{}",
            &s[..200.min(s.len())]
        );
    }
}
