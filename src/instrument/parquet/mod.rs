//! Parquet timestreams (wide): column `t` (f64, UNIX s, detector clock) and one f32 column
//! per channel. Read by row chunks so a long run never needs to fit in memory twice:
//! numeric flat columns straight from their pages ([`pages`]), anything else through
//! polars' general reader.

mod pages;

use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

use ndarray::Array2;
use polars::prelude::*;

use crate::error::{Error, Location, Result};
use crate::instrument::Timestreams;

fn polars_error(path: &Path, e: PolarsError) -> Error {
    Error::input(Location::file(path), format!("Parquet: {e}"))
}

fn to_frame(streams: &Timestreams) -> Result<DataFrame> {
    let mut columns: Vec<Column> = Vec::with_capacity(streams.channels.len() + 1);
    columns.push(Column::new("t".into(), streams.times.clone()));
    for (j, name) in streams.channels.iter().enumerate() {
        let values: Vec<f32> = streams.data.column(j).to_vec();
        columns.push(Column::new(name.as_str().into(), values));
    }
    DataFrame::new_infer_height(columns).map_err(|e| Error::Runtime(format!("building the table: {e}")))
}

fn write_error(e: PolarsError) -> Error {
    Error::Runtime(format!("writing Parquet: {e}"))
}

/// Writes timestreams as a wide Parquet table (via a temporary file renamed into place).
pub fn write_parquet(path: &Path, streams: &Timestreams) -> Result<()> {
    let mut frame = to_frame(streams)?;
    crate::csvio::write_atomically(path, |out| {
        ParquetWriter::new(out).finish(&mut frame).map(drop).map_err(std::io::Error::other)
    })
}

/// Writes a wide Parquet table chunk by chunk (bounded memory) into a temporary file
/// that [`ChunkedParquetWriter::finish`] renames into place.
pub struct ChunkedParquetWriter {
    writer: polars::io::parquet::write::BatchedWriter<File>,
    temporary: std::path::PathBuf,
    path: std::path::PathBuf,
}

impl ChunkedParquetWriter {
    pub fn create(path: &Path, first_chunk: &Timestreams) -> Result<ChunkedParquetWriter> {
        let temporary = path.with_extension("parquet.partial");
        let file = File::create(&temporary).map_err(|e| Error::writing(&temporary, e))?;
        let frame = to_frame(first_chunk)?;
        let mut writer = ParquetWriter::new(file).batched(frame.schema()).map_err(write_error)?;
        writer.write_batch(&frame).map_err(write_error)?;
        Ok(ChunkedParquetWriter { writer, temporary, path: path.to_path_buf() })
    }

    pub fn write(&mut self, chunk: &Timestreams) -> Result<()> {
        self.writer.write_batch(&to_frame(chunk)?).map_err(write_error)
    }

    pub fn finish(self) -> Result<()> {
        self.writer.finish().map_err(write_error)?;
        std::fs::rename(&self.temporary, &self.path).map_err(|e| Error::writing(&self.path, e))
    }
}

/// A Parquet timestream file opened for reading blocks of its columns.
pub struct ParquetFile {
    path: PathBuf,
    /// The footer and, per top-level column, its name and its leaf when the page decoder
    /// reads it.
    pages: pages::PageFile,
    /// Cleared once a column turned out to need polars' reader (an encoding the page
    /// decoder leaves to it), so later blocks go there directly.
    direct: AtomicBool,
}

impl ParquetFile {
    /// Reads the footer: rows and columns.
    pub fn open(path: &Path) -> Result<ParquetFile> {
        crate::error::guard_decoder(path, "Parquet", || {
            let pages =
                pages::PageFile::open(path).map_err(|e| Error::input(Location::file(path), format!("Parquet: {e}")))?;
            Ok(ParquetFile { path: path.to_path_buf(), pages, direct: AtomicBool::new(true) })
        })
    }

    pub fn rows(&self) -> usize {
        self.pages.rows()
    }

    /// The channel columns: every column but `t`.
    pub fn channels(&self) -> Vec<String> {
        self.pages.fields.iter().map(|(name, _)| name).filter(|n| *n != "t").cloned().collect()
    }

    fn column(&self, name: &str) -> Result<usize> {
        self.pages.fields.iter().position(|(n, _)| n == name).ok_or_else(|| {
            let message = if name == "t" { "no time column 't'" } else { "missing channel column" };
            Error::input(Location::file(&self.path).at_column(name), message)
        })
    }

    /// The sample times (column `t`, f64 without nulls), checked to increase.
    pub fn times(&self) -> Result<Vec<f64>> {
        let t = self.column("t")?;
        let times = match self.pages.fields[t].1 {
            Some(leaf) => {
                let mut times = vec![0f64; self.rows()];
                match self.decode(0..self.rows(), &[(leaf, "t")], &mut times)? {
                    Ok(()) => Some(times),
                    Err(Fallback) => None,
                }
            }
            None => None,
        };
        let times = match times {
            Some(times) => times,
            None => read_parquet_columns(&self.path, &[], 0, self.rows())?.0,
        };
        if times.iter().any(|v| v.is_nan()) {
            return Err(Error::input(
                Location::file(&self.path).at_column("t"),
                "expected an f64 column 't' without nulls",
            ));
        }
        Ok(times)
    }

    /// Rows `rows` of the named columns, channel-major (`[names, rows]`), into `out`.
    pub fn read_into(&self, rows: std::ops::Range<usize>, names: &[&str], out: &mut [f32]) -> Result<()> {
        if rows.end > self.rows() {
            return Err(Error::Runtime(format!("rows {rows:?} of a {}-row Parquet file", self.rows())));
        }
        let columns: Vec<usize> = names.iter().map(|n| self.column(n)).collect::<Result<_>>()?;
        let leaves: Option<Vec<(pages::Leaf, &str)>> =
            columns.iter().zip(names).map(|(&c, &name)| self.pages.fields[c].1.map(|leaf| (leaf, name))).collect();
        if let Some(leaves) = leaves.filter(|_| self.direct.load(Ordering::Relaxed)) {
            match self.decode(rows.clone(), &leaves, out)? {
                Ok(()) => return Ok(()),
                Err(Fallback) => self.direct.store(false, Ordering::Relaxed),
            }
        }
        let owned: Vec<String> = names.iter().map(|n| n.to_string()).collect();
        let (_, data) = read_parquet_columns(&self.path, &owned, rows.start, rows.len())?;
        out.copy_from_slice(data.as_slice().expect("standard layout"));
        Ok(())
    }

    /// The page decoder's read; `Err(Fallback)` where polars' reader must do it instead.
    fn decode<T: pages::Sample>(
        &self,
        rows: std::ops::Range<usize>,
        leaves: &[(pages::Leaf, &str)],
        out: &mut [T],
    ) -> Result<std::result::Result<(), Fallback>> {
        crate::error::guard_decoder(&self.path, "Parquet", || match self.pages.read_into(rows, leaves, out) {
            Ok(()) => Ok(Ok(())),
            Err(pages::Problem::Unsupported(_)) => Ok(Err(Fallback)),
            Err(pages::Problem::Corrupt { column, message }) => {
                Err(Error::input(Location::file(&self.path).at_column(column.as_str()), format!("Parquet: {message}")))
            }
        })
    }
}

/// The page decoder declined: polars' general reader takes over.
struct Fallback;

/// Reads rows `[offset, offset + len)` of the given channels through polars' general
/// reader: their times and the samples as `[channels, rows]` (channel-major, as Parquet
/// stores them).
pub fn read_parquet_columns(
    path: &Path,
    channels: &[String],
    offset: usize,
    len: usize,
) -> Result<(Vec<f64>, Array2<f32>)> {
    crate::error::guard_decoder(path, "Parquet", || columns_of(path, channels, offset, len))
}

fn columns_of(path: &Path, channels: &[String], offset: usize, len: usize) -> Result<(Vec<f64>, Array2<f32>)> {
    let file = File::open(path).map_err(|e| Error::reading(path, e))?;
    let mut wanted = vec!["t".to_string()];
    wanted.extend(channels.iter().cloned());
    let frame = ParquetReader::new(file)
        .with_columns(Some(wanted))
        .with_slice(Some((offset, len)))
        .finish()
        .map_err(|e| polars_error(path, e))?;
    let times: Vec<f64> = frame
        .column("t")
        .and_then(|c| c.f64().map(|a| a.into_no_null_iter().collect()))
        .map_err(|_| Error::input(Location::file(path).at_column("t"), "expected an f64 column 't' without nulls"))?;
    let mut data = Vec::with_capacity(times.len() * channels.len());
    for name in channels {
        let column = frame
            .column(name)
            .map_err(|_| Error::input(Location::file(path).at_column(name.as_str()), "missing channel column"))?;
        // f32 columns (what hotspot writes) are copied chunk by chunk as they were
        // decoded; other numeric types are cast first. Nulls become NaN.
        let cast;
        let values = if column.dtype() == &DataType::Float32 {
            column.f32()
        } else {
            cast = column.cast(&DataType::Float32).map_err(|e| polars_error(path, e))?;
            cast.f32()
        }
        .map_err(|e| polars_error(path, e))?;
        for chunk in values.downcast_iter() {
            if chunk.validity().is_none_or(|v| v.unset_bits() == 0) {
                data.extend_from_slice(chunk.values());
            } else {
                data.extend(chunk.iter().map(|v| v.copied().unwrap_or(f32::NAN)));
            }
        }
    }
    let data = Array2::from_shape_vec((channels.len(), times.len()), data).expect("one value per row and channel");
    Ok((times, data))
}

/// Largest file read whole: beyond it a file belongs to the streamed reduction.
const MAX_WHOLE_SAMPLES: usize = 2_000_000_000;

/// Reads a whole Parquet timestream file (every channel column).
pub fn read_parquet(path: &Path) -> Result<Timestreams> {
    let file = ParquetFile::open(path)?;
    let times = file.times()?;
    let channels = file.channels();
    let names: Vec<&str> = channels.iter().map(String::as_str).collect();
    let samples = names.len().checked_mul(file.rows()).filter(|&n| n <= MAX_WHOLE_SAMPLES).ok_or_else(|| {
        Error::input(
            Location::file(path),
            format!("{} rows × {} channels is too large to read whole", file.rows(), names.len()),
        )
    })?;
    let mut data = vec![0f32; samples];
    file.read_into(0..file.rows(), &names, &mut data)?;
    let data = Array2::from_shape_vec((names.len(), file.rows()), data).expect("one value per row and channel");
    let streams = Timestreams { times, channels, data: data.reversed_axes() };
    streams.check_times(path)?;
    Ok(streams)
}
