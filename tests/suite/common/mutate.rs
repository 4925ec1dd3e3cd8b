//! Input mutations for the robustness suite: from one valid file, many broken ones —
//! bit flips, truncations, numbers replaced by NaN/±inf/1e308/−0/huge integers, rows
//! reordered, duplicated or dropped, empty and header-only files, binary words replaced by
//! extreme values. Every mutation is a pure function of (seed, original), so a failing case
//! is reproduced by its seed and description alone.

use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

/// One mutated input: what was done (for the failure message) and the bytes.
pub struct Mutant {
    pub description: String,
    pub bytes: Vec<u8>,
}

/// How a file is built, which decides the mutations that make sense for it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// Lines of text: CSV, TOML, runfiles, driver commands.
    Text,
    /// Binary: Parquet, MCE flat files, ZBF, netCDF, HDF5.
    Binary,
}

/// Values a number in a text file is replaced by: non-finite, extreme, signed zero,
/// integers past 32 and 64 bits, and plain nonsense.
const NUMBERS: [&str; 16] = [
    "NaN",
    "nan",
    "inf",
    "-inf",
    "1e308",
    "-1e308",
    "1e-300",
    "-0",
    "0",
    "-1",
    "4294967296",
    "18446744073709551616",
    "99999999999999999999999",
    "1e20",
    "0x10",
    "",
];

/// 4- and 8-byte patterns written over a binary file's words.
const WORDS: [&[u8]; 10] = [
    &[0xff, 0xff, 0xff, 0xff],
    &[0xff, 0xff, 0xff, 0x7f],
    &[0x00, 0x00, 0x00, 0x80],
    &[0x00, 0x00, 0x00, 0x00],
    &[0x01, 0x00, 0x00, 0x00],
    &[0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0xf8, 0x7f], // NaN
    &[0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0xf0, 0x7f], // +inf
    &[0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xef, 0x7f], // f64::MAX
    &[0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x80], // -0.0
    &[0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x7f], // i64::MAX
];

/// `count` mutants of `original` from `seed`, made one at a time (a large original is
/// never held many times over); for text, the fixed cases (empty, header only, no final
/// newline, CRLF) come first.
pub fn mutants(original: &[u8], shape: Shape, seed: u64, count: usize) -> impl Iterator<Item = Mutant> + '_ {
    let mut rng = SmallRng::seed_from_u64(seed);
    let mut fixed = Vec::new();
    if shape == Shape::Text {
        let text = String::from_utf8_lossy(original).into_owned();
        let first_line = text.lines().next().unwrap_or("").to_string();
        fixed.push(Mutant { description: "empty file".into(), bytes: Vec::new() });
        fixed.push(Mutant { description: "header only".into(), bytes: format!("{first_line}\n").into_bytes() });
        fixed.push(Mutant { description: "no final newline".into(), bytes: text.trim_end().as_bytes().to_vec() });
        fixed.push(Mutant { description: "CRLF line ends".into(), bytes: text.replace('\n', "\r\n").into_bytes() });
    }
    let random = std::iter::from_fn(move || {
        Some(match shape {
            Shape::Text => text_mutant(original, &mut rng),
            Shape::Binary => binary_mutant(original, &mut rng),
        })
    });
    fixed.into_iter().chain(random).take(count.max(1))
}

fn text_mutant(original: &[u8], rng: &mut SmallRng) -> Mutant {
    let text = String::from_utf8_lossy(original).into_owned();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    if lines.is_empty() {
        lines.push(String::new());
    }
    let pick = |rng: &mut SmallRng, n: usize| rng.random_range(0..n.max(1));
    let (description, bytes) = match rng.random_range(0..10) {
        0..=3 => {
            // The most telling mutation: a number replaced by one no reader should accept
            // blindly. Several at once, now and then.
            let mut text = text.clone();
            let mut what = Vec::new();
            for _ in 0..if rng.random_bool(0.2) { 3 } else { 1 } {
                let tokens = number_tokens(&text);
                if tokens.is_empty() {
                    break;
                }
                let (start, end) = tokens[pick(rng, tokens.len())];
                let value = NUMBERS[pick(rng, NUMBERS.len())];
                what.push(format!("{:?} → {value:?} at byte {start}", &text[start..end]));
                text.replace_range(start..end, value);
            }
            (format!("number {}", what.join(", ")), text.into_bytes())
        }
        4 => {
            let i = pick(rng, lines.len());
            let line = lines[i].clone();
            lines.insert(i, line);
            (format!("line {} duplicated", i + 1), join(&lines))
        }
        5 => {
            let (i, j) = (pick(rng, lines.len()), pick(rng, lines.len()));
            lines.swap(i, j);
            (format!("lines {} and {} swapped", i + 1, j + 1), join(&lines))
        }
        6 => {
            let i = pick(rng, lines.len());
            lines.remove(i);
            (format!("line {} removed", i + 1), join(&lines))
        }
        7 => {
            let at = pick(rng, original.len());
            (format!("truncated at byte {at}"), original[..at].to_vec())
        }
        8 => {
            // A field dropped or doubled: rows of the wrong width.
            let i = pick(rng, lines.len());
            let mut fields: Vec<String> = lines[i].split(',').map(str::to_string).collect();
            let k = pick(rng, fields.len());
            let description = if rng.random_bool(0.5) && fields.len() > 1 {
                fields.remove(k);
                format!("field {} of line {} removed", k + 1, i + 1)
            } else {
                let field = fields[k].clone();
                fields.insert(k, field);
                format!("field {} of line {} doubled", k + 1, i + 1)
            };
            lines[i] = fields.join(",");
            (description, join(&lines))
        }
        _ => {
            let mut bytes = original.to_vec();
            let at = pick(rng, bytes.len());
            if bytes.is_empty() {
                bytes.push(0);
            } else {
                bytes[at] ^= 1 << rng.random_range(0..8);
            }
            (format!("bit flipped at byte {at}"), bytes)
        }
    };
    Mutant { description, bytes }
}

fn binary_mutant(original: &[u8], rng: &mut SmallRng) -> Mutant {
    let mut bytes = original.to_vec();
    let n = bytes.len().max(1);
    let (description, bytes) = match rng.random_range(0..6) {
        0 | 1 => {
            let flips = if rng.random_bool(0.3) { 8 } else { 1 };
            let tail = rng.random_bool(0.3);
            let mut at = Vec::new();
            for _ in 0..flips {
                let i = if tail { n - rng.random_range(1..=n.min(2048)) } else { rng.random_range(0..n) };
                if let Some(b) = bytes.get_mut(i) {
                    *b ^= 1 << rng.random_range(0..8);
                    at.push(i);
                }
            }
            (format!("bits flipped at bytes {at:?}"), bytes)
        }
        2 => {
            // Sizes and offsets live in headers (MCE, ZBF, netCDF, HDF5) and footers
            // (Parquet): aim most word writes at either end.
            let word = WORDS[rng.random_range(0..WORDS.len())];
            let at = match rng.random_range(0..4) {
                0 | 1 => rng.random_range(0..n.min(256)),
                2 => n - rng.random_range(1..=n.min(1024)),
                _ => rng.random_range(0..n),
            } & !3;
            for (k, &b) in word.iter().enumerate() {
                if let Some(slot) = bytes.get_mut(at + k) {
                    *slot = b;
                }
            }
            (format!("word {word:02x?} written at byte {at}"), bytes)
        }
        3 => {
            let at = rng.random_range(0..n);
            bytes.truncate(at);
            (format!("truncated at byte {at}"), bytes)
        }
        4 => {
            let (at, len) = (rng.random_range(0..n), rng.random_range(1..=64));
            let end = (at + len).min(bytes.len());
            bytes[at.min(end)..end].fill(0);
            (format!("bytes {at}..{end} zeroed"), bytes)
        }
        _ => {
            let (at, len) = (rng.random_range(0..n), rng.random_range(1..=512));
            let end = (at + len).min(bytes.len());
            let chunk = bytes[at.min(end)..end].to_vec();
            bytes.splice(at.min(end)..at.min(end), chunk);
            (format!("bytes {at}..{end} duplicated in place"), bytes)
        }
    };
    Mutant { description, bytes }
}

fn join(lines: &[String]) -> Vec<u8> {
    let mut text = lines.join("\n");
    text.push('\n');
    text.into_bytes()
}

/// Byte ranges of the numbers in a text (digits with sign, point and exponent).
fn number_tokens(text: &str) -> Vec<(usize, usize)> {
    let bytes = text.as_bytes();
    let mut tokens = Vec::new();
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i].is_ascii_digit() {
            let mut start = i;
            if start > 0 && bytes[start - 1] == b'-' {
                start -= 1;
            }
            while i < bytes.len() && (bytes[i].is_ascii_digit() || b".eE+-".contains(&bytes[i])) {
                i += 1;
            }
            tokens.push((start, i));
        } else {
            i += 1;
        }
    }
    tokens
}

/// The number of cases per input, scaled by `HOTSPOT_MUTATIONS` (a multiplier, default 1):
/// `HOTSPOT_MUTATIONS=50 cargo test --release --test mutation` is the long sweep.
pub fn scaled(base: usize) -> usize {
    let factor: f64 = std::env::var("HOTSPOT_MUTATIONS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(if super::long_tests() { 10.0 } else { 1.0 });
    ((base as f64) * factor).round().max(1.0) as usize
}

/// The seed of the sweep, from `HOTSPOT_MUTATION_SEED` (default fixed, so `cargo test`
/// runs the same cases every time).
pub fn seed() -> u64 {
    std::env::var("HOTSPOT_MUTATION_SEED").ok().and_then(|v| v.parse().ok()).unwrap_or(0x5eed_2026)
}
