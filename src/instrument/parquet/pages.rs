//! Parquet column chunks decoded straight into a caller's buffer, through polars' own
//! Parquet layer (footer, page headers, decompression, level decoding): the file is mapped,
//! the footer read once, and each (row group, column) chunk's pages decoded from the mapping
//! (no copy of the compressed bytes) in parallel over chunks — PLAIN, dictionary and BYTE_STREAM_SPLIT values of f32, f64, i32
//! and i64 columns, nulls as NaN — so a block of a wide timestream file costs its
//! decompression and one copy, and no data frame is built. Pages wholly outside the rows
//! asked for are not decompressed. What this does not decode (nested or logical-typed
//! columns, delta encodings) is reported as [`Problem::Unsupported`], for the caller to
//! hand to polars' general reader.

use std::fs::File;
use std::io::Cursor;
use std::ops::Range;
use std::path::Path;
use std::sync::Arc;

use memmap2::Mmap;

use polars_buffer::Buffer;
use polars_parquet::parquet::compression::{Compression, DecompressionContext};
use polars_parquet::parquet::encoding::hybrid_rle::HybridRleDecoder;
use polars_parquet::parquet::encoding::Encoding;
use polars_parquet::parquet::metadata::{ColumnChunkMetadata, FileMetadata};
use polars_parquet::parquet::page::{split_buffer, CompressedPage, DataPage, DataPageHeader, Page};
use polars_parquet::parquet::read::{decompress, read_metadata, PageMetaData, PageReader};
use polars_parquet::parquet::schema::types::{
    IntegerType, ParquetType, PhysicalType, PrimitiveLogicalType, PrimitiveType,
};
use rayon::prelude::*;

/// Largest page (compressed or not): far above what any writer emits (polars and pyarrow
/// write ~1 MB pages), low enough that a header that lies cannot make one decompression
/// buffer exhaust memory.
const MAX_PAGE_BYTES: usize = 256 << 20;

/// Why a chunk was not decoded.
#[derive(Debug, Clone, PartialEq)]
pub enum Problem {
    /// Valid Parquet this decoder does not handle; polars' reader does.
    Unsupported(String),
    /// The file contradicts itself (sizes, levels, indices): named column and message.
    Corrupt { column: String, message: String },
}

/// A numeric sample the chunks are decoded into.
pub trait Sample: Copy + Send + Sync {
    const MISSING: Self;
    fn of_f64(value: f64) -> Self;
    fn of_f32(value: f32) -> Self;
}

impl Sample for f32 {
    const MISSING: f32 = f32::NAN;
    #[inline]
    fn of_f64(value: f64) -> f32 {
        value as f32
    }
    #[inline]
    fn of_f32(value: f32) -> f32 {
        value
    }
}

impl Sample for f64 {
    const MISSING: f64 = f64::NAN;
    #[inline]
    fn of_f64(value: f64) -> f64 {
        value
    }
    #[inline]
    fn of_f32(value: f32) -> f64 {
        f64::from(value)
    }
}

/// A Parquet file's footer, kept for reading its column chunks.
pub struct PageFile {
    map: Arc<Mmap>,
    metadata: FileMetadata,
    /// Each top-level field's name and, for a flat numeric column this decoder reads, its leaf.
    pub fields: Vec<(String, Option<Leaf>)>,
    /// First row of each row group, and the total (one past the last row).
    row_starts: Vec<usize>,
}

/// How a column's values are stored, for the types this decoder reads.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ValueKind {
    F32,
    F64,
    I32,
    U32,
    I64,
    U64,
}

/// A column the page decoder reads: its leaf in the schema and its value type.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Leaf {
    pub index: usize,
    pub kind: ValueKind,
}

impl ValueKind {
    /// The kind of a primitive column, if it is plain numbers: floats, or integers with no
    /// logical type but their width and sign (dates, decimals and times are not numbers
    /// of their unit here).
    fn of(primitive: &PrimitiveType) -> Option<ValueKind> {
        let integer = match primitive.logical_type {
            None if primitive.converted_type.is_some() => return None,
            None => None,
            Some(PrimitiveLogicalType::Integer(width)) => Some(width),
            Some(_) => return None,
        };
        Some(match (primitive.physical_type, integer) {
            (PhysicalType::Float, None) => ValueKind::F32,
            (PhysicalType::Double, None) => ValueKind::F64,
            (PhysicalType::Int32, Some(IntegerType::UInt32)) => ValueKind::U32,
            (PhysicalType::Int32, _) => ValueKind::I32,
            (PhysicalType::Int64, Some(IntegerType::UInt64)) => ValueKind::U64,
            (PhysicalType::Int64, _) => ValueKind::I64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            ValueKind::F32 | ValueKind::I32 | ValueKind::U32 => 4,
            ValueKind::F64 | ValueKind::I64 | ValueKind::U64 => 8,
        }
    }
}

impl PageFile {
    /// Reads the footer. Errors are polars' messages (the caller names the file).
    pub fn open(path: &Path) -> std::result::Result<PageFile, String> {
        let file = File::open(path).map_err(|e| e.to_string())?;
        // SAFETY: opened read-only; as for the MCE flat files, a writer changing the file
        // while it is read changes what is seen (a file cut short under the mapping is the
        // one case that ends the process rather than in an error).
        let map = Arc::new(unsafe { Mmap::map(&file) }.map_err(|e| e.to_string())?);
        let metadata = read_metadata(&mut Cursor::new(&map[..])).map_err(|e| e.to_string())?;
        let leaves = metadata.schema_descr.columns();
        let mut fields = Vec::new();
        let mut leaf = 0;
        for field in metadata.schema_descr.fields() {
            let name = field.name().to_string();
            match field {
                ParquetType::PrimitiveType(primitive) => {
                    let descriptor = leaves.get(leaf).map(|c| &c.descriptor);
                    let flat = descriptor.is_some_and(|d| d.max_rep_level == 0 && d.max_def_level <= 1);
                    let kind = ValueKind::of(primitive).filter(|_| flat);
                    fields.push((name, kind.map(|kind| Leaf { index: leaf, kind })));
                    leaf += 1;
                }
                ParquetType::GroupType { .. } => {
                    leaf += leaves
                        .iter()
                        .skip(leaf)
                        .take_while(|c| c.path_in_schema.first().map(|s| s.as_str()) == Some(name.as_str()))
                        .count();
                    fields.push((name, None));
                }
            }
        }
        let mut row_starts = vec![0usize];
        for group in &metadata.row_groups {
            let next = row_starts.last().copied().unwrap_or(0).checked_add(group.num_rows());
            row_starts.push(next.ok_or("row group sizes overflow")?);
            if group.parquet_columns().len() != leaves.len() {
                return Err("a row group does not hold every column".into());
            }
        }
        if row_starts.last() != Some(&metadata.num_rows) {
            return Err(format!(
                "the row groups hold {} rows but the footer says {}",
                row_starts.last().copied().unwrap_or(0),
                metadata.num_rows
            ));
        }
        Ok(PageFile { map, metadata, fields, row_starts })
    }

    pub fn rows(&self) -> usize {
        self.metadata.num_rows
    }

    /// Rows `rows` of the leaves `leaves` (named `names`, for messages), column-major
    /// (`[leaves, rows]`), into `out`.
    pub fn read_into<T: Sample>(
        &self,
        rows: Range<usize>,
        leaves: &[(Leaf, &str)],
        out: &mut [T],
    ) -> std::result::Result<(), Problem> {
        let n = rows.len();
        assert_eq!(out.len(), n * leaves.len(), "one output slot per row and column");
        if n == 0 {
            return Ok(());
        }
        // One unit per (row group, column): its rows within the group and its output slice.
        let groups: Vec<usize> = (0..self.metadata.row_groups.len())
            .filter(|&g| self.row_starts[g] < rows.end && self.row_starts[g + 1] > rows.start)
            .collect();
        let mut units = Vec::with_capacity(groups.len() * leaves.len());
        for (&(leaf, name), mut column) in leaves.iter().zip(out.chunks_mut(n)) {
            for &g in &groups {
                let (first, last) = (self.row_starts[g].max(rows.start), self.row_starts[g + 1].min(rows.end));
                let (slice, rest) = std::mem::take(&mut column).split_at_mut(last - first);
                column = rest;
                units.push((g, leaf, name, first - self.row_starts[g]..last - self.row_starts[g], slice));
            }
        }
        units.into_par_iter().try_for_each_init(Scratch::default, |scratch, (g, leaf, name, wanted, slice)| {
            let corrupt = |message: String| Problem::Corrupt { column: name.to_string(), message };
            let group = &self.metadata.row_groups[g];
            let chunk = &group.parquet_columns()[leaf.index];
            self.decode_chunk(chunk, leaf.kind, group.num_rows(), wanted, slice, scratch).map_err(|p| match p {
                Problem::Corrupt { message, .. } => corrupt(format!("row group {g}: {message}")),
                other => other,
            })
        })
    }

    /// Rows `wanted` (within its row group) of one column chunk into `out`.
    fn decode_chunk<T: Sample>(
        &self,
        chunk: &ColumnChunkMetadata,
        kind: ValueKind,
        group_rows: usize,
        wanted: Range<usize>,
        out: &mut [T],
        scratch: &mut Scratch<T>,
    ) -> std::result::Result<(), Problem> {
        let corrupt = |message: String| Problem::Corrupt { column: String::new(), message };
        let range = chunk.byte_range();
        let length = self.map.len() as u64;
        if range.end > length || range.end < range.start {
            return Err(corrupt(format!("its column chunk {range:?} lies outside the file ({length} bytes)")));
        }
        let bytes =
            Buffer::from_owner(MappedChunk { map: self.map.clone(), range: range.start as usize..range.end as usize });
        let compressed = chunk.compression() != Compression::Uncompressed;
        let max_def = chunk.descriptor().descriptor.max_def_level;
        let meta = PageMetaData { column_start: 0, ..PageMetaData::from(chunk) };
        let reader = PageReader::new_with_page_meta(Cursor::new(bytes), meta, Vec::new(), MAX_PAGE_BYTES);
        let mut dictionary: Option<Vec<T>> = None;
        let Scratch { context, staging, decoded } = scratch;
        let mut position = 0usize;
        for page in reader {
            let page = page.map_err(|e| corrupt(e.to_string()))?;
            if let CompressedPage::Data(data) = &page {
                let rows = data.num_values();
                let here = position..position + rows;
                position += rows;
                // Checked before anything is sized by the page's count.
                if position > group_rows {
                    return Err(corrupt(format!("its pages hold more than the row group's {group_rows} rows")));
                }
                if here.end <= wanted.start {
                    continue;
                }
                if data.uncompressed_size() > MAX_PAGE_BYTES {
                    return Err(corrupt(format!(
                        "a page of {} bytes is beyond this reader's limit",
                        data.uncompressed_size()
                    )));
                }
            }
            let is_dictionary = matches!(page, CompressedPage::Dict(_));
            match decompress(page, staging, context).map_err(|e| corrupt(e.to_string()))? {
                Page::Dict(dict) => {
                    let size = kind.size();
                    if dict.buffer.len() < dict.num_values.saturating_mul(size) {
                        return Err(corrupt("its dictionary page is shorter than its values".into()));
                    }
                    let mut values = Vec::with_capacity(dict.num_values);
                    extend_plain(kind, &dict.buffer[..dict.num_values * size], &mut values);
                    dictionary = Some(values);
                }
                Page::Data(mut data) => {
                    debug_assert!(!is_dictionary);
                    decode_page(&data, kind, max_def, dictionary.as_deref(), decoded)?;
                    let first = position - decoded.len();
                    let overlap = first.max(wanted.start)..position.min(wanted.end);
                    out[overlap.start - wanted.start..overlap.end - wanted.start]
                        .copy_from_slice(&decoded[overlap.start - first..overlap.end - first]);
                    // The decompressed page's buffer is the next page's staging: no fresh
                    // allocation, and no zeroing when the next page has the same size.
                    if compressed {
                        *staging = std::mem::take(data.buffer_mut());
                    }
                }
            }
            if position >= wanted.end {
                return Ok(());
            }
        }
        Err(corrupt(format!("its pages hold {position} rows, fewer than its row group")))
    }
}

/// PLAIN values appended to `out`, with the kind matched once outside the loop (the loop
/// is then a widening copy the compiler vectorises).
fn extend_plain<T: Sample>(kind: ValueKind, bytes: &[u8], out: &mut Vec<T>) {
    fn each<T: Sample, const N: usize>(bytes: &[u8], out: &mut Vec<T>, convert: impl Fn([u8; N]) -> T) {
        out.extend(bytes.chunks_exact(N).map(|b| convert(b.try_into().expect("N bytes"))));
    }
    match kind {
        ValueKind::F32 => each(bytes, out, |b| T::of_f32(f32::from_le_bytes(b))),
        ValueKind::F64 => each(bytes, out, |b| T::of_f64(f64::from_le_bytes(b))),
        ValueKind::I32 => each(bytes, out, |b| T::of_f64(f64::from(i32::from_le_bytes(b)))),
        ValueKind::U32 => each(bytes, out, |b| T::of_f64(f64::from(u32::from_le_bytes(b)))),
        ValueKind::I64 => each(bytes, out, |b| T::of_f64(i64::from_le_bytes(b) as f64)),
        ValueKind::U64 => each(bytes, out, |b| T::of_f64(u64::from_le_bytes(b) as f64)),
    }
}

/// A column chunk's bytes inside the mapped file, handed to the page reader without a copy.
struct MappedChunk {
    map: Arc<Mmap>,
    range: Range<usize>,
}

impl AsRef<[u8]> for MappedChunk {
    fn as_ref(&self) -> &[u8] {
        &self.map[self.range.clone()]
    }
}

/// Per-thread buffers reused from chunk to chunk.
pub struct Scratch<T> {
    context: DecompressionContext,
    /// Decompressed page bytes.
    staging: Vec<u8>,
    /// One page's decoded values.
    decoded: Vec<T>,
}

impl<T> Default for Scratch<T> {
    fn default() -> Self {
        Scratch { context: DecompressionContext::Unset, staging: Vec::new(), decoded: Vec::new() }
    }
}

/// One data page's values (NaN for nulls) into `out` (cleared first).
fn decode_page<T: Sample>(
    page: &DataPage,
    kind: ValueKind,
    max_def: i16,
    dictionary: Option<&[T]>,
    out: &mut Vec<T>,
) -> std::result::Result<(), Problem> {
    let corrupt = |message: &str| Problem::Corrupt { column: String::new(), message: message.to_string() };
    let rows = page.num_values();
    let split = split_buffer(page).map_err(|e| Problem::Corrupt { column: String::new(), message: e.to_string() })?;
    let present: Option<Vec<u32>> = if max_def > 0 {
        if matches!(page.header(), DataPageHeader::V1(_)) && page.definition_level_encoding() != Encoding::Rle {
            return Err(Problem::Unsupported(format!("{:?} definition levels", page.definition_level_encoding())));
        }
        let levels =
            HybridRleDecoder::new(split.def, 1, rows).collect().map_err(|_| corrupt("unreadable definition levels"))?;
        if levels.len() != rows {
            return Err(corrupt("fewer definition levels than values"));
        }
        Some(levels)
    } else {
        None
    };
    let count = present.as_ref().map_or(rows, |levels| levels.iter().filter(|&&l| l == 1).count());
    // A nullable column without nulls on this page is read as a required one.
    let present = present.filter(|_| count < rows);
    let size = kind.size();
    let values = split.values;
    out.clear();
    out.reserve(rows);
    let mut values_out: Vec<T> = Vec::with_capacity(if present.is_some() { count } else { 0 });
    let target = if present.is_some() { &mut values_out } else { &mut *out };
    match page.encoding() {
        Encoding::Plain => {
            if values.len() < count * size {
                return Err(corrupt("its values are shorter than the page's count"));
            }
            extend_plain(kind, &values[..count * size], target);
        }
        Encoding::ByteStreamSplit => {
            if values.len() < count * size {
                return Err(corrupt("its values are shorter than the page's count"));
            }
            // The k-th bytes of every value are stored together: gathered back into
            // little-endian values, they decode as PLAIN.
            let mut plain = vec![0u8; count * size];
            for (i, value) in plain.chunks_exact_mut(size).enumerate() {
                for (b, byte) in value.iter_mut().enumerate() {
                    *byte = values[b * count + i];
                }
            }
            extend_plain(kind, &plain, target);
        }
        Encoding::PlainDictionary | Encoding::RleDictionary => {
            let dictionary = dictionary.ok_or_else(|| corrupt("a dictionary-encoded page without a dictionary"))?;
            let (&width, indices) = values.split_first().ok_or_else(|| corrupt("an empty dictionary-encoded page"))?;
            if width > 32 {
                return Err(corrupt("a dictionary index wider than 32 bits"));
            }
            let indices = HybridRleDecoder::new(indices, u32::from(width), count)
                .collect()
                .map_err(|_| corrupt("unreadable dictionary indices"))?;
            if indices.len() != count {
                return Err(corrupt("fewer dictionary indices than values"));
            }
            for index in indices {
                target.push(*dictionary.get(index as usize).ok_or_else(|| corrupt("a dictionary index out of range"))?);
            }
        }
        other => return Err(Problem::Unsupported(format!("{other:?} values"))),
    }
    if let Some(levels) = present {
        let mut values = values_out.into_iter();
        out.extend(levels.iter().map(|&l| if l == 1 { values.next().unwrap_or(T::MISSING) } else { T::MISSING }));
    }
    Ok(())
}
