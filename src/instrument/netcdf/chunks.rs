//! Where each record of an MCE's raw data lies in an archive file, so that a few channels
//! can be read in place: TIME's writer stores `mce{m}_raw_data_all` one record per chunk,
//! unfiltered, as little-endian f64, so a channel's 100 frames of a record are 800
//! contiguous bytes of its chunk. Reading those instead of decoding the whole 845 kB record
//! (which the general slice read copies twice) is what makes the clock pass, which wants
//! 96 of the 2 112 channels, cost a small part of a full read.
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
/// Bytes of one record's chunk.
const RECORD_BYTES: usize = RAW_ROWS * RAW_COLS * CHANNEL_BYTES;

/// The file address of each record's chunk of one raw-data variable.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct RecordChunks {
    addresses: Vec<u64>,
}

impl RecordChunks {
    /// The map of `name` (with `records` records), or None when its chunks are not stored
    /// plainly one record each.
    pub(super) fn locate(file: &Hdf5File, name: &str, records: usize) -> Option<RecordChunks> {
        let dataset = file.dataset(name).ok()?;
        if dataset.shape() != [records as u64, RAW_ROWS as u64, RAW_COLS as u64, FRAMES_PER_RECORD as u64]
            || !matches!(dataset.dtype(), Datatype::FloatingPoint { size: 8, byte_order: ByteOrder::LittleEndian })
        {
            return None;
        }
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
        let record_shape = [1, RAW_ROWS as u32, RAW_COLS as u32, FRAMES_PER_RECORD as u32];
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
            let fits = chunk.checked_add(RECORD_BYTES as u64).is_some_and(|e| e <= end);
            if filter_mask != 0 || chunk_size as usize != RECORD_BYTES || !fits || offsets[1..4].iter().any(|&o| o != 0)
            {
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
        Some(RecordChunks { addresses })
    }

    /// Where record `record`'s chunk lies in the file, and its length in bytes.
    pub(super) fn record(&self, record: usize) -> (u64, usize) {
        (self.addresses[record], RECORD_BYTES)
    }
}

/// Where channel (`row`, `col`)'s frames start within a record's chunk.
pub(super) fn channel_offset(row: usize, col: usize) -> usize {
    (row * RAW_COLS + col) * CHANNEL_BYTES
}
