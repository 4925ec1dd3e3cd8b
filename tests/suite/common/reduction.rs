//! Helpers of the reduction tests: reading the Parquet outputs and judging pulls.

use std::path::{Path, PathBuf};

use hotspot::hardware::emitter::lit_emitters;
use polars::prelude::*;

pub fn read_frame(path: &Path) -> DataFrame {
    ParquetReader::new(std::fs::File::open(path).unwrap()).finish().unwrap()
}

pub fn f64s(frame: &DataFrame, name: &str) -> Vec<f64> {
    frame.column(name).unwrap().cast(&DataType::Float64).unwrap().f64().unwrap().into_no_null_iter().collect()
}

pub fn mean_and_spread(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    (mean, (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt())
}

/// Every map pixel against the true beam of its feed and pol (best scale per map), in
/// units of its σ.
pub fn pixel_pulls(maps: &DataFrame, truth: &[hotspot::beam::BeamEntry]) -> Vec<f64> {
    let (feeds, pols) = (f64s(maps, "feed"), f64s(maps, "pol"));
    let (x, y, v, s) = (f64s(maps, "x_m"), f64s(maps, "y_m"), f64s(maps, "value"), f64s(maps, "sigma"));
    let mut groups: std::collections::BTreeMap<(u32, u32), Vec<usize>> = Default::default();
    for k in 0..feeds.len() {
        groups.entry((feeds[k] as u32, pols[k] as u32)).or_default().push(k);
    }
    let mut pulls = Vec::new();
    for ((feed, pol), rows) in groups {
        let beam = truth.iter().find(|b| b.feed == feed && b.pol.is_none_or(|p| p == pol)).unwrap().beam;
        let model: Vec<f64> = rows
            .iter()
            .map(|&k| {
                let at = hotspot::geometry::Point::new(x[k], y[k]);
                lit_emitters(1).iter().map(|o| beam.response(at + o)).sum::<f64>()
            })
            .collect();
        let w: Vec<f64> = rows.iter().map(|&k| s[k].powi(-2)).collect();
        let scale = rows.iter().zip(&model).zip(&w).map(|((&k, m), w)| w * v[k] * m).sum::<f64>()
            / model.iter().zip(&w).map(|(m, w)| w * m * m).sum::<f64>();
        pulls.extend(rows.iter().zip(&model).map(|(&k, m)| (v[k] - scale * m) / s[k]));
    }
    pulls
}

/// Pulls (error ÷ reported σ) are honest: spread 0.8–1.25 and no bias beyond 2σ.
pub fn assert_pulls_are_honest(sets: &[(&str, &Vec<f64>)]) {
    for (name, pulls) in sets {
        let (mean, spread) = mean_and_spread(pulls);
        let n = pulls.len() as f64;
        assert!((0.8..1.25).contains(&spread), "{name} pulls: spread {spread} over {n}");
        assert!(mean.abs() < 2.0 * spread / n.sqrt(), "{name} pulls: mean {mean} ± {}", spread / n.sqrt());
        println!("{name}: {n} pulls, mean {mean:+.3}, spread {spread:.3}");
    }
}

/// Reduces a generated measurement folder (`channels.csv`, `run/`, `truth.csv` as the
/// prediction) from `timestreams` into `DATA/reduced`; returns it and what reduce printed.
pub fn reduce_measurement(data: &Path, timestreams: &Path) -> (PathBuf, String) {
    let out = data.join("reduced");
    let output = super::hotspot(&[
        "reduce",
        "--timestreams",
        super::path_str(timestreams),
        "--channels",
        super::path_str(&data.join("channels.csv")),
        "--run",
        super::path_str(&data.join("run")),
        "--predicted",
        super::path_str(&data.join("truth.csv")),
        "--out",
        super::path_str(&out),
    ]);
    assert!(output.status.success(), "{}", super::stderr(&output));
    (out, String::from_utf8_lossy(&output.stdout).into_owned())
}

/// fits.csv rows as maps from column name to text.
pub fn fit_rows(out: &Path) -> Vec<std::collections::BTreeMap<String, String>> {
    let text = std::fs::read_to_string(out.join("fits.csv")).unwrap();
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    text.lines()
        .skip(1)
        .map(|l| header.iter().map(|h| h.to_string()).zip(l.split(',').map(str::to_string)).collect())
        .collect()
}
