//! UBC MCE flat files: frames of little-endian i32 words — a 43-word header, the data
//! block, and one checksum word (the XOR of every word in the frame is 0).
//!
//! Data block layout (as UBC's `mce_data.py` unpacks it): `num_rows_reported` rows, each
//! holding `num_cols_reported` words from every reporting readout card in card order.
//! Channel (row, col) of card k is named `m{mce}r{row:02}c{col + 8(k−1):02}`. Each card's
//! words are decoded by its data mode: bit fields and scales below (scales bring every
//! mode to the units of modes 4 / 2 as `mce_data.py` does). Bad frames — checksum
//! failures, frame-counter gaps, a truncated tail — are counted, reported by index and
//! never decoded. Files are memory-mapped, so a whole night is never held twice.

use std::fs::File;
use std::path::{Path, PathBuf};

use memmap2::Mmap;

use crate::error::{Error, Location, Result};
use crate::instrument::runfile::Runfile;

/// The MCE's master clock (Hz).
pub const MCE_CLOCK_HZ: f64 = 50e6;
/// Words of a frame header (header versions 6 and 7).
pub const HEADER_WORDS: usize = 43;
/// Columns per readout card.
pub const COLS_PER_RC: usize = 8;
/// Readout cards per MCE.
pub const MAX_RC: usize = 4;

/// Header word offsets.
pub mod header {
    pub const STATUS: usize = 0;
    pub const FRAME_COUNTER: usize = 1;
    pub const ROW_LEN: usize = 2;
    pub const NUM_ROWS_REPORTED: usize = 3;
    pub const DATA_RATE: usize = 4;
    pub const ADDRESS0_COUNTER: usize = 5;
    pub const HEADER_VERSION: usize = 6;
    pub const RAMP_VALUE: usize = 7;
    pub const RAMP_ADDRESS: usize = 8;
    pub const NUM_ROWS: usize = 9;
    pub const SYNC_BOX_NUMBER: usize = 10;
    pub const RUN_ID: usize = 11;
    pub const USER_WORD: usize = 12;
}

/// A decoded frame header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameHeader {
    pub status: u32,
    pub frame_counter: u32,
    pub row_len: i32,
    pub num_rows_reported: i32,
    pub data_rate: i32,
    pub address0_counter: i32,
    pub header_version: i32,
    pub num_rows: i32,
    pub sync_box_number: i32,
    pub run_id: i32,
    pub user_word: i32,
}

impl FrameHeader {
    pub fn from_words(words: &[i32]) -> FrameHeader {
        use header::*;
        FrameHeader {
            status: words[STATUS] as u32,
            frame_counter: words[FRAME_COUNTER] as u32,
            row_len: words[ROW_LEN],
            num_rows_reported: words[NUM_ROWS_REPORTED],
            data_rate: words[DATA_RATE],
            address0_counter: words[ADDRESS0_COUNTER],
            header_version: words[HEADER_VERSION],
            num_rows: words[NUM_ROWS],
            sync_box_number: words[SYNC_BOX_NUMBER],
            run_id: words[RUN_ID],
            user_word: words[USER_WORD],
        }
    }

    /// Readout cards present (status bits 10–13 for RC1–RC4).
    pub fn cards_present(&self) -> Vec<usize> {
        (0..MAX_RC).filter(|i| self.status & (1 << (10 + i)) != 0).map(|i| i + 1).collect()
    }

    /// Columns reported per card (status bits 16–19; 0 means 8, pre-v5 firmware).
    pub fn num_cols_reported(&self) -> usize {
        match ((self.status >> 16) & 0xf) as usize {
            0 => COLS_PER_RC,
            n => n,
        }
    }

    /// Status bit 0: last frame of an acquisition.
    pub fn last_frame(&self) -> bool {
        self.status & 1 != 0
    }

    /// Status bit 1: acquisition stopped.
    pub fn stopped(&self) -> bool {
        self.status & 2 != 0
    }
}

/// One signal packed into a data word.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BitField {
    pub name: &'static str,
    pub start: u32,
    pub count: u32,
    pub scale: f64,
    pub signed: bool,
}

impl BitField {
    const fn signed(name: &'static str, start: u32, count: u32, scale: f64) -> Self {
        BitField { name, start, count, scale, signed: true }
    }

    const fn unsigned(name: &'static str, start: u32, count: u32) -> Self {
        BitField { name, start, count, scale: 1.0, signed: false }
    }

    /// The field's integer value in a word.
    pub fn extract(&self, word: i32) -> i64 {
        if self.signed {
            // Shift the field to the top, then arithmetic-shift down: sign-extends.
            let left = 32 - self.count - self.start;
            (i64::from(word) << (32 + left)) >> (64 - self.count)
        } else {
            (i64::from(word as u32) >> self.start) & ((1i64 << self.count) - 1)
        }
    }

    /// The field's scaled value in a word.
    pub fn value(&self, word: i32) -> f64 {
        self.extract(word) as f64 * self.scale
    }

    /// Packs an integer into this field of a word (other bits kept).
    pub fn insert(&self, word: i32, value: i64) -> i32 {
        let mask = if self.count == 32 { u32::MAX } else { ((1u32 << self.count) - 1) << self.start };
        let bits = ((value as u32) << self.start) & mask;
        ((word as u32 & !mask) | bits) as i32
    }
}

/// The bit fields of a data mode; the first is the default signal.
pub fn data_mode_fields(mode: i64) -> Option<&'static [BitField]> {
    const M0: [BitField; 1] = [BitField::signed("error", 0, 32, 1.0)];
    const M1: [BitField; 1] = [BitField::signed("fb", 0, 32, 1.0 / 4096.0)];
    const M2: [BitField; 1] = [BitField::signed("fb_filt", 0, 32, 1.0)];
    const M4: [BitField; 2] = [BitField::signed("fb", 14, 18, 1.0), BitField::signed("error", 0, 14, 1.0)];
    const M5: [BitField; 2] = [BitField::signed("fb", 8, 24, 1.0 / 16.0), BitField::signed("fj", 0, 8, 1.0)];
    const M9: [BitField; 2] = [BitField::signed("fb_filt", 8, 24, 2.0), BitField::signed("fj", 0, 8, 1.0)];
    const M10: [BitField; 2] = [BitField::signed("fb_filt", 7, 25, 8.0), BitField::signed("fj", 0, 7, 1.0)];
    const M11: [BitField; 2] = [BitField::unsigned("row", 3, 7), BitField::unsigned("col", 0, 3)];
    const M12: [BitField; 1] = [BitField::signed("raw", 0, 32, 1.0)];
    Some(match mode {
        0 => &M0,
        1 => &M1,
        2 => &M2,
        4 => &M4,
        5 => &M5,
        9 => &M9,
        10 => &M10,
        11 => &M11,
        12 => &M12,
        _ => return None,
    })
}

/// Modes whose data are 50 MHz raw samples rather than one word per detector.
pub fn is_raw_mode(mode: i64) -> bool {
    mode == 12 || mode == 3
}

/// The frame layout shared by every frame of a file.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    pub cards: Vec<usize>,
    pub rows: usize,
    pub cols: usize,
    /// Data mode per card, in `cards` order.
    pub data_modes: Vec<i64>,
}

impl Layout {
    pub fn data_words(&self) -> usize {
        self.rows * self.cols * self.cards.len()
    }

    pub fn frame_words(&self) -> usize {
        HEADER_WORDS + self.data_words() + 1
    }

    pub fn channel_count(&self) -> usize {
        self.data_words()
    }

    /// Word offset (within the data block) and card index of channel `index`, channels
    /// being ordered row-major over (row, column across cards).
    pub fn position(&self, index: usize) -> (usize, usize) {
        let width = self.cols * self.cards.len();
        let (row, col) = (index / width, index % width);
        (row * width + col, col / self.cols)
    }

    /// Names of every channel, `m{mce}r{row:02}c{col:02}`, in channel order.
    pub fn channel_names(&self, mce: usize) -> Vec<String> {
        let mut names = Vec::with_capacity(self.channel_count());
        for row in 0..self.rows {
            for &card in &self.cards {
                for col in 0..self.cols {
                    names.push(format!("m{mce}r{row:02}c{:02}", col + COLS_PER_RC * (card - 1)));
                }
            }
        }
        names
    }

    /// Status word announcing this layout (cards present and columns reported).
    pub fn status_word(&self) -> u32 {
        let cards: u32 = self.cards.iter().map(|c| 1u32 << (9 + c)).sum();
        let cols = if self.cols == COLS_PER_RC { 0 } else { self.cols as u32 };
        cards | (cols << 16)
    }
}

/// Frames that were not decoded, and why.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct BadFrames {
    /// Frame indices whose XOR checksum is not zero.
    pub checksum: Vec<usize>,
    /// (frame index, expected counter, found counter) where the counter jumped.
    pub counter_gaps: Vec<(usize, u32, u32)>,
    /// Bytes of an incomplete last frame.
    pub truncated_tail_bytes: usize,
}

impl BadFrames {
    pub fn is_clean(&self) -> bool {
        self.checksum.is_empty() && self.counter_gaps.is_empty() && self.truncated_tail_bytes == 0
    }

    /// Frames missing between the counter gaps.
    pub fn dropped(&self) -> u64 {
        self.counter_gaps.iter().map(|&(_, expected, found)| u64::from(found.wrapping_sub(expected))).sum()
    }
}

/// A memory-mapped flat file.
pub struct FlatFile {
    pub path: PathBuf,
    map: Mmap,
    pub layout: Layout,
    pub first_header: FrameHeader,
}

impl FlatFile {
    /// Opens a flat file; the layout comes from its first header (cards, rows, columns)
    /// and the runfile (data modes; mode 0 assumed for a card the runfile lacks is an error).
    pub fn open(path: &Path, runfile: &Runfile) -> Result<FlatFile> {
        let file = File::open(path).map_err(|e| Error::reading(path, e))?;
        // SAFETY: the file is opened read-only; like every reader of a growing acquisition
        // file we accept that another process appending to it changes what we see.
        let map = unsafe { Mmap::map(&file) }.map_err(|e| Error::reading(path, e))?;
        if map.len() < HEADER_WORDS * 4 {
            return Err(Error::input(
                Location::file(path),
                format!("{} bytes: shorter than one frame header", map.len()),
            ));
        }
        let words: Vec<i32> = (0..HEADER_WORDS).map(|i| read_word(&map, i)).collect();
        let first_header = FrameHeader::from_words(&words);
        let cards = first_header.cards_present();
        if cards.is_empty() {
            return Err(Error::input(Location::file(path), "first frame header reports no readout card"));
        }
        let rows =
            usize::try_from(first_header.num_rows_reported).ok().filter(|&r| r > 0 && r <= 64).ok_or_else(|| {
                Error::input(
                    Location::file(path),
                    format!("implausible num_rows_reported {}", first_header.num_rows_reported),
                )
            })?;
        let data_modes = cards.iter().map(|&rc| runfile.data_mode(rc)).collect::<Result<Vec<_>>>()?;
        for (&rc, &mode) in cards.iter().zip(&data_modes) {
            if data_mode_fields(mode).is_none() {
                return Err(Error::input(
                    Location::file(&runfile.source).at_column(format!("rc{rc} data_mode")),
                    format!("data mode {mode} is not supported (supported: 0, 1, 2, 4, 5, 9, 10, 11, 12)"),
                ));
            }
        }
        let cols = first_header.num_cols_reported();
        if cols > COLS_PER_RC {
            return Err(Error::input(
                Location::file(path),
                format!("first frame header reports {cols} columns per card: a readout card has {COLS_PER_RC}"),
            ));
        }
        let layout = Layout { cards, rows, cols, data_modes };
        Ok(FlatFile { path: path.to_path_buf(), map, layout, first_header })
    }

    pub fn frame_bytes(&self) -> usize {
        self.layout.frame_words() * 4
    }

    /// Complete frames in the file.
    pub fn frame_count(&self) -> usize {
        self.map.len() / self.frame_bytes()
    }

    /// The words of frame `index`.
    pub fn frame(&self, index: usize) -> impl Iterator<Item = i32> + '_ {
        let start = index * self.layout.frame_words();
        (start..start + self.layout.frame_words()).map(move |i| read_word(&self.map, i))
    }

    pub fn header(&self, index: usize) -> FrameHeader {
        let words: Vec<i32> = self.frame(index).take(HEADER_WORDS).collect();
        FrameHeader::from_words(&words)
    }

    /// Checks every frame: checksum, counter continuity, truncated tail. Returns the
    /// indices of good frames with their counters, and the bad ones.
    pub fn scan(&self) -> (Vec<(usize, u32)>, BadFrames) {
        let mut bad = BadFrames { truncated_tail_bytes: self.map.len() % self.frame_bytes(), ..Default::default() };
        let mut good = Vec::with_capacity(self.frame_count());
        let mut expected: Option<u32> = None;
        let frame_bytes = self.frame_bytes();
        let checksums: Vec<u32> = {
            use rayon::prelude::*;
            self.map[..self.frame_count() * frame_bytes]
                .par_chunks(frame_bytes)
                .map(|frame| {
                    frame.chunks_exact(4).fold(0u32, |acc, w| acc ^ u32::from_le_bytes([w[0], w[1], w[2], w[3]]))
                })
                .collect()
        };
        for (index, &checksum) in checksums.iter().enumerate() {
            if checksum != 0 {
                // Its counter cannot be trusted, but it occupied one counter value.
                bad.checksum.push(index);
                expected = expected.map(|e| e.wrapping_add(1));
                continue;
            }
            let counter = self.header(index).frame_counter;
            if let Some(e) = expected.filter(|&e| e != counter) {
                bad.counter_gaps.push((index, e, counter));
            }
            expected = Some(counter.wrapping_add(1));
            good.push((index, counter));
        }
        (good, bad)
    }

    /// SHA-256 of the whole file (hex), for provenance.
    pub fn sha256(&self) -> String {
        use sha2::{Digest, Sha256};
        Sha256::digest(&self.map[..]).iter().map(|b| format!("{b:02x}")).collect()
    }

    /// Per channel: its word offset in the data block and its card's default field.
    pub fn decoders(&self) -> Vec<(usize, BitField)> {
        (0..self.layout.channel_count())
            .map(|channel| {
                let (offset, card) = self.layout.position(channel);
                (offset, data_mode_fields(self.layout.data_modes[card]).expect("checked at open")[0])
            })
            .collect()
    }

    /// The data block of frame `index`, decoded from little-endian bytes.
    pub fn data_words(&self, index: usize) -> Vec<i32> {
        let start = (index * self.layout.frame_words() + HEADER_WORDS) * 4;
        self.map[start..start + self.layout.data_words() * 4]
            .chunks_exact(4)
            .map(|b| i32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect()
    }

    /// Word `offset` of frame `index`'s data block.
    pub fn data_word(&self, index: usize, offset: usize) -> i32 {
        read_word(&self.map, index * self.layout.frame_words() + HEADER_WORDS + offset)
    }

    /// Decodes channel `channel` of frame `index` with its card's default field.
    pub fn value(&self, index: usize, channel: usize) -> f64 {
        let (offset, card) = self.layout.position(channel);
        let field = data_mode_fields(self.layout.data_modes[card]).expect("checked at open")[0];
        field.value(read_word(&self.map, index * self.layout.frame_words() + HEADER_WORDS + offset))
    }

    /// Full-scale (lowest, highest) values of channel `channel`'s default field.
    pub fn full_scale(&self, channel: usize) -> (f64, f64) {
        let (_, card) = self.layout.position(channel);
        let field = data_mode_fields(self.layout.data_modes[card]).expect("checked at open")[0];
        let (lo, hi) = if field.signed {
            (-(1i64 << (field.count - 1)), (1i64 << (field.count - 1)) - 1)
        } else {
            (0, (1i64 << field.count) - 1)
        };
        (lo as f64 * field.scale, hi as f64 * field.scale)
    }

    /// Decodes a named field (e.g. `fj`) of channel `channel` in frame `index`, if its
    /// card's mode has that field.
    pub fn field_value(&self, index: usize, channel: usize, name: &str) -> Option<f64> {
        let (offset, card) = self.layout.position(channel);
        let field = data_mode_fields(self.layout.data_modes[card])?.iter().find(|f| f.name == name)?;
        Some(field.value(read_word(&self.map, index * self.layout.frame_words() + HEADER_WORDS + offset)))
    }
}

fn read_word(map: &[u8], index: usize) -> i32 {
    let b = &map[index * 4..index * 4 + 4];
    i32::from_le_bytes([b[0], b[1], b[2], b[3]])
}

/// Writes flat files frame by frame (the synthetic instrument and round-trip tests).
pub struct FlatWriter<W: std::io::Write> {
    out: W,
    layout: Layout,
    row_len: i32,
    data_rate: i32,
    num_rows: i32,
}

impl<W: std::io::Write> FlatWriter<W> {
    pub fn new(out: W, layout: Layout, num_rows: i32, row_len: i32, data_rate: i32) -> Self {
        FlatWriter { out, layout, row_len, data_rate, num_rows }
    }

    /// Encodes physical values (default field, per channel in channel order) into words.
    pub fn encode(&self, values: &[f64]) -> Vec<i32> {
        let mut words = vec![0i32; self.layout.data_words()];
        for (channel, value) in values.iter().enumerate() {
            let (offset, card) = self.layout.position(channel);
            let field = data_mode_fields(self.layout.data_modes[card]).expect("supported mode")[0];
            let integer = (value / field.scale).round() as i64;
            words[offset] = field.insert(words[offset], integer);
        }
        words
    }

    /// Writes one frame of already encoded data words with its header and checksum.
    pub fn write_frame(&mut self, frame_counter: u32, sync_box_number: i32, data: &[i32]) -> std::io::Result<()> {
        let mut words = vec![0i32; self.layout.frame_words()];
        words[header::STATUS] = self.layout.status_word() as i32;
        words[header::FRAME_COUNTER] = frame_counter as i32;
        words[header::ROW_LEN] = self.row_len;
        words[header::NUM_ROWS_REPORTED] = self.layout.rows as i32;
        words[header::DATA_RATE] = self.data_rate;
        words[header::HEADER_VERSION] = 6;
        words[header::NUM_ROWS] = self.num_rows;
        words[header::SYNC_BOX_NUMBER] = sync_box_number;
        words[HEADER_WORDS..HEADER_WORDS + data.len()].copy_from_slice(data);
        let last = words.len() - 1;
        words[last] = words[..last].iter().fold(0, |acc, w| acc ^ w);
        let bytes: Vec<u8> = words.iter().flat_map(|w| w.to_le_bytes()).collect();
        self.out.write_all(&bytes)
    }

    pub fn into_inner(self) -> W {
        self.out
    }
}
