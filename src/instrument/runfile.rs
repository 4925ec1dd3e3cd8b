//! MCE runfiles: the `.run` text file MAS writes beside every flat file.
//!
//! Structure: blocks `<NAME>` … `</NAME>`; inside, lines `<KEY> value…`. The `HEADER`
//! block holds the readback of every card parameter as `<RB card param> values…`
//! (zero-padded decimals, negatives like `-0000020`); `FRAMEACQ` holds acquisition facts
//! (`<RC>`, `<DATA_FRAMECOUNT>`, `<CTIME>`, `<HOSTNAME>`, …). Lines starting with `#`
//! are comments.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::error::{Error, Location, Result};

/// A parsed runfile.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Runfile {
    pub source: PathBuf,
    /// Block name → key → raw value text.
    blocks: BTreeMap<String, BTreeMap<String, String>>,
    /// `(card, param)` → integer values of the `RB` readbacks.
    readbacks: BTreeMap<(String, String), Vec<i64>>,
}

impl Runfile {
    pub fn read(path: &Path) -> Result<Runfile> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::reading(path, e))?;
        Runfile::parse(path, &text)
    }

    /// The runfile of the flat file `data`: `given`, else the one MCE writes beside it.
    /// The data file is looked for first: a missing `mce2.dat` must be reported as
    /// itself, not as the `mce2.dat.run` that is missing with it.
    pub fn for_flat_file(data: &Path, given: Option<&Path>) -> Result<Runfile> {
        std::fs::metadata(data).map_err(|e| Error::reading(data, e))?;
        Runfile::read(&given.map_or_else(|| runfile_beside(data), Path::to_path_buf))
    }

    pub fn parse(source: &Path, text: &str) -> Result<Runfile> {
        let mut runfile = Runfile { source: source.to_path_buf(), ..Default::default() };
        let mut block: Option<(String, BTreeMap<String, String>)> = None;
        for (index, raw_line) in text.lines().enumerate() {
            let line_no = index as u64 + 1;
            let at = |message: String| Error::input(Location::file(source).at_line(line_no), message);
            let line = raw_line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let Some(rest) = line.strip_prefix('<') else {
                return Err(at(format!("expected a <TAG> line, found {line:?}")));
            };
            let Some(close) = rest.find('>') else {
                return Err(at(format!("unterminated tag in {line:?}")));
            };
            let (key, value) = (rest[..close].trim(), rest[close + 1..].trim());
            if key.is_empty() {
                return Err(at("empty tag".into()));
            }
            if let Some(name) = key.strip_prefix('/') {
                match block.take() {
                    Some((open, entries)) if open == name => {
                        if !value.is_empty() {
                            return Err(at(format!("closing tag </{name}> carries data")));
                        }
                        runfile.blocks.insert(open, entries);
                    }
                    Some((open, _)) => return Err(at(format!("</{name}> closes block <{open}>"))),
                    None => return Err(at(format!("</{name}> without an open block"))),
                }
                continue;
            }
            match block.as_mut() {
                None if value.is_empty() => {
                    if runfile.blocks.contains_key(key) {
                        return Err(at(format!("duplicate block <{key}>")));
                    }
                    block = Some((key.to_string(), BTreeMap::new()));
                }
                None => return Err(at(format!("<{key}> outside of any block"))),
                Some((name, entries)) => {
                    if name == "HEADER" {
                        if let Some(spec) = key.strip_prefix("RB ") {
                            let mut parts = spec.split_whitespace();
                            let (Some(card), Some(param), None) = (parts.next(), parts.next(), parts.next()) else {
                                return Err(at(format!("expected <RB card param>, found <{key}>")));
                            };
                            let values = value
                                .split_whitespace()
                                .map(|v| v.parse::<i64>())
                                .collect::<std::result::Result<Vec<_>, _>>()
                                .map_err(|_| at(format!("<{key}>: expected integers, found {value:?}")))?;
                            runfile.readbacks.insert((card.to_string(), param.to_string()), values);
                        }
                    }
                    entries.insert(key.to_string(), value.to_string());
                }
            }
        }
        if let Some((open, _)) = block {
            return Err(Error::input(Location::file(source), format!("block <{open}> is never closed")));
        }
        Ok(runfile)
    }

    /// The integer values of `<RB card param>`.
    pub fn rb(&self, card: &str, param: &str) -> Option<&[i64]> {
        self.readbacks.get(&(card.to_string(), param.to_string())).map(Vec::as_slice)
    }

    /// The first value of `<RB card param>`.
    pub fn rb_value(&self, card: &str, param: &str) -> Option<i64> {
        self.rb(card, param).and_then(|v| v.first().copied())
    }

    /// A required single readback, with an error naming the runfile and the key.
    pub fn require_rb(&self, card: &str, param: &str) -> Result<i64> {
        self.rb_value(card, param).ok_or_else(|| {
            Error::input(Location::file(&self.source), format!("missing <RB {card} {param}> in the HEADER block"))
        })
    }

    /// Raw text of a key in a block.
    pub fn item(&self, block: &str, key: &str) -> Option<&str> {
        self.blocks.get(block).and_then(|b| b.get(key)).map(String::as_str)
    }

    /// A `FRAMEACQ` value parsed as `T`.
    pub fn frameacq<T: std::str::FromStr>(&self, key: &str) -> Option<T> {
        self.item("FRAMEACQ", key).and_then(|v| v.trim().parse().ok())
    }

    /// Readout cards listed in `FRAMEACQ <RC>`.
    pub fn readout_cards(&self) -> Vec<usize> {
        self.item("FRAMEACQ", "RC")
            .map_or_else(Vec::new, |v| v.split_whitespace().filter_map(|c| c.parse().ok()).collect())
    }

    /// Detector sample rate: 50 MHz / (num_rows × row_len × data_rate).
    pub fn sample_rate(&self) -> Result<f64> {
        let rows = self.require_rb("cc", "num_rows")?;
        let row_len = self.require_rb("cc", "row_len")?;
        let data_rate = self.require_rb("cc", "data_rate")?;
        // Each within what an MCE register holds (and the product computed in f64), so a
        // corrupt runfile cannot overflow it into a zero or infinite rate.
        let register = 1..=1_000_000;
        if !(register.contains(&rows) && register.contains(&row_len) && register.contains(&data_rate)) {
            return Err(Error::input(
                Location::file(&self.source),
                format!("num_rows {rows}, row_len {row_len} and data_rate {data_rate} must lie in 1 .. 1000000"),
            ));
        }
        Ok(crate::instrument::mce::MCE_CLOCK_HZ / (rows as f64 * row_len as f64 * data_rate as f64))
    }

    /// Data mode of readout card `rc` (1..4).
    pub fn data_mode(&self, rc: usize) -> Result<i64> {
        self.require_rb(&format!("rc{rc}"), "data_mode")
    }
}

/// The runfile MCE writes beside a flat file: `FILE.run`.
pub fn runfile_beside(path: &Path) -> PathBuf {
    let mut p = path.as_os_str().to_owned();
    p.push(".run");
    PathBuf::from(p)
}
