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
//! chunk shapes or chunk indexes) gets no map, and the general read serves it.
//!
//! A record the writer never wrote has no chunk at all, and HDF5 hands back the variable's
//! fill value (9.97e36 for f8) for it as though it were data; [`allocated_records`] says
//! which records have their chunks, whatever the storage, so that the archive can treat
//! the others as gaps.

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
    addresses: Vec<Option<u64>>,
    /// Bytes of one record's chunk.
    record_bytes: usize,
    element: Element,
}

impl RecordChunks {
    /// The map of `name` (with `records` records of shape `record` and type `element`), or
    /// None when its chunks are not stored plainly one record each. Records without a
    /// chunk (never written) are allowed and have no address.
    pub(super) fn locate(
        file: &Hdf5File,
        name: &str,
        records: usize,
        record: &[usize],
        element: Element,
    ) -> Option<RecordChunks> {
        let dataset = file.dataset(name).ok()?;
        // An HDF5 extent shorter than the netCDF record count leaves the last records
        // without chunks (the writer never reached them in this variable).
        let shape = dataset.shape();
        let extent_fits = shape.first().is_some_and(|&n| n <= records as u64);
        if !extent_fits
            || shape[1..].iter().map(|&d| d as usize).ne(record.iter().copied())
            || !element.matches(dataset.dtype())
        {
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
        let mut addresses = vec![None; records];
        for (key, chunk) in leaves(file, address, &dims, record_shape.len())? {
            let BTreeV1Key::RawData { chunk_size, filter_mask, offsets } = key else {
                return None;
            };
            let fits = chunk.checked_add(record_bytes as u64).is_some_and(|e| e <= file.storage().len());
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
        // Records without a chunk stay None: the archive keeps them off its time axis.
        Some(RecordChunks { addresses, record_bytes, element })
    }

    /// Where record `record`'s chunk lies in the file and its length in bytes (None: the
    /// record has no chunk).
    pub(super) fn record(&self, record: usize) -> Option<(u64, usize)> {
        self.addresses[record].map(|at| (at, self.record_bytes))
    }

    /// Every record's values in order, as f64 (what the general read gives: integers
    /// converted exactly); a record without a chunk reads as zeros (its caller knows from
    /// [`allocated_records`] that it holds nothing).
    pub(super) fn read_all(&self, file: &Hdf5File) -> Result<Vec<f64>, String> {
        let per_record = self.record_bytes / self.element.size();
        let mut values = Vec::with_capacity(self.addresses.len() * per_record);
        for (k, &at) in self.addresses.iter().enumerate() {
            let Some(at) = at else {
                values.resize(values.len() + per_record, 0.0);
                continue;
            };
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

/// The leaves of a version-1 chunk B-tree (`dims`: the layout's chunk dimensions, `ndim`
/// of them the dataset's); none when no chunk was ever written (undefined address).
fn leaves(file: &Hdf5File, address: u64, dims: &[u32], ndim: usize) -> Option<Vec<(BTreeV1Key, u64)>> {
    let superblock = file.superblock();
    if address == u64::MAX >> (64 - 8 * u32::from(superblock.offset_size.clamp(1, 8))) {
        return Some(Vec::new());
    }
    collect_btree_v1_leaves_storage(
        file.storage(),
        address,
        superblock.offset_size,
        superblock.length_size,
        Some(ndim as u32),
        dims,
        None,
    )
    .ok()
}

/// Per record of the per-record variable `name` (`records` long), whether every chunk that
/// covers it was written, whatever its filters or chunk shape; None when that cannot be
/// told (not chunked, a chunk index other than the version-1 B-tree, an unreadable index),
/// and the records are then taken as written.
pub(super) fn allocated_records(file: &Hdf5File, name: &str, records: usize) -> Option<Vec<bool>> {
    let dataset = file.dataset(name).ok()?;
    let shape = dataset.shape().to_vec();
    let header = file.get_or_parse_header(dataset.address()).ok()?;
    let layout = header.messages.iter().find_map(|m| match m {
        HdfMessage::DataLayout(message) => Some(message.layout.clone()),
        _ => None,
    });
    let Some(DataLayout::Chunked { address, dims, chunk_indexing: None, .. }) = layout else {
        return None;
    };
    // The HDF5 extent may be shorter than the netCDF record count (the unlimited dimension
    // grows with any variable): records past it were never written either.
    if shape.first().is_none_or(|&n| n > records as u64) || dims.len() < shape.len() || dims.contains(&0) {
        return None;
    }
    // Chunks one record needs: the record's extent over the chunk shape, per dimension.
    let needed =
        shape[1..].iter().zip(&dims[1..]).try_fold(1u64, |n, (&d, &c)| n.checked_mul(d.div_ceil(u64::from(c))))?;
    let span = u64::from(dims[0]);
    let mut written = vec![0u64; records];
    for (key, _) in leaves(file, address, &dims, shape.len())? {
        let BTreeV1Key::RawData { offsets, .. } = key else {
            return None;
        };
        let first = *offsets.first()?;
        for record in first..first.saturating_add(span).min(records as u64) {
            written[record as usize] += 1;
        }
    }
    Some(written.into_iter().map(|n| n >= needed).collect())
}

/// Where channel (`row`, `col`)'s frames start within a record's chunk.
pub(super) fn channel_offset(row: usize, col: usize) -> usize {
    (row * RAW_COLS + col) * CHANNEL_BYTES
}
