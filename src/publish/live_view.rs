//! The live reduction's Rerun stream: the mirror, the plan and the raft's path as the dwells
//! arrive, every map growing pixel by pixel, the fitted and predicted ellipses as they
//! converge, and a progress document — on the `dwell` and `time` timelines, with the final
//! recording's entity layout (`viz/entity_layout.md`) and blueprint.

use std::path::{Path, PathBuf};

use crate::beam::results::FeedResult;
use crate::error::{Error, Result};
use crate::geometry::Point;
use crate::publish::rerun_log::{layout, log_fit, log_map, rerun_error, RerunTarget};
use crate::reduce::products::MapImage;
use crate::rundir::RunMeta;

/// Where a live stream goes: a viewer, a server, or a file (written under a temporary name
/// and renamed once closed).
pub struct LiveView {
    rec: rerun::RecordingStream,
    staged: Option<(PathBuf, PathBuf)>,
    laid_out: bool,
}

fn mm(x: f64) -> f32 {
    (x * 1e3) as f32
}

/// Rerun's 2-D views draw +y downward: y is negated so the mirror is north up.
fn view(p: Point) -> [f32; 2] {
    [mm(p.x), -mm(p.y)]
}

impl LiveView {
    /// Opens the stream and logs the frame outline of `run` (once it has a `run.toml`).
    pub fn open(target: &RerunTarget, run: &Path) -> Result<LiveView> {
        let builder = rerun::RecordingStreamBuilder::new("hotspot-live");
        let (rec, staged) = match target {
            RerunTarget::Save(path) => {
                let path = crate::csvio::output_target(path)?;
                if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
                    std::fs::create_dir_all(parent).map_err(|e| Error::writing(parent, e))?;
                }
                let temporary = crate::csvio::partial_path(&path);
                (builder.save(&temporary).map_err(rerun_error)?, Some((path, temporary)))
            }
            RerunTarget::Connect(address) => (builder.connect_grpc_opts(address.clone()).map_err(rerun_error)?, None),
            RerunTarget::Spawn => {
                // The viewer holds a whole mirror's updates within this (older ones are
                // dropped first), however long the scan.
                let options = rerun::SpawnOptions { memory_limit: "2GB".into(), ..Default::default() };
                (builder.spawn_opts(&options).map_err(rerun_error)?, None)
            }
        };
        if let Some(eyelets) = RunMeta::read(run).ok().and_then(|m| m.frame_eyelets()) {
            let [sw, nw, ne, se] = eyelets;
            let ring = [sw, se, ne, nw, sw].map(|p| view(Point::new(p[0], p[1])));
            rec.log_static("mirror/frame", &rerun::LineStrips2D::new([ring])).map_err(rerun_error)?;
        }
        Ok(LiveView { rec, staged, laid_out: false })
    }

    /// Places the stream at dwell `n` (1-based, the run's order) and its start time.
    fn at(&self, n: usize, t: f64) {
        self.rec.set_time_sequence("dwell", n as i64);
        self.rec.set_timestamp_secs_since_epoch("time", t);
    }

    /// The raft at dwell `n`, and the progress document.
    pub fn dwell(&self, n: usize, t: f64, position: Point, progress: &str) -> Result<()> {
        self.at(n, t);
        let raft = rerun::Points2D::new([view(position)]).with_radii([4.0]);
        self.rec.log("mapper/raft/commanded", &raft).map_err(rerun_error)?;
        self.rec
            .log("mirror/plan/done", &rerun::Points2D::new([view(position)]).with_radii([2.0]))
            .map_err(rerun_error)?;
        self.rec.log("progress", &rerun::TextDocument::from_markdown(progress)).map_err(rerun_error)
    }

    /// Every map as it now is; the blueprint once the maps are known.
    pub fn maps(&mut self, n: usize, t: f64, maps: &[MapImage]) -> Result<()> {
        self.at(n, t);
        if !self.laid_out && !maps.is_empty() {
            layout(maps).send(&self.rec, rerun::blueprint::BlueprintActivation::default()).map_err(rerun_error)?;
            self.laid_out = true;
        }
        maps.iter().try_for_each(|m| log_map(&self.rec, m, false))
    }

    /// The fits of the maps as they now are.
    pub fn fits(&self, n: usize, t: f64, results: &[FeedResult]) -> Result<()> {
        self.at(n, t);
        results.iter().try_for_each(|r| log_fit(&self.rec, r, false))
    }

    /// Flushes the stream (and renames a file into place).
    pub fn close(self) -> Result<String> {
        let flushed = self.rec.flush_blocking().map_err(rerun_error);
        drop(self.rec);
        match self.staged {
            Some((path, temporary)) => {
                flushed.and_then(|()| std::fs::rename(&temporary, &path).map_err(|e| Error::writing(&path, e)))?;
                Ok(format!("live recording {}", path.display()))
            }
            None => flushed.map(|()| "live view streamed".to_string()),
        }
    }
}
