//! Timestream commands: inspect a detector file, convert an MCE flat file to Parquet,
//! and build the TIME channel map.

use std::path::{Path, PathBuf};

use crate::error::Result;
use crate::instrument::channels::ChannelMap;
use crate::instrument::inspect::describe;
use crate::instrument::netcdf::{is_archive, Archive};
use crate::instrument::parquet::write_parquet;
use crate::instrument::runfile::Runfile;
use crate::instrument::stream::StreamSet;
use crate::instrument::{read_mce, FrameTiming};

/// How `inspect` and `convert` should read a timestream file.
#[derive(Debug, Clone, PartialEq)]
pub struct TimestreamSource {
    pub file: PathBuf,
    pub runfile: Option<PathBuf>,
    pub timing: Option<FrameTiming>,
    pub mce: usize,
}

impl TimestreamSource {
    fn runfile(&self) -> Result<Runfile> {
        Runfile::for_flat_file(&self.file, self.runfile.as_deref())
    }
}

/// `hotspot inspect`: what a timestream file holds and how healthy it looks.
pub fn inspect(source: &TimestreamSource) -> Result<String> {
    describe(&source.file, source.runfile.as_deref(), source.timing.as_ref(), source.mce)
}

/// `hotspot convert`: an MCE flat file to the wide Parquet contract, optionally keeping
/// only (and checking) the channels of a channel map.
pub fn convert(source: &TimestreamSource, channels: Option<&Path>, out: &Path) -> Result<String> {
    // An archive holds both MCEs; a flat file one.
    let (mut streams, left_out, channel_map) = if is_archive(&source.file) {
        let t0 = match source.timing {
            Some(FrameTiming::Start(t)) => Some(t),
            _ => None,
        };
        let archive = Archive::open(std::slice::from_ref(&source.file), t0)?;
        let gaps = archive.gaps.len();
        let map = channels.map(ChannelMap::read).transpose()?;
        (StreamSet::from_archive(archive).read_all()?, format!("{gaps} gaps, their frames absent"), map)
    } else {
        let runfile = source.runfile()?;
        let timing = source.timing.clone().unwrap_or(FrameTiming::Ctime);
        let decoded = read_mce(&source.file, &runfile, &timing, source.mce)?;
        let bad = decoded.bad.checksum.len() + usize::from(decoded.bad.truncated_tail_bytes > 0);
        let map = channels.map(|p| ChannelMap::read(p).map(|m| m.of_mce(source.mce))).transpose()?;
        (decoded.timestreams, format!("{bad} bad frames left out"), map)
    };
    // What `reduce` would refuse is not written: a file of fewer than two good frames, or
    // times that do not increase, or that are not UNIX times.
    if streams.samples() < 2 {
        return Err(crate::error::Error::input(
            crate::error::Location::file(&source.file),
            format!("{} good frames: nothing to convert ({left_out})", streams.samples()),
        ));
    }
    crate::instrument::check_sample_times(&streams.times, &source.file)?;
    if let (Some(map_path), Some(subset)) = (channels, channel_map) {
        subset.check_against(&streams.channels, map_path, &source.file)?;
        streams = streams.keep(&subset.names());
    }
    write_parquet(out, &streams)?;
    Ok(format!(
        "wrote {}: {} samples x {} channels ({left_out})",
        out.display(),
        streams.samples(),
        streams.channels.len(),
    ))
}

/// `hotspot channels`: the full TIME channel map from the one-MCE layout.
pub fn channel_map(layout: &Path, out: &Path) -> Result<String> {
    let map = ChannelMap::time_from_layout(layout)?;
    map.write(out)?;
    Ok(format!("wrote {}: {} channels (2 MCEs = 2 polarisations)", out.display(), map.channels.len()))
}
