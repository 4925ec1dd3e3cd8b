//! The run directory (docs/formats.md): `run.toml`, `dwells.csv`, `chop_edges.csv`,
//! `events.log` and, for simulated runs, `sim_truth.csv`.
//!
//! Durability: every row is written with one `write` and fsync'd before the run moves
//! on. Per dwell the edges and the truth go first and the dwell row last: the dwell row
//! is the commit record. Resuming truncates any partial last line and drops edges and
//! truth rows of dwells that never committed, so a run killed at any moment resumes
//! without losing or duplicating a dwell.

use std::collections::BTreeSet;
use std::fs;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::csvio::fmt_f64;
use crate::error::{Error, Result};
use crate::geometry::Point;

mod hashes;
mod log;
mod writer;

pub use hashes::{sha256_file, BackgroundHashes};
pub use log::{read_run_log, read_truth, RunLog};
pub use writer::RunDir;

pub const DWELL_COLUMNS: [&str; 16] = [
    "point_id",
    "role",
    "row",
    "col",
    "x_m",
    "y_m",
    "sources",
    "t_start",
    "t_end",
    "chop_hz",
    "n_flashes",
    "duty",
    "enc_sw",
    "enc_nw",
    "enc_ne",
    "enc_se",
];
pub const EDGE_COLUMNS: [&str; 3] = ["point_id", "t", "state"];
pub const TRUTH_COLUMNS: [&str; 3] = ["point_id", "x_true_m", "y_true_m"];

/// The opening words of the `events.log` messages that end a run: the executive writes them,
/// a live reduction reads them to know the run is over.
pub mod run_end {
    pub const COMPLETE: &str = "run complete:";
    pub const STOPPED_ON_REQUEST: &str = "stopped on request";
    pub const STOPPED: &str = "run stopped after";
    pub const FAULT: &str = "FAULT:";
    pub const NOTHING_LEFT: &str = "nothing left to do";
    pub const ALL: [&str; 5] = [COMPLETE, STOPPED_ON_REQUEST, STOPPED, FAULT, NOTHING_LEFT];
}

/// Where each file of a run directory lives.
#[derive(Debug, Clone, PartialEq)]
pub struct RunFiles {
    pub dir: PathBuf,
}

impl RunFiles {
    pub fn new(dir: &Path) -> RunFiles {
        RunFiles { dir: dir.to_path_buf() }
    }
    pub fn meta(&self) -> PathBuf {
        self.dir.join("run.toml")
    }
    pub fn dwells(&self) -> PathBuf {
        self.dir.join("dwells.csv")
    }
    pub fn edges(&self) -> PathBuf {
        self.dir.join("chop_edges.csv")
    }
    pub fn events(&self) -> PathBuf {
        self.dir.join("events.log")
    }
    /// Where a simulated raft really was.
    pub fn truth(&self) -> PathBuf {
        self.dir.join("sim_truth.csv")
    }
}

/// Metadata written to `run.toml` when a run starts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunMeta {
    pub software_version: String,
    pub start_time_unix: f64,
    pub start_time_utc: String,
    pub plan_path: String,
    pub plan_sha256: String,
    pub plan_points: usize,
    pub geometry: String,
    /// `sw_0,sw_1,nw_0,nw_1,se_0,se_1,ne_0,ne_1,w,h` as in the geometry CSV.
    pub geometry_eyelets: Vec<f64>,
    pub hardware: HardwareMeta,
    pub chop: ChopMeta,
    pub spool_correction: bool,
    pub rig: crate::rig::Rig,
}

impl RunMeta {
    /// Reads `run.toml` of the run directory `dir`.
    pub fn read(dir: &Path) -> Result<RunMeta> {
        let path = RunFiles::new(dir).meta();
        let text = fs::read_to_string(&path).map_err(|e| Error::reading(&path, e))?;
        crate::csvio::parse_toml(&path, &text)
    }

    /// `geometry_eyelets` of a geometry: the geometry CSV's order.
    pub fn eyelets_of(g: &crate::geometry::Geometry) -> Vec<f64> {
        let [sw, nw, ne, se] = g.frame;
        vec![sw.x, sw.y, nw.x, nw.y, se.x, se.y, ne.x, ne.y, g.raft_width, g.raft_height]
    }

    /// What differs from `other` among the settings a resumed run must share
    /// ([`RESUME_MUST_MATCH`]), as `key: run.toml value vs this session's`, down to the
    /// innermost key that differs (`rig.timing.chop_hz: 5.0 vs 2.0`).
    pub fn differences(&self, other: &RunMeta) -> Result<Vec<String>> {
        let value = |meta: &RunMeta| {
            toml::Value::try_from(meta).map_err(|e| Error::Runtime(format!("serialising run.toml: {e}")))
        };
        let (logged, now) = (value(self)?, value(other)?);
        let mut found = Vec::new();
        for key in RESUME_MUST_MATCH {
            let pick = |v: &toml::Value| key.split('.').try_fold(v.clone(), |v, k| v.get(k).cloned());
            collect_differences(key, pick(&logged).as_ref(), pick(&now).as_ref(), &mut found);
        }
        Ok(found)
    }

    /// The frame eyelets (sw, nw, ne, se) as (x, y), from `geometry_eyelets`.
    pub fn frame_eyelets(&self) -> Option<[[f64; 2]; 4]> {
        let v = &self.geometry_eyelets;
        // sw_0,sw_1,nw_0,nw_1,se_0,se_1,ne_0,ne_1
        (v.len() >= 8).then(|| [[v[0], v[1]], [v[2], v[3]], [v[6], v[7]], [v[4], v[5]]])
    }
}

fn collect_differences(key: &str, a: Option<&toml::Value>, b: Option<&toml::Value>, found: &mut Vec<String>) {
    match (a, b) {
        (Some(toml::Value::Table(a)), Some(toml::Value::Table(b))) => {
            let keys: BTreeSet<&String> = a.keys().chain(b.keys()).collect();
            for k in keys {
                collect_differences(&format!("{key}.{k}"), a.get(k), b.get(k), found);
            }
        }
        (a, b) if a != b => {
            let show = |v: Option<&toml::Value>| v.map_or("(none)".to_string(), |v| v.to_string());
            found.push(format!("{key}: {} vs {}", show(a), show(b)));
        }
        _ => {}
    }
}

/// How the run reached its hardware.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "mode", rename_all = "snake_case")]
pub enum HardwareMeta {
    Simulator {
        seed: u64,
        faults: String,
        speedup: Option<f64>,
    },
    Serial {
        stepper_port: String,
        emitter_port: String,
        speedup: Option<f64>,
    },
    /// Imported from another executive's logs; what was reconstructed rather than logged.
    Imported {
        logs: Vec<String>,
        reconstructed: String,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ChopMeta {
    pub hz: f64,
    pub n_flashes: u32,
    pub duty: f64,
}

/// One completed dwell.
#[derive(Debug, Clone, PartialEq)]
pub struct DwellRecord {
    pub point_id: u32,
    pub role: String,
    pub row: i32,
    pub col: i32,
    pub position: Point,
    pub sources: u8,
    pub t_start: f64,
    pub t_end: f64,
    pub chop: ChopMeta,
    pub encoders: [i64; 4],
}

impl DwellRecord {
    /// The record of a completed dwell at a plan point.
    pub fn at_point(
        point: &crate::plan::PlanPoint,
        sources: u8,
        (t_start, t_end): (f64, f64),
        chop: ChopMeta,
        encoders: [i64; 4],
    ) -> DwellRecord {
        DwellRecord {
            point_id: point.id,
            role: point.role.to_string(),
            row: point.row,
            col: point.col,
            position: point.position,
            sources,
            t_start,
            t_end,
            chop,
            encoders,
        }
    }

    fn csv_line(&self) -> String {
        let fields = [
            self.point_id.to_string(),
            self.role.clone(),
            self.row.to_string(),
            self.col.to_string(),
            fmt_f64(self.position.x),
            fmt_f64(self.position.y),
            self.sources.to_string(),
            fmt_f64(self.t_start),
            fmt_f64(self.t_end),
            fmt_f64(self.chop.hz),
            self.chop.n_flashes.to_string(),
            fmt_f64(self.chop.duty),
        ];
        let encoders = self.encoders.iter().map(ToString::to_string);
        let mut line = fields.into_iter().chain(encoders).collect::<Vec<_>>().join(",");
        line.push('\n');
        line
    }
}

/// What `run.toml` records that a resumed run must share with the run it continues: the
/// plan, the frame, the rig and chop settings, spool correction, and the kind of hardware.
/// (Simulator seeds, fault injection and pacing may change between sessions.)
const RESUME_MUST_MATCH: [&str; 6] =
    ["plan_sha256", "geometry_eyelets", "chop", "spool_correction", "rig", "hardware.mode"];

/// Formats a UNIX time as RFC 3339 UTC with milliseconds.
pub fn utc_string(t: f64) -> String {
    // RFC 3339 covers the years 0001-9999; the epoch's side of it is what a UNIX time in
    // seconds can name. Anything else (NaN, ±∞, 1e300, before 1970) is shown as the number
    // it is: formatting a time must never fail or panic.
    const LAST: f64 = 253_402_300_799.0; // 9999-12-31T23:59:59Z
    if !(0.0..=LAST).contains(&t) {
        return format!("{t} s (UNIX; not a date from 1970 to 9999)");
    }
    let time = std::time::UNIX_EPOCH + std::time::Duration::from_secs_f64(t);
    humantime::format_rfc3339_millis(time).to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_strings_are_total() {
        assert_eq!(utc_string(1_780_000_000.0), "2026-05-28T20:26:40.000Z");
        // Beyond RFC 3339's years, or no time at all: the number, never a panic.
        for t in [f64::NAN, f64::INFINITY, -f64::INFINITY, 1e300, 1e12, -1.0] {
            assert!(utc_string(t).contains("not a date"), "{t}: {}", utc_string(t));
        }
        assert_eq!(utc_string(253_402_300_799.0), "9999-12-31T23:59:59.000Z");
    }
}
