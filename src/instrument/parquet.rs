//! Parquet timestreams (wide): column `t` (f64, UNIX s, detector clock) and one f32 column
//! per channel. Read by row chunks so a long run never needs to fit in memory twice.

use std::fs::File;
use std::path::Path;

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

/// Rows and column names of a Parquet timestream file.
pub fn parquet_shape(path: &Path) -> Result<(usize, Vec<String>)> {
    crate::error::guard_decoder(path, "Parquet", || shape(path))
}

fn shape(path: &Path) -> Result<(usize, Vec<String>)> {
    let file = File::open(path).map_err(|e| Error::reading(path, e))?;
    let mut reader = ParquetReader::new(file);
    let rows = reader.num_rows().map_err(|e| polars_error(path, e))?;
    let schema = reader.schema().map_err(|e| polars_error(path, e))?;
    Ok((rows, schema.iter_names().map(|n| n.to_string()).collect()))
}

/// Reads rows `[offset, offset + len)` of the given channels: their times and the
/// samples as `[channels, rows]` (channel-major, as Parquet stores them).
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

/// Reads rows `[offset, offset + len)` of the given channels as timestreams.
pub fn read_parquet_chunk(path: &Path, channels: &[String], offset: usize, len: usize) -> Result<Timestreams> {
    let (times, data) = read_parquet_columns(path, channels, offset, len)?;
    Ok(Timestreams { times, channels: channels.to_vec(), data: data.reversed_axes() })
}

/// Reads a whole Parquet timestream file (every channel column).
pub fn read_parquet(path: &Path) -> Result<Timestreams> {
    let (rows, names) = parquet_shape(path)?;
    if !names.iter().any(|n| n == "t") {
        return Err(Error::input(Location::file(path).at_column("t"), "no time column 't'"));
    }
    let channels: Vec<String> = names.into_iter().filter(|n| n != "t").collect();
    let streams = read_parquet_chunk(path, &channels, 0, rows)?;
    streams.check_times(path)?;
    Ok(streams)
}
