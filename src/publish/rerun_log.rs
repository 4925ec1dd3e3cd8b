//! Publishing a reduction to Rerun (`.rrd`, a spawned viewer, or a running one).
//!
//! Entity layout (`viz/entity_layout.md`), all positions in millimetres of the mapper
//! frame, timelines `dwell` (sequence) and `time` (UTC):
//! - `mirror/frame` — frame outline and eyelets (static); `mirror/plan` — plan points in
//!   visiting order (static);
//! - `mapper/raft/commanded`, `mapper/raft/true` (simulated runs) — per dwell;
//! - `timestreams/feed{FF}/{channel}` — samples of a few channels; `timestreams/chop` — the
//!   emitter state;
//! - `lockin/feed{FF}/pol{P}` — the co-added map value at each grid dwell;
//! - `maps/feed{FF}/pol{P}` — the map as a colour image placed in mirror coordinates;
//! - `fits/feed{FF}/pol{P}/measured`, `/predicted` — half-maximum ellipses; `/values` — text;
//! - `report` — the report as a markdown document.

use std::path::{Path, PathBuf};

use crate::beam::results::FeedResult;
use crate::error::{Error, Result};
use crate::geometry::Point;
use crate::publish::maps::{half_max_contour, value_range};
use crate::reduce::products::MapImage;
use crate::rundir::{read_run_log, read_truth, RunMeta};

/// Where the recording goes.
#[derive(Debug, Clone, PartialEq)]
pub enum RerunTarget {
    Save(PathBuf),
    Spawn,
    Connect(String),
}

pub(crate) fn rerun_error(e: impl std::fmt::Display) -> Error {
    Error::Runtime(format!("Rerun: {e}"))
}

/// A few samples of one channel: (feed, channel name, times, values).
pub type Series = (u32, String, Vec<f64>, Vec<f32>);

/// Everything published.
pub struct PublishInputs<'a> {
    pub run: Option<&'a Path>,
    pub maps: &'a [MapImage],
    pub results: &'a [FeedResult],
    /// A few channels' timestreams: (feed, channel name, times, values).
    pub timestreams: &'a [Series],
    /// The report's markdown (None: a recording without one).
    pub report: Option<&'a str>,
}

/// Publishes; returns a one-line description of where it went.
pub fn publish(inputs: &PublishInputs<'_>, target: &RerunTarget) -> Result<String> {
    let builder = rerun::RecordingStreamBuilder::new("hotspot");
    // A file is recorded to a temporary and renamed once complete: an interrupted write
    // never leaves a truncated recording under the final name.
    let staged = match target {
        RerunTarget::Save(path) => {
            let path = crate::csvio::output_target(path)?;
            if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
                std::fs::create_dir_all(parent).map_err(|e| Error::writing(parent, e))?;
            }
            let temporary = crate::csvio::partial_path(&path);
            Some((path, temporary))
        }
        _ => None,
    };
    let result = match &staged {
        Some((path, temporary)) => builder
            .save(temporary)
            .map_err(rerun_error)
            .and_then(|rec| {
                let logged = record(&rec, inputs);
                // Dropping the stream closes the file before it is renamed.
                let flushed = rec.flush_blocking().map_err(rerun_error);
                drop(rec);
                logged.and(flushed)
            })
            // The recorder's own messages ("File-writer thread shut down prematurely" on a
            // full disk) do not say which file.
            .map_err(|e| Error::Runtime(format!("writing {}: {e}", path.display()))),
        None => {
            let rec = match target {
                RerunTarget::Connect(address) => builder.connect_grpc_opts(address.clone()).map_err(rerun_error)?,
                _ => builder.spawn().map_err(rerun_error)?,
            };
            record(&rec, inputs).and_then(|()| rec.flush_blocking().map_err(rerun_error))
        }
    };
    if let Some((path, temporary)) = &staged {
        match result.and_then(|()| std::fs::rename(temporary, path).map_err(|e| Error::writing(path, e))) {
            Ok(()) => {}
            Err(e) => {
                let _ = std::fs::remove_file(temporary);
                return Err(e);
            }
        }
    } else {
        result?;
    }
    Ok(match target {
        RerunTarget::Save(path) => format!("wrote {}", path.display()),
        RerunTarget::Spawn => "streamed to a spawned Rerun viewer".into(),
        RerunTarget::Connect(address) => format!("streamed to {address}"),
    })
}

/// The viewer layout the recording opens with: left, the mirror (frame, plan, raft, every
/// map and its ellipses, north up) over the timestreams; right, tabs of one view per map
/// with its own ellipses, the lock-in values per dwell, and the report.
pub(crate) fn layout(maps: &[MapImage]) -> rerun::blueprint::Blueprint {
    use rerun::blueprint::{
        Blueprint, Grid, Horizontal, Spatial2DView, Tabs, TextDocumentView, TimeSeriesView, Vertical,
    };
    let overview = Spatial2DView::new("mirror").with_origin("/").with_contents([
        "+ /mirror/**",
        "+ /mapper/**",
        "+ /maps/**",
        "+ /fits/**",
    ]);
    let timestreams = TimeSeriesView::new("timestreams").with_origin("/timestreams");
    let per_map: Vec<rerun::blueprint::ContainerLike> = maps
        .iter()
        .map(|m| {
            let (feed, pol) = (m.feed, m.pol);
            Spatial2DView::new(format!("feed {feed} pol {pol}"))
                .with_origin("/")
                .with_contents([
                    format!("+ /maps/feed{feed:02}/pol{pol}"),
                    format!("+ /fits/feed{feed:02}/pol{pol}/**"),
                ])
                .into()
        })
        .collect();
    let columns = (per_map.len() as f64).sqrt().ceil().max(1.0) as u32;
    let tabs = Tabs::new([
        Grid::new(per_map).with_name("maps").with_grid_columns(columns).into(),
        TimeSeriesView::new("lock-in per dwell").with_origin("/lockin").into(),
        TextDocumentView::new("report").with_origin("/report").into(),
    ]);
    Blueprint::new(Horizontal::new([
        Vertical::new([overview.into(), timestreams.into()]).with_row_shares([3.0, 1.0]).into(),
        tabs.into(),
    ]))
    .with_auto_views(false)
}

/// Logs everything into an open recording stream.
fn record(rec: &rerun::RecordingStream, inputs: &PublishInputs<'_>) -> Result<()> {
    layout(inputs.maps).send(rec, rerun::blueprint::BlueprintActivation::default()).map_err(rerun_error)?;
    let mm = |x: f64| (x * 1e3) as f32;
    // Rerun's 2-D views draw +y downward; every position is logged with y negated (the
    // view's y is −north), so the mirror appears as it hangs: north up, east… as in the PNGs.
    let view = |x_m: f64, y_m: f64| [mm(x_m), -mm(y_m)];

    if let Some(run) = inputs.run {
        if let Some(eyelets) = RunMeta::read(run).ok().and_then(|m| m.frame_eyelets()) {
            let [sw, nw, ne, se] = eyelets;
            let ring = [sw, se, ne, nw, sw].map(|p| view(p[0], p[1]));
            rec.log_static("mirror/frame", &rerun::LineStrips2D::new([ring])).map_err(rerun_error)?;
            let corners = rerun::Points2D::new(eyelets.map(|p| view(p[0], p[1])))
                .with_labels(["sw", "nw", "ne", "se"])
                .with_radii([3.0]);
            rec.log_static("mirror/frame/eyelets", &corners).map_err(rerun_error)?;
        }
        let log = read_run_log(run)?;
        let path: Vec<[f32; 2]> = log.dwells.iter().map(|d| view(d.position.x, d.position.y)).collect();
        let colors: Vec<rerun::Color> = log
            .dwells
            .iter()
            .map(|d| {
                if d.role == "tie" {
                    rerun::Color::from_rgb(230, 80, 60)
                } else {
                    rerun::Color::from_rgb(80, 140, 230)
                }
            })
            .collect();
        rec.log_static("mirror/plan", &rerun::Points2D::new(path.clone()).with_colors(colors).with_radii([2.0]))
            .map_err(rerun_error)?;
        rec.log_static("mirror/plan/order", &rerun::LineStrips2D::new([path])).map_err(rerun_error)?;
        // A missing truth file is normal: only simulated runs have one.
        let truth = read_truth(run).unwrap_or_default();
        // Series go in as columns (one chunk per entity), not a log call per value: the
        // recording's time is then proportional to the data, not to the calls.
        let sequence: Vec<i64> = (0..log.dwells.len() as i64).collect();
        let starts: Vec<f64> = log.dwells.iter().map(|d| d.t_start).collect();
        let dwell_times = || {
            [
                rerun::TimeColumn::new_sequence("dwell", sequence.iter().copied()),
                rerun::TimeColumn::new_timestamp_secs_since_epoch("time", starts.iter().copied()),
            ]
        };
        let commanded: Vec<[f32; 2]> = log.dwells.iter().map(|d| view(d.position.x, d.position.y)).collect();
        rec.send_columns(
            "mapper/raft/commanded",
            dwell_times(),
            rerun::Points2D::new(commanded)
                .with_radii(std::iter::repeat_n(4.0, log.dwells.len()))
                .columns_of_unit_batches()
                .map_err(rerun_error)?,
        )
        .map_err(rerun_error)?;
        let seen: Vec<(usize, Point)> = log
            .dwells
            .iter()
            .enumerate()
            .filter_map(|(k, d)| truth.iter().find(|t| t.0 == d.point_id).map(|(_, p)| (k, *p)))
            .collect();
        if !seen.is_empty() {
            let times = [
                rerun::TimeColumn::new_sequence("dwell", seen.iter().map(|(k, _)| *k as i64)),
                rerun::TimeColumn::new_timestamp_secs_since_epoch("time", seen.iter().map(|(k, _)| starts[*k])),
            ];
            let points = rerun::Points2D::new(seen.iter().map(|(_, p)| view(p.x, p.y)))
                .with_radii(std::iter::repeat_n(2.5, seen.len()));
            rec.send_columns("mapper/raft/true", times, points.columns_of_unit_batches().map_err(rerun_error)?)
                .map_err(rerun_error)?;
        }
        for map in inputs.maps {
            let values: Vec<(usize, f64)> = log
                .dwells
                .iter()
                .enumerate()
                .filter(|(_, d)| d.role != "tie")
                .filter_map(|(k, d)| map_value_at(map, d.row, d.col).map(|v| (k, v)))
                .collect();
            if values.is_empty() {
                continue;
            }
            let times = [
                rerun::TimeColumn::new_sequence("dwell", values.iter().map(|(k, _)| *k as i64)),
                rerun::TimeColumn::new_timestamp_secs_since_epoch("time", values.iter().map(|(k, _)| starts[*k])),
            ];
            let scalars = rerun::Scalars::new(values.iter().map(|(_, v)| *v));
            rec.send_columns(
                format!("lockin/feed{:02}/pol{}", map.feed, map.pol),
                times,
                scalars.columns_of_unit_batches().map_err(rerun_error)?,
            )
            .map_err(rerun_error)?;
        }
        // Emitter state on the time line, for reading the timestreams against.
        let chop = rerun::Scalars::new(log.edges.iter().map(|&(_, _, on)| if on { 1.0 } else { 0.0 }));
        rec.send_columns(
            "timestreams/chop",
            [rerun::TimeColumn::new_timestamp_secs_since_epoch("time", log.edges.iter().map(|e| e.1))],
            chop.columns_of_unit_batches().map_err(rerun_error)?,
        )
        .map_err(rerun_error)?;
    }

    for (feed, channel, times, values) in inputs.timestreams {
        let entity = format!("timestreams/feed{feed:02}/{channel}");
        let time = rerun::TimeColumn::new_timestamp_secs_since_epoch("time", times.iter().copied());
        let scalars = rerun::Scalars::new(values.iter().map(|v| f64::from(*v)));
        rec.send_columns(entity.as_str(), [time], scalars.columns_of_unit_batches().map_err(rerun_error)?)
            .map_err(rerun_error)?;
    }

    for map in inputs.maps {
        log_map(rec, map, true)?;
    }
    for r in inputs.results {
        log_fit(rec, r, true)?;
    }
    if let Some(report) = inputs.report {
        rec.log_static("report", &rerun::TextDocument::from_markdown(report)).map_err(rerun_error)?;
    }
    Ok(())
}

/// Logs `archetype` at `entity`: for all time (`fixed`) or at the stream's current time
/// (a live reduction's maps and fits change as the dwells arrive).
pub(crate) fn log(
    rec: &rerun::RecordingStream,
    entity: &str,
    archetype: &impl rerun::AsComponents,
    fixed: bool,
) -> Result<()> {
    if fixed { rec.log_static(entity, archetype) } else { rec.log(entity, archetype) }.map_err(rerun_error)
}

/// One map as a colour image placed in mirror coordinates (`maps/feed{FF}/pol{P}`).
pub(crate) fn log_map(rec: &rerun::RecordingStream, map: &MapImage, fixed: bool) -> Result<()> {
    let mm = |x: f64| (x * 1e3) as f32;
    let base = format!("maps/feed{:02}/pol{}", map.feed, map.pol);
    // The values themselves (f32, adu), coloured by the viewer (viridis over the map's
    // range, adjustable there; hovering shows a pixel's value — the viewer labels depth
    // values in metres, these are adu). Rows go top to bottom, so the northernmost
    // row comes first; NaN pixels (no data) stay empty.
    let (lo, hi) = value_range(map);
    let north_first: Vec<usize> = if map.dy >= 0.0 { (0..map.rows).rev().collect() } else { (0..map.rows).collect() };
    let mut bytes = Vec::with_capacity(map.values.len() * 4);
    for &row in &north_first {
        for v in &map.values[row * map.cols..(row + 1) * map.cols] {
            bytes.extend((*v as f32).to_le_bytes());
        }
    }
    let image = rerun::DepthImage::from_data_type_and_bytes(
        bytes,
        [map.cols as u32, map.rows as u32],
        rerun::datatypes::ChannelDatatype::F32,
    )
    .with_colormap(rerun::components::Colormap::Viridis)
    .with_depth_range([lo, hi]);
    let (dx, dy) = (map.dx.abs(), map.dy.abs());
    let north_edge = map.y0.max(map.y0 + (map.rows as f64 - 1.0) * map.dy) + dy / 2.0;
    let transform = rerun::Transform3D::from_translation_scale(
        [mm(map.x0 - map.dx / 2.0), -mm(north_edge), 0.0],
        rerun::Scale3D::from([mm(dx), mm(dy), 1.0]),
    );
    log(rec, base.as_str(), &transform, fixed)?;
    log(rec, base.as_str(), &image, fixed)?;
    Ok(())
}

/// One fit's half-maximum ellipses (measured white, predicted red) and its values as text
/// (`fits/feed{FF}/pol{P}/…`).
pub(crate) fn log_fit(rec: &rerun::RecordingStream, r: &FeedResult, fixed: bool) -> Result<()> {
    let base = format!("fits/feed{:02}/pol{}", r.feed, r.pol);
    let strip = |beam: &crate::beam::GaussianBeam| -> Vec<[f32; 2]> {
        // The contour is in mm already; north up like every other entity.
        half_max_contour(beam).iter().map(|&(x, y)| [x as f32, -(y as f32)]).collect()
    };
    let b = &r.fit.beam;
    let converged = r.fit.status == crate::beam::fit::FitStatus::Converged;
    // A round beam has no axis angle; a fit that did not converge measured nothing.
    let angle = if b.theta.is_finite() { format!("{:.1}°", b.theta.to_degrees()) } else { "n/a (round)".into() };
    if converged {
        let label = format!("feed {} pol {}: {:.1} × {:.1} mm", r.feed, r.pol, b.fwhm_major * 1e3, b.fwhm_minor * 1e3);
        let measured = rerun::LineStrips2D::new([strip(b)])
            .with_colors([rerun::Color::from_rgb(255, 255, 255)])
            .with_labels([label]);
        log(rec, &format!("{base}/measured"), &measured, fixed)?;
    }
    if let Some(p) = &r.predicted {
        let predicted = rerun::LineStrips2D::new([strip(p)])
            .with_colors([rerun::Color::from_rgb(230, 40, 40)])
            .with_labels([format!("predicted {:.1} × {:.1} mm", p.fwhm_major * 1e3, p.fwhm_minor * 1e3)]);
        log(rec, &format!("{base}/predicted"), &predicted, fixed)?;
    }
    let text = if converged {
        format!(
            "**feed {} pol {}** — {}\n\nx0 = {:.2} ± {:.2} mm, y0 = {:.2} ± {:.2} mm\n\nFWHM = {:.1} ± {:.1} × {:.1} ± {:.1} mm, θ = {angle}\n\npeak = {:.1} ± {:.1} adu, χ²_red = {:.2}",
            r.feed,
            r.pol,
            r.fit.status,
            b.center.x * 1e3,
            r.fit.x0_err * 1e3,
            b.center.y * 1e3,
            r.fit.y0_err * 1e3,
            b.fwhm_major * 1e3,
            r.fit.fwhm_major_err * 1e3,
            b.fwhm_minor * 1e3,
            r.fit.fwhm_minor_err * 1e3,
            r.fit.peak,
            r.fit.peak_err,
            r.fit.chi2_red
        )
    } else {
        format!("**feed {} pol {}** — {}: no measurement", r.feed, r.pol, r.fit.status)
    };
    log(rec, &format!("{base}/values"), &rerun::TextDocument::from_markdown(text), fixed)?;
    Ok(())
}

fn map_value_at(map: &MapImage, row: i32, col: i32) -> Option<f64> {
    let (row, col) = (usize::try_from(row).ok()?, usize::try_from(col).ok()?);
    (row < map.rows && col < map.cols).then(|| map.values[row * map.cols + col]).filter(|v| v.is_finite())
}
