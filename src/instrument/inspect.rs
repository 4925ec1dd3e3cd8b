//! What a timestream file holds and how healthy it looks (`hotspot inspect`): for an MCE
//! flat file its frames, layout, data modes, sample rate and bad frames; for any file its
//! span, channels and channel health.

use std::path::Path;

use crate::error::Result;
use crate::instrument::mce::{is_raw_mode, FlatFile};
use crate::instrument::netcdf::{is_archive, Archive, SYNC_RATE_HZ};
use crate::instrument::parquet::read_parquet;
use crate::instrument::runfile::Runfile;
use crate::instrument::stream::StreamSet;
use crate::instrument::{read_mce, summarise, ChannelSummary, FrameTiming, Timestreams};
use crate::rundir::utc_string;

/// Whether a timestream file is Parquet (else an MCE flat file).
pub fn is_parquet(path: &Path) -> bool {
    path.extension().is_some_and(|e| e == "parquet")
}

/// The archive's files, time sources, rate, gaps and MCEs.
fn describe_archive(path: &Path, archive: &Archive) -> String {
    let mut text = format!(
        "{}: TIME netCDF archive, {} file(s), MCEs {:?}, {} frames\n",
        path.display(),
        archive.files().len(),
        archive.mces,
        archive.times.len()
    );
    for line in archive.describe_files() {
        text.push_str(&format!("  {line}\n"));
    }
    let span = archive.times.last().unwrap_or(&0.0) - archive.times.first().unwrap_or(&0.0);
    let expected = (span * SYNC_RATE_HZ).round() + 1.0;
    text.push_str(&format!(
        "  sample rate {SYNC_RATE_HZ} Hz (one frame per sync number); {} of {} frames present\n",
        archive.times.len(),
        expected
    ));
    if archive.gaps.is_empty() {
        text.push_str("  gaps: none\n");
    }
    for gap in &archive.gaps {
        text.push_str(&format!(
            "  gap: {} record {}: {} ({} frames missing)\n",
            gap.file.display(),
            gap.record,
            gap.reason,
            gap.frames
        ));
    }
    text
}

/// Describes a timestream file (a runfile other than `FILE.run`, a frame timing and the
/// MCE index apply to flat files).
pub fn describe(file_path: &Path, runfile: Option<&Path>, timing: Option<&FrameTiming>, mce: usize) -> Result<String> {
    crate::instrument::refuse_non_timestream(file_path)?;
    let mut text = String::new();
    let (streams, limits): (Timestreams, Option<Vec<(f64, f64)>>) = if is_parquet(file_path) {
        text.push_str(&format!("{}: Parquet timestreams\n", file_path.display()));
        (read_parquet(file_path)?, None)
    } else if is_archive(file_path) {
        let t0 = match timing {
            Some(FrameTiming::Start(t)) => Some(*t),
            _ => None,
        };
        let archive = Archive::open(&[file_path.to_path_buf()], t0)?;
        text.push_str(&describe_archive(file_path, &archive));
        (StreamSet::from_archive(archive).read_all()?, None)
    } else {
        let runfile = Runfile::for_flat_file(file_path, runfile)?;
        let file = FlatFile::open(file_path, &runfile)?;
        let (good, bad) = file.scan();
        let rate = runfile.sample_rate()?;
        let layout = &file.layout;
        text.push_str(&format!(
            "{}: MCE flat file, {} frames ({} good), {} bytes per frame\n  cards {:?}, {} rows x {} columns per card, data modes {:?}\n  sample rate {:.4} Hz (50 MHz / (num_rows {} x row_len {} x data_rate {}))\n",
            file_path.display(),
            file.frame_count(),
            good.len(),
            file.frame_bytes(),
            layout.cards,
            layout.rows,
            layout.cols,
            layout.data_modes,
            rate,
            runfile.require_rb("cc", "num_rows")?,
            runfile.require_rb("cc", "row_len")?,
            runfile.require_rb("cc", "data_rate")?,
        ));
        if bad.is_clean() {
            text.push_str("  bad frames: none\n");
        } else {
            text.push_str(&format!(
                "  bad frames: {} checksum failures at {:?}; {} counter gaps ({} frames dropped) at {:?}; truncated tail {} bytes\n",
                bad.checksum.len(),
                bad.checksum,
                bad.counter_gaps.len(),
                bad.dropped(),
                bad.counter_gaps.iter().map(|g| g.0).collect::<Vec<_>>(),
                bad.truncated_tail_bytes
            ));
        }
        if let Some(expected) = runfile.frameacq::<usize>("DATA_FRAMECOUNT").filter(|&n| n > file.frame_count()) {
            text.push_str(&format!(
                "  cut short: the runfile's DATA_FRAMECOUNT is {expected} but the file holds {} whole frames\n",
                file.frame_count()
            ));
        }
        if layout.data_modes.iter().any(|&m| is_raw_mode(m)) {
            return Ok(text + "  raw 50 MHz data: no detector timestreams to summarise");
        }
        let limits = (0..layout.channel_count()).map(|j| file.full_scale(j)).collect();
        let timing = timing.cloned().unwrap_or(FrameTiming::Ctime);
        let timing = if matches!(timing, FrameTiming::Ctime) && runfile.frameacq::<f64>("CTIME").is_none() {
            FrameTiming::Start(0.0)
        } else {
            timing
        };
        (read_mce(file_path, &runfile, &timing, mce)?.timestreams, Some(limits))
    };
    let span = streams.times.last().zip(streams.times.first()).map_or(0.0, |(b, a)| b - a);
    text.push_str(&format!(
        "  {} channels, {} samples, {:.3} s from {} to {}\n",
        streams.channels.len(),
        streams.samples(),
        span,
        streams.times.first().map_or_else(String::new, |t| utc_string(*t)),
        streams.times.last().map_or_else(String::new, |t| utc_string(*t)),
    ));
    let summary = summarise(&streams, |j| limits.as_ref().map(|l| l[j]));
    let flat = summary.iter().filter(|c| c.flat).count();
    let railed = summary.iter().filter(|c| c.railed_fraction > 0.01).count();
    let nan = summary.iter().filter(|c| c.nan > 0).count();
    let mut rms: Vec<f64> = summary.iter().filter(|c| !c.flat).map(|c| c.rms).collect();
    rms.sort_by(f64::total_cmp);
    let median = rms.get(rms.len() / 2).copied().unwrap_or(0.0);
    text.push_str(&format!(
        "  channel health: {flat} flat, {railed} railed (>1 % of samples at full scale), {nan} with NaN; median RMS {median:.4}"
    ));
    let mut noisiest: Vec<&ChannelSummary> = summary.iter().collect();
    noisiest.sort_by(|a, b| b.rms.total_cmp(&a.rms));
    for c in noisiest.iter().take(3) {
        text.push_str(&format!("\n    noisiest: {} RMS {:.4}", c.channel, c.rms));
    }
    Ok(text)
}
