//! FITS images (the astronomers' format) of the beam maps: a primary image of the map
//! values and IMAGE extensions (their σ as 64-bit floats, a byte mask), with a linear
//! world coordinate system in metres in the mapper frame.
//!
//! Written here because no permissively licensed pure-Rust FITS writer exists (cfitsio
//! bindings need a system library); the format is small: 80-character header cards in
//! 2880-byte blocks, big-endian data padded to a block. Tests read the files back with
//! the independent `fitsrs` reader.

use std::path::Path;

use crate::csvio::write_atomically;
use crate::error::Result;

const BLOCK: usize = 2880;

/// A header card value.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    Bool(bool),
    Int(i64),
    Float(f64),
    Text(String),
}

/// One header card: keyword, value and comment.
#[derive(Debug, Clone, PartialEq)]
pub struct Card {
    pub keyword: String,
    pub value: Value,
    pub comment: String,
}

impl Card {
    pub fn new(keyword: &str, value: Value, comment: &str) -> Card {
        Card { keyword: keyword.to_string(), value, comment: comment.to_string() }
    }

    /// The card as 80 ASCII characters (fixed format).
    fn render(&self) -> String {
        let value = match &self.value {
            Value::Bool(b) => format!("{:>20}", if *b { "T" } else { "F" }),
            Value::Int(i) => format!("{i:>20}"),
            Value::Float(f) if f.is_finite() => format!("{:>20}", format!("{f:.14E}")),
            Value::Float(_) => format!("{:>20}", "'NaN'"),
            Value::Text(s) => {
                // A card holds at most 68 characters between the quotes; longer text is cut
                // (never the closing quote, which would corrupt the header).
                let mut escaped = String::new();
                for c in s.chars().filter(char::is_ascii) {
                    let piece = if c == '\'' { "''".to_string() } else { c.to_string() };
                    if escaped.len() + piece.len() > 68 {
                        break;
                    }
                    escaped.push_str(&piece);
                }
                format!("'{escaped:<8}'")
            }
        };
        let mut card = format!("{:<8}= {value}", self.keyword);
        if !self.comment.is_empty() {
            card.push_str(" / ");
            card.push_str(&self.comment);
        }
        let mut card: String = card.chars().filter(char::is_ascii).take(80).collect();
        while card.len() < 80 {
            card.push(' ');
        }
        card
    }
}

/// An image's pixels: 64-bit floats (`BITPIX = -64`) or unsigned bytes (`BITPIX = 8`,
/// for masks).
#[derive(Debug, Clone, PartialEq)]
pub enum Pixels {
    F64(Vec<f64>),
    U8(Vec<u8>),
}

impl Pixels {
    fn bitpix(&self) -> (i64, &'static str) {
        match self {
            Pixels::F64(_) => (-64, "IEEE double precision"),
            Pixels::U8(_) => (8, "unsigned bytes"),
        }
    }
}

/// A 2-D image: `width × height` values, row-major, row 0 first (FITS row 1 = bottom).
#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    pub width: usize,
    pub height: usize,
    pub data: Pixels,
    /// Extra cards after the mandatory ones (WCS, units, provenance).
    pub cards: Vec<Card>,
}

fn header_bytes(cards: &[Card]) -> Vec<u8> {
    let mut text: String = cards.iter().map(Card::render).collect();
    text.push_str(&format!("{:<80}", "END"));
    while !text.len().is_multiple_of(BLOCK) {
        text.push(' ');
    }
    text.into_bytes()
}

fn data_bytes(data: &Pixels) -> Vec<u8> {
    let mut bytes: Vec<u8> = match data {
        Pixels::F64(values) => values.iter().flat_map(|v| v.to_be_bytes()).collect(),
        Pixels::U8(values) => values.clone(),
    };
    bytes.resize(bytes.len().div_ceil(BLOCK) * BLOCK, 0);
    bytes
}

/// Writes a primary image and IMAGE extensions `(EXTNAME, image)`.
pub fn write_fits(path: &Path, primary: &Image, extensions: &[(&str, &Image)]) -> Result<()> {
    let bytes = fits_bytes(primary, extensions);
    write_atomically(path, |out| out.write_all(&bytes))
}

/// The bytes of a FITS file of a primary image and IMAGE extensions `(EXTNAME, image)`.
pub fn fits_bytes(primary: &Image, extensions: &[(&str, &Image)]) -> Vec<u8> {
    let axes = |image: &Image| {
        let (bitpix, kind) = image.data.bitpix();
        vec![
            Card::new("BITPIX", Value::Int(bitpix), kind),
            Card::new("NAXIS", Value::Int(2), ""),
            Card::new("NAXIS1", Value::Int(image.width as i64), "columns (x)"),
            Card::new("NAXIS2", Value::Int(image.height as i64), "rows (y)"),
        ]
    };
    let mut bytes = Vec::new();
    let mut cards = vec![Card::new("SIMPLE", Value::Bool(true), "FITS standard")];
    cards.extend(axes(primary));
    cards.push(Card::new("EXTEND", Value::Bool(!extensions.is_empty()), ""));
    cards.extend(primary.cards.iter().cloned());
    bytes.extend(header_bytes(&cards));
    bytes.extend(data_bytes(&primary.data));
    for (name, image) in extensions {
        let mut cards = vec![Card::new("XTENSION", Value::Text("IMAGE".into()), "image extension")];
        cards.extend(axes(image));
        cards.push(Card::new("PCOUNT", Value::Int(0), ""));
        cards.push(Card::new("GCOUNT", Value::Int(1), ""));
        cards.push(Card::new("EXTNAME", Value::Text((*name).to_string()), ""));
        cards.extend(image.cards.iter().cloned());
        bytes.extend(header_bytes(&cards));
        bytes.extend(data_bytes(&image.data));
    }
    bytes
}

/// Linear WCS cards for an image whose pixel (col, row) centre is at
/// (x0 + col·dx, y0 + row·dy) metres.
pub fn linear_wcs(x0: f64, y0: f64, dx: f64, dy: f64) -> Vec<Card> {
    vec![
        Card::new("CTYPE1", Value::Text("X".into()), "mapper frame x, toward SE"),
        Card::new("CUNIT1", Value::Text("m".into()), ""),
        Card::new("CRPIX1", Value::Float(1.0), ""),
        Card::new("CRVAL1", Value::Float(x0), "x of the first column (m)"),
        Card::new("CDELT1", Value::Float(dx), "column spacing (m)"),
        Card::new("CTYPE2", Value::Text("Y".into()), "mapper frame y, toward N"),
        Card::new("CUNIT2", Value::Text("m".into()), ""),
        Card::new("CRPIX2", Value::Float(1.0), ""),
        Card::new("CRVAL2", Value::Float(y0), "y of the first row (m)"),
        Card::new("CDELT2", Value::Float(dy), "row spacing (m)"),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn long_text_values_are_cut_inside_their_quotes() {
        let long = format!("/data/{}/K1_snake_25x25_tie", "night".repeat(20));
        let card = Card::new("RUNID", Value::Text(long.clone()), "run directory name").render();
        assert_eq!(card.len(), 80);
        // FITS 4.2.1: the string starts in column 11 and its closing quote is at most column 80.
        assert_eq!(&card[..11], "RUNID   = '");
        let value = &card[11..];
        let close = value.rfind('\'').expect("closing quote");
        assert_eq!(&value[..close], &long[..68]);
        // A quote inside is doubled and never split from its twin.
        let quoted = Card::new("OBSERVER", Value::Text(format!("{}O'Brien", "x".repeat(66))), "").render();
        assert!(quoted.trim_end().ends_with("xO'"), "{quoted}");
    }
}
