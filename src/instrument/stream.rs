//! A set of timestream files (MCE flat files or Parquet) on one time axis, opened for
//! streaming: the sample times and channel names are known up front, and any block of
//! frames of any channels is decoded on demand, so a reduction holds one block at a time
//! however long the run was.

use std::ops::Range;
use std::path::{Path, PathBuf};

use ndarray::{concatenate, Array2, Axis};

use crate::error::{Error, Location, Result};
use crate::instrument::parquet::{parquet_shape, read_parquet_chunk};
use crate::instrument::runfile::Runfile;
use crate::instrument::{check_increasing, open_mce, FrameTiming, OpenedMce, Timestreams};

enum Backing {
    Mce(Box<OpenedMce>),
    Parquet { path: PathBuf },
}

/// One file of the set and where its channels sit in the set's channel list.
struct Member {
    backing: Backing,
    first_column: usize,
    channels: Vec<String>,
}

/// Timestream files sharing one time axis.
pub struct StreamSet {
    pub times: Vec<f64>,
    pub channels: Vec<String>,
    members: Vec<Member>,
}

/// MCE index of a flat file: the digits after "mce" in its name, else its position.
fn mce_index(path: &Path, position: usize) -> usize {
    let name = path.file_stem().map(|s| s.to_string_lossy().to_lowercase()).unwrap_or_default();
    name.rfind("mce")
        .and_then(|i| name[i + 3..].chars().take_while(char::is_ascii_digit).collect::<String>().parse().ok())
        .unwrap_or(position)
}

impl StreamSet {
    /// Opens every file (a flat file's runfile is `--runfile` or `FILE.run`), checks each
    /// time axis increases and that all files share it.
    pub fn open(paths: &[PathBuf], runfile: Option<&Path>) -> Result<StreamSet> {
        let mut set: Option<StreamSet> = None;
        for (k, path) in paths.iter().enumerate() {
            let (backing, times, channels) = if path.extension().is_some_and(|e| e == "parquet") {
                let (rows, names) = parquet_shape(path)?;
                if !names.iter().any(|n| n == "t") {
                    return Err(Error::input(Location::file(path).at_column("t"), "no time column 't'"));
                }
                let times = read_parquet_chunk(path, &[], 0, rows)?.times;
                let channels: Vec<String> = names.into_iter().filter(|n| n != "t").collect();
                (Backing::Parquet { path: path.clone() }, times, channels)
            } else {
                let runfile_path =
                    runfile.map_or_else(|| PathBuf::from(format!("{}.run", path.display())), Path::to_path_buf);
                let runfile = Runfile::read(&runfile_path)?;
                let opened = open_mce(path, &runfile, &FrameTiming::Ctime, mce_index(path, k))?;
                let (times, channels) = (opened.times.clone(), opened.channels.clone());
                (Backing::Mce(Box::new(opened)), times, channels)
            };
            check_increasing(&times, path)?;
            match &mut set {
                None => {
                    let member = Member { backing, first_column: 0, channels: channels.clone() };
                    set = Some(StreamSet { times, channels, members: vec![member] });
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
                    set.members.push(Member { backing, first_column, channels });
                }
            }
        }
        set.ok_or_else(|| Error::Rejected("no timestream files given".into()))
    }

    pub fn frames(&self) -> usize {
        self.times.len()
    }

    /// Frames `rows` of the set's channels `columns`, as `[rows, columns]`.
    pub fn read(&self, rows: Range<usize>, columns: &[usize]) -> Result<Array2<f32>> {
        let mut parts: Vec<(Vec<usize>, Array2<f32>)> = Vec::new();
        for member in &self.members {
            let span = member.first_column..member.first_column + member.channels.len();
            let (wanted, local): (Vec<usize>, Vec<usize>) = columns
                .iter()
                .enumerate()
                .filter(|(_, c)| span.contains(*c))
                .map(|(k, &c)| (k, c - member.first_column))
                .unzip();
            if wanted.is_empty() {
                continue;
            }
            let block = match &member.backing {
                Backing::Mce(opened) => opened.decode(rows.clone(), &local),
                Backing::Parquet { path } => {
                    let names: Vec<String> = local.iter().map(|&c| member.channels[c].clone()).collect();
                    read_parquet_chunk(path, &names, rows.start, rows.len())?.data
                }
            };
            parts.push((wanted, block));
        }
        // Members hold disjoint, increasing column spans, so blocks side by side are in
        // the order asked for whenever `columns` is sorted; otherwise place each column.
        let in_order = parts.iter().flat_map(|p| p.0.iter()).copied().eq(0..columns.len());
        if in_order {
            let views: Vec<_> = parts.iter().map(|p| p.1.view()).collect();
            return concatenate(Axis(1), &views).map_err(|e| Error::Runtime(e.to_string()));
        }
        let mut out = Array2::<f32>::zeros((rows.len(), columns.len()));
        for (wanted, block) in &parts {
            for (from, &to) in wanted.iter().enumerate() {
                out.column_mut(to).assign(&block.column(from));
            }
        }
        Ok(out)
    }

    /// Every frame of every channel.
    pub fn read_all(&self) -> Result<Timestreams> {
        let columns: Vec<usize> = (0..self.channels.len()).collect();
        let data = self.read(0..self.frames(), &columns)?;
        Ok(Timestreams { times: self.times.clone(), channels: self.channels.clone(), data })
    }
}
