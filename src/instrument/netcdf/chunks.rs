//! Where each record of a per-record variable lies in an archive file, so that it can be
//! read in place: TIME's writer stores `mce{m}_raw_data_all` one record per chunk,
//! unfiltered, as little-endian f64, so a channel's 100 frames of a record are 800
//! contiguous bytes of its chunk. Reading those instead of decoding the whole 845 kB record
//! (which the general slice read copies twice) is what makes the clock pass, which wants
//! 96 of the 2 112 channels, cost a small part of a full read. The headers and `on_off`
//! flags that opening a file scans are stored the same way; read through the general
//! path, value by value, they were most of the time it took to open an archive.
//!
//! Any other storage (compressed chunks as netCDF4-python writes with `zlib=True`, other
//! chunk shapes or chunk indexes, missing chunks) gets no map, and the general read serves it.

use hdf5_reader::btree_v1::{collect_btree_v1_leaves_storage, BTreeV1Key};
use hdf5_reader::messages::layout::DataLayout;
use hdf5_reader::messages::HdfMessage;
use hdf5_reader::{ByteOrder, Datatype, Hdf5File};

use super::{FRAMES_PER_RECORD, RAW_COLS, RAW_ROWS};

/// Bytes of one channel's frames within a record's chunk.
pub(super) const CHANNEL_BYTES: usize = FRAMES_PER_RECORD * std::mem::size_of::<f64>();
/// A record of `mce{m}_raw_data_all`: rows, columns, frames.
pub(super) const RAW_RECORD: [usize; 3] = [RAW_ROWS, RAW_COLS, FRAMES_PER_RECORD];

/// The element types read in place, little-endian as TIME's writer leaves them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Element {
    F64,
    I32,
}

impl Element {
    fn size(self) -> usize {
        match self {
            Element::F64 => 8,
            Element::I32 => 4,
        }
    }

    fn matches(self, dtype: &Datatype) -> bool {
        match self {
            Element::F64 => {
                matches!(dtype, Datatype::FloatingPoint { size: 8, byte_order: ByteOrder::LittleEndian })
            }
            Element::I32 => {
                matches!(dtype, Datatype::FixedPoint { size: 4, signed: true, byte_order: ByteOrder::LittleEndian })
            }
        }
    }
}

/// The file address of each record's chunk of one per-record variable.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct RecordChunks {
    addresses: Vec<u64>,
    /// Bytes of one record's chunk.
    record_bytes: usize,
    element: Element,
}

impl RecordChunks {
    /// The map of `name` (with `records` records of shape `record` and type `element`), or
    /// None when its chunks are not stored plainly one record each.
    pub(super) fn locate(
        file: &Hdf5File,
        name: &str,
        records: usize,
        record: &[usize],
        element: Element,
    ) -> Option<RecordChunks> {
        let dataset = file.dataset(name).ok()?;
        let shape: Vec<u64> = std::iter::once(records).chain(record.iter().copied()).map(|d| d as u64).collect();
        if dataset.shape() != shape || !element.matches(dataset.dtype()) {
            return None;
        }
        let record_bytes = record.iter().try_fold(element.size(), |bytes, &d| bytes.checked_mul(d))?;
        let header = file.get_or_parse_header(dataset.address()).ok()?;
        let mut layout = None;
        for message in &header.messages {
            match message {
                HdfMessage::FilterPipeline(pipeline) if !pipeline.filters.is_empty() => return None,
                HdfMessage::DataLayout(message) => layout = Some(message.layout.clone()),
                _ => {}
            }
        }
        // A version-3 layout's chunks are indexed by a version-1 B-tree (`chunk_indexing`
        // None); newer indexes are left to the general read.
        let Some(DataLayout::Chunked { address, dims, chunk_indexing: None, .. }) = layout else {
            return None;
        };
        let record_shape: Vec<u32> =
            std::iter::once(Some(1)).chain(record.iter().map(|&d| u32::try_from(d).ok())).collect::<Option<_>>()?;
        if dims.len() < record_shape.len() || dims[..record_shape.len()] != record_shape {
            return None;
        }
        let superblock = file.superblock();
        let leaves = collect_btree_v1_leaves_storage(
            file.storage(),
            address,
            superblock.offset_size,
            superblock.length_size,
            Some(record_shape.len() as u32),
            &dims,
            None,
        )
        .ok()?;
        let end = file.storage().len();
        let mut addresses = vec![None; records];
        for (key, chunk) in leaves {
            let BTreeV1Key::RawData { chunk_size, filter_mask, offsets } = key else {
                return None;
            };
            let fits = chunk.checked_add(record_bytes as u64).is_some_and(|e| e <= end);
            let inside = offsets.get(1..record_shape.len()).is_some_and(|o| o.iter().all(|&o| o == 0));
            if filter_mask != 0 || chunk_size as usize != record_bytes || !fits || !inside {
                return None;
            }
            // Chunks beyond the extent (left by a shrunken dimension) hold nothing to read.
            if let Some(slot) = addresses.get_mut(offsets[0] as usize) {
                if slot.replace(chunk).is_some() {
                    return None;
                }
            }
        }
        let addresses = addresses.into_iter().collect::<Option<Vec<u64>>>()?;
        Some(RecordChunks { addresses, record_bytes, element })
    }

    /// Where record `record`'s chunk lies in the file, and its length in bytes.
    pub(super) fn record(&self, record: usize) -> (u64, usize) {
        (self.addresses[record], self.record_bytes)
    }

    /// Every record's values in order, as f64 (what the general read gives: integers
    /// converted exactly).
    pub(super) fn read_all(&self, file: &Hdf5File) -> Result<Vec<f64>, String> {
        let per_record = self.record_bytes / self.element.size();
        let mut values = Vec::with_capacity(self.addresses.len() * per_record);
        for (k, &at) in self.addresses.iter().enumerate() {
            let chunk = file.storage().read_range(at, self.record_bytes).map_err(|e| format!("record {k}: {e}"))?;
            match self.element {
                Element::F64 => values.extend(chunk.as_chunks::<8>().0.iter().map(|b| f64::from_le_bytes(*b))),
                Element::I32 => {
                    values.extend(chunk.as_chunks::<4>().0.iter().map(|b| f64::from(i32::from_le_bytes(*b))))
                }
            }
        }
        Ok(values)
    }
}

/// Where channel (`row`, `col`)'s frames start within a record's chunk.
pub(super) fn channel_offset(row: usize, col: usize) -> usize {
    (row * RAW_COLS + col) * CHANNEL_BYTES
}
