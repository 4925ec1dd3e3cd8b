//! The Parquet encoder behind `reduce::products`' tables: row groups and their columns
//! encoded and compressed on every core, and a footer that carries plain Parquet types.
//!
//! polars' own writer encodes a row group's columns in parallel but compresses their pages
//! lazily, one after another as it writes them out: the lock-in table of a 1920-channel
//! mirror (1.2 M rows, 46 MB) took 0.55 s on one core, a tenth of the reduction. It also
//! always embeds its Arrow schema, whose `string_view` columns Arrow readers older than
//! the view types (and tools built on them) refuse; without it readers take the Parquet
//! logical types (UTF-8 strings, unsigned integers), which is all these tables need.

use std::path::Path;

use polars::io::parquet::write::get_encodings;
use polars::prelude::*;
use polars_parquet::read::ParquetError;
use polars_parquet::write::{
    array_to_columns, fallible_streaming_iterator, to_parquet_schema, CompressedPage, CompressionOptions, Compressor,
    DynIter, DynStreamingIterator, FileWriter, KeyValue, StatisticsOptions, Version, WriteOptions,
};
use rayon::prelude::*;

use crate::csvio::write_atomically;
use crate::error::{Error, Result};

/// Rows per row group: polars' own default, so a reader's memory per group stays as before.
const ROW_GROUP_ROWS: usize = 512 * 512;

/// One row group, encoded: its row count and, per leaf column, its compressed pages.
type EncodedGroup = (usize, Vec<Vec<CompressedPage>>);

/// Writes `columns` (of equal length) to `path` atomically, naming the writer in the
/// footer's key-value metadata (`created_by_application`).
pub fn write_table(path: &Path, columns: Vec<Column>) -> Result<()> {
    write_grouped(path, columns, ROW_GROUP_ROWS)
}

fn write_grouped(path: &Path, columns: Vec<Column>, group_rows: usize) -> Result<()> {
    let failed = |e: PolarsError| Error::Runtime(format!("encoding {}: {e}", path.display()));
    let frame = DataFrame::new_infer_height(columns).map_err(failed)?;
    let schema = frame.schema().to_arrow(CompatLevel::newest());
    let parquet_schema = to_parquet_schema(&schema).map_err(failed)?;
    let encodings = get_encodings(&schema);
    let options = WriteOptions {
        statistics: StatisticsOptions::default(),
        version: Version::V1,
        compression: CompressionOptions::Zstd(None),
        data_page_size: None,
    };
    let starts: Vec<usize> = (0..frame.height()).step_by(group_rows).collect();
    let groups: Vec<EncodedGroup> = starts
        .par_iter()
        .map(|&start| -> PolarsResult<EncodedGroup> {
            let mut group = frame.slice(start as i64, group_rows);
            // A slice of columns built from one vector each is one chunk already; this
            // only guards the batch iteration below, which wants aligned chunks.
            group.rechunk_mut();
            let rows = group.height();
            let batch = group.iter_chunks(CompatLevel::newest(), false).next().expect("a non-empty group");
            let columns: Vec<Vec<Vec<CompressedPage>>> = batch
                .columns()
                .par_iter()
                .zip(parquet_schema.fields().par_iter())
                .zip(encodings.par_iter())
                .map(|((array, field), encoding)| {
                    array_to_columns(array, field.clone(), options, encoding)?
                        .into_iter()
                        .map(|pages| {
                            let pages = pages.map(|page| page.map_err(ParquetError::from));
                            Compressor::new(pages, options.compression, Vec::new())
                                .collect::<std::result::Result<Vec<_>, ParquetError>>()
                                .map_err(PolarsError::from)
                        })
                        .collect()
                })
                .collect::<PolarsResult<_>>()?;
            Ok((rows, columns.into_iter().flatten().collect()))
        })
        .collect::<PolarsResult<_>>()
        .map_err(failed)?;
    let application = format!("hotspot {}", env!("CARGO_PKG_VERSION"));
    write_atomically(path, |out| {
        let mut writer = FileWriter::new_with_parquet_schema(out, schema, parquet_schema, options);
        for (rows, columns) in &groups {
            let group = DynIter::new(columns.iter().map(|pages| {
                Ok(DynStreamingIterator::new(fallible_streaming_iterator::convert(pages.iter().map(PolarsResult::Ok))))
            }));
            writer.write(*rows as u64, group).map_err(std::io::Error::other)?;
        }
        let metadata = vec![KeyValue { key: "created_by_application".into(), value: Some(application) }];
        writer.end(Some(metadata)).map(drop).map_err(std::io::Error::other)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use polars_parquet::parquet::read::read_metadata;

    fn columns(rows: usize) -> Vec<Column> {
        vec![
            Column::new("id".into(), (0..rows as u32).map(|k| k / 7).collect::<Vec<u32>>()),
            Column::new("channel".into(), (0..rows).map(|k| format!("r{}c{}", k % 33, k % 32)).collect::<Vec<_>>()),
            Column::new("value".into(), (0..rows).map(|k| (k as f64).sin() * 1e3).collect::<Vec<f64>>()),
            Column::new("level".into(), (0..rows).map(|k| k as i32 - 1000).collect::<Vec<i32>>()),
        ]
    }

    fn read(path: &Path) -> DataFrame {
        ParquetReader::new(std::fs::File::open(path).unwrap()).finish().unwrap()
    }

    #[test]
    fn row_groups_encoded_apart_read_back_as_polars_own_file_does_with_plain_types() {
        let dir = std::env::temp_dir().join(format!("hotspot-parquet-writer-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (ours, theirs) = (dir.join("ours.parquet"), dir.join("theirs.parquet"));
        write_grouped(&ours, columns(2500), 1000).unwrap();
        let mut frame = DataFrame::new_infer_height(columns(2500)).unwrap();
        ParquetWriter::new(std::fs::File::create(&theirs).unwrap()).finish(&mut frame).unwrap();
        // Value for value what polars' own writer stores (a second implementation).
        assert!(read(&ours).equals(&read(&theirs)));
        let table = read(&ours);
        assert_eq!(table.column("channel").unwrap().dtype(), &DataType::String);
        assert_eq!(table.column("id").unwrap().dtype(), &DataType::UInt32);
        assert_eq!(table.column("channel").unwrap().str().unwrap().get(2499), Some("r24c3"));
        // Three groups of at most 1000 rows, and no Arrow schema in the footer.
        let metadata = read_metadata(&mut std::fs::File::open(&ours).unwrap()).unwrap();
        let rows: Vec<usize> = metadata.row_groups.iter().map(|g| g.num_rows()).collect();
        assert_eq!(rows, [1000, 1000, 500]);
        let keys: Vec<&str> = metadata.key_value_metadata.iter().flatten().map(|kv| kv.key.as_str()).collect();
        assert_eq!(keys, ["created_by_application"]);
        let theirs_keys = read_metadata(&mut std::fs::File::open(&theirs).unwrap()).unwrap().key_value_metadata;
        assert!(theirs_keys.iter().flatten().any(|kv| kv.key == "ARROW:schema"), "polars embeds its schema");
        // An empty table is a valid file with the columns and no rows.
        write_grouped(&ours, columns(0), 1000).unwrap();
        let empty = read(&ours);
        assert_eq!((empty.height(), empty.width()), (0, 4));
        assert_eq!(empty.column("channel").unwrap().dtype(), &DataType::String);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
