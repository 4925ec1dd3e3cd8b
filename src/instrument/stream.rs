//! A set of timestream files (MCE flat files, Parquet, or TIME netCDF archives) on one time axis, opened for
//! streaming: the sample times and channel names are known up front, and any block of
//! frames of any channels is decoded on demand, so a reduction holds one block at a time
//! however long the run was.

use std::ops::Range;
use std::path::{Path, PathBuf};

use ndarray::Array2;
use rayon::prelude::*;

use crate::error::{Error, Location, Result};
use crate::instrument::netcdf::{is_archive, Archive};
use crate::instrument::parquet::ParquetFile;
use crate::instrument::runfile::Runfile;
use crate::instrument::{check_sample_times, open_mce, FrameTiming, OpenedMce, Timestreams};
use crate::rundir::BackgroundHashes;

enum Backing {
    Mce(Box<OpenedMce>),
    Parquet(Box<ParquetFile>),
    /// A whole archive file set is one member.
    Archive(Box<Archive>),
}

/// One file (or archive file set) of the set and where its channels sit in the set's
/// channel list.
struct Member {
    backing: Backing,
    first_column: usize,
    channels: Vec<String>,
    /// Its files, each with its SHA-256 where opening it computed one (an MCE file's is
    /// taken while its frames are scanned); the others are hashed in the background.
    files: Vec<(PathBuf, Option<String>)>,
}

impl Member {
    /// Frames `rows` of this file's channels `columns` (its own indices), channel-major,
    /// into `out`.
    fn read_into(&self, rows: Range<usize>, columns: &[usize], out: &mut [f32]) -> Result<()> {
        match &self.backing {
            Backing::Mce(opened) => opened.decode_into(rows, columns, out),
            Backing::Parquet(file) => {
                let names: Vec<&str> = columns.iter().map(|&c| self.channels[c].as_str()).collect();
                file.read_into(rows, &names, out)?;
            }
            Backing::Archive(archive) => archive.read_into(rows, columns, out)?,
        }
        Ok(())
    }
}

/// Sizes a reusable buffer to `len` elements that are all about to be overwritten. One
/// too small is replaced by a fresh zeroed allocation, which comes as untouched pages:
/// growing it in place would zero every element here, on one core, before the (parallel)
/// writes fault them in again.
pub fn size_for_overwrite<T: Clone + Default>(buffer: &mut Vec<T>, len: usize) {
    if buffer.capacity() < len {
        *buffer = vec![T::default(); len];
    } else {
        buffer.resize(len, T::default());
    }
}

/// A file just opened: how to read it, its times, channel names and SHA-256 if opening took it.
type Opened = (Backing, Vec<f64>, Vec<String>, Option<String>);

/// Timestream files sharing one time axis.
pub struct StreamSet {
    pub times: Vec<f64>,
    pub channels: Vec<String>,
    members: Vec<Member>,
    /// The SHA-256 of the files opening did not hash, computed while the set is read; None
    /// for a set opened for its samples only.
    background: Option<BackgroundHashes>,
}

/// MCE index of a flat file: the digits after "mce" in its name, else its position.
fn mce_index(path: &Path, position: usize) -> usize {
    let name = path.file_stem().map(|s| s.to_string_lossy().to_lowercase()).unwrap_or_default();
    name.rfind("mce")
        .and_then(|i| name[i + 3..].chars().take_while(char::is_ascii_digit).collect::<String>().parse().ok())
        .unwrap_or(position)
}

impl StreamSet {
    /// Opens every file (a flat file's runfile is `runfile` or `FILE.run`; `.nc` files and
    /// folders of them form one archive file set), checks each time axis increases and that
    /// all members share it.
    pub fn open(paths: &[PathBuf], runfile: Option<&Path>) -> Result<StreamSet> {
        StreamSet::open_with_start(paths, runfile, None)
    }

    /// [`StreamSet::open`], with `archive_t0` the UNIX time of the first frame of archive
    /// files whose `time` and `hk_time` hold no times.
    pub fn open_with_start(paths: &[PathBuf], runfile: Option<&Path>, archive_t0: Option<f64>) -> Result<StreamSet> {
        StreamSet::open_files(paths, runfile, archive_t0, true)
    }

    /// [`StreamSet::open_with_start`] for reading samples only, as a recording does: Parquet
    /// files and archives are not hashed (their `hashes` are empty), which would read every
    /// byte of them.
    pub fn open_for_samples(paths: &[PathBuf], archive_t0: Option<f64>) -> Result<StreamSet> {
        StreamSet::open_files(paths, None, archive_t0, false)
    }

    /// What the files hold now, while they may still be growing (a live reduction): the
    /// complete frames only, nothing hashed (the final reduction hashes what it reads).
    pub fn open_snapshot(paths: &[PathBuf], runfile: Option<&Path>, archive_t0: Option<f64>) -> Result<StreamSet> {
        StreamSet::open_files(paths, runfile, archive_t0, false)
    }

    fn open_files(paths: &[PathBuf], runfile: Option<&Path>, archive_t0: Option<f64>, hash: bool) -> Result<StreamSet> {
        let (archives, paths): (Vec<PathBuf>, Vec<PathBuf>) = paths.iter().cloned().partition(|p| is_archive(p));
        let mut set: Option<StreamSet> = None;
        if !archives.is_empty() {
            set = Some(StreamSet::from_archive(Archive::open(&archives, archive_t0)?));
        }
        // Files are opened (scanned) in parallel; they are joined in order.
        let opened: Vec<Result<Opened>> = paths
            .par_iter()
            .enumerate()
            .map(|(k, path)| {
                crate::instrument::refuse_non_timestream(path)?;
                if path.extension().is_some_and(|e| e == "parquet") {
                    let file = ParquetFile::open(path)?;
                    let (times, channels) = (file.times()?, file.channels());
                    Ok((Backing::Parquet(Box::new(file)), times, channels, None))
                } else {
                    let runfile = Runfile::for_flat_file(path, runfile)?;
                    let opened = open_mce(path, &runfile, &FrameTiming::Ctime, mce_index(path, k))?;
                    let (times, channels, sha256) =
                        (opened.times.clone(), opened.channels.clone(), Some(opened.sha256.clone()));
                    Ok((Backing::Mce(Box::new(opened)), times, channels, sha256))
                }
            })
            .collect();
        for (path, opened) in paths.iter().zip(opened) {
            let (backing, times, channels, sha256) = opened?;
            check_sample_times(&times, path)?;
            let files = vec![(path.clone(), sha256)];
            match &mut set {
                None => {
                    let member = Member { backing, first_column: 0, channels: channels.clone(), files };
                    set = Some(StreamSet { times, channels, members: vec![member], background: None });
                }
                Some(set) => {
                    if set.times != times {
                        return Err(Error::input(
                            Location::file(path).at_column("t"),
                            "timestream files must share one time axis (same frames) to be reduced together",
                        ));
                    }
                    let first_column = set.channels.len();
                    set.channels.extend(channels.iter().cloned());
                    set.members.push(Member { backing, first_column, channels, files });
                }
            }
        }
        let mut set = set.ok_or_else(|| Error::Rejected("no timestream files given".into()))?;
        if hash {
            set.hash_in_background();
        }
        Ok(set)
    }

    /// Starts hashing the files whose SHA-256 opening did not compute.
    fn hash_in_background(&mut self) {
        let pending: Vec<PathBuf> =
            self.members.iter().flat_map(|m| m.files.iter()).filter(|f| f.1.is_none()).map(|f| f.0.clone()).collect();
        if !pending.is_empty() {
            self.background = Some(BackgroundHashes::start(pending));
        }
    }

    /// An opened archive file set as a stream set of its own.
    pub fn from_archive(archive: Archive) -> StreamSet {
        let files = archive.files().into_iter().map(|p| (p, None)).collect();
        let (times, channels) = (archive.times.clone(), archive.channels.clone());
        let member =
            Member { backing: Backing::Archive(Box::new(archive)), first_column: 0, channels: channels.clone(), files };
        StreamSet { times, channels, members: vec![member], background: None }
    }

    /// Breaks in the frames that the files themselves record (archive records of all zeros,
    /// sync jumps): the missing frames are absent from `times`, so no window sees them.
    pub fn gaps(&self) -> Vec<String> {
        let mut lines = Vec::new();
        for member in &self.members {
            if let Backing::Archive(archive) = &member.backing {
                for gap in &archive.gaps {
                    let name = gap.file.file_name().map_or_else(String::new, |n| n.to_string_lossy().into_owned());
                    lines.push(format!("{name} record {}: {} ({} frames)", gap.record, gap.reason, gap.frames));
                }
            }
        }
        lines
    }

    /// Each file with its SHA-256 (hex), in the order given; waits for the background
    /// hashing to finish. A set opened for samples only gives empty hashes.
    pub fn hashes(&self) -> Result<Vec<(PathBuf, String)>> {
        let mut computed = match &self.background {
            Some(background) => background.wait()?.into_iter(),
            None => Vec::new().into_iter(),
        };
        let files = self.members.iter().flat_map(|m| m.files.iter());
        Ok(files
            .map(|(path, known)| {
                let sha256 = known.clone().or_else(|| computed.next().map(|(_, h)| h)).unwrap_or_default();
                (path.clone(), sha256)
            })
            .collect())
    }

    pub fn frames(&self) -> usize {
        self.times.len()
    }

    /// Frames `rows` of the set's channels `columns`, as `[columns, rows]` (channel-major).
    pub fn read(&self, rows: Range<usize>, columns: &[usize]) -> Result<Array2<f32>> {
        let mut buffer = Vec::new();
        self.read_into(rows.clone(), columns, &mut buffer)?;
        Ok(Array2::from_shape_vec((columns.len(), rows.len()), buffer).expect("shape matches the buffer"))
    }

    /// [`StreamSet::read`] into a reusable buffer (resized to `columns × rows`). A file whose
    /// channels occupy consecutive requested columns is decoded straight into its rows.
    pub fn read_into(&self, rows: Range<usize>, columns: &[usize], buffer: &mut Vec<f32>) -> Result<()> {
        let n = rows.len();
        size_for_overwrite(buffer, columns.len() * n);
        for member in &self.members {
            let span = member.first_column..member.first_column + member.channels.len();
            let (wanted, local): (Vec<usize>, Vec<usize>) = columns
                .iter()
                .enumerate()
                .filter(|(_, c)| span.contains(*c))
                .map(|(k, &c)| (k, c - member.first_column))
                .unzip();
            let Some(&first) = wanted.first() else { continue };
            if wanted.iter().enumerate().all(|(i, &k)| k == first + i) {
                member.read_into(rows.clone(), &local, &mut buffer[first * n..(first + wanted.len()) * n])?;
                continue;
            }
            let mut block = vec![0f32; wanted.len() * n];
            member.read_into(rows.clone(), &local, &mut block)?;
            for (from, &to) in wanted.iter().enumerate() {
                buffer[to * n..(to + 1) * n].copy_from_slice(&block[from * n..(from + 1) * n]);
            }
        }
        Ok(())
    }

    /// Every frame of every channel.
    /// Refused beyond 2 G samples: a whole-set read that large belongs to the streamed
    /// reduction, not to one allocation.
    pub fn read_all(&self) -> Result<Timestreams> {
        const MAX_SAMPLES: usize = 2_000_000_000;
        let (frames, channels) = (self.frames(), self.channels.len());
        if frames.checked_mul(channels).is_none_or(|n| n > MAX_SAMPLES) {
            return Err(Error::Rejected(format!("{frames} frames × {channels} channels is too large to read whole")));
        }
        let columns: Vec<usize> = (0..channels).collect();
        let data = self.read(0..frames, &columns)?.reversed_axes().as_standard_layout().into_owned();
        Ok(Timestreams { times: self.times.clone(), channels: self.channels.clone(), data })
    }
}
