//! ArUco dictionaries as data: `data/aruco/DICT_4X4_1000.csv` (exported once from OpenCV,
//! provenance in `data/aruco/README.md`), the only place the marker bit patterns live.

use crate::csvio::CsvTable;
use crate::error::{Error, Location, Result};

/// The reference's dictionary, compiled in.
const DICT_4X4_1000: &str = include_str!("../../data/aruco/DICT_4X4_1000.csv");

/// A dictionary of square markers: `size` × `size` inner bits per marker.
#[derive(Debug, Clone, PartialEq)]
pub struct Dictionary {
    pub name: &'static str,
    pub size: usize,
    /// Per marker id, its bits row by row from the top-left as printed upright (true = white).
    pub markers: Vec<Vec<bool>>,
}

impl Dictionary {
    /// `DICT_4X4_1000`: 1000 markers of 4 × 4 bits.
    pub fn dict_4x4_1000() -> Dictionary {
        parse("DICT_4X4_1000", 4, DICT_4X4_1000).expect("the compiled-in dictionary is valid")
    }

    /// The bits of marker `id`, or an error naming the dictionary's range.
    pub fn marker(&self, id: u32) -> Result<&[bool]> {
        self.markers.get(id as usize).map(Vec::as_slice).ok_or_else(|| {
            Error::Rejected(format!("marker id {id} is not in {} (ids 0 to {})", self.name, self.markers.len() - 1))
        })
    }
}

fn parse(name: &'static str, size: usize, text: &str) -> Result<Dictionary> {
    let source = std::path::Path::new("data/aruco/DICT_4X4_1000.csv");
    let body: String = text.lines().filter(|l| !l.starts_with('#')).map(|l| format!("{l}\n")).collect();
    let table = CsvTable::parse(source, body.as_bytes())?;
    let (id, bits) = (table.column("id")?, table.column("bits")?);
    let mut markers = Vec::with_capacity(table.len());
    for (k, row) in table.rows().enumerate() {
        let expected: u32 = row.parse(id, "a marker id")?;
        let pattern = row.raw(bits);
        if expected as usize != k || pattern.len() != size * size || !pattern.bytes().all(|b| b == b'0' || b == b'1') {
            return Err(Error::input(Location::file(source), format!("row {} is not marker {k}", k + 1)));
        }
        markers.push(pattern.bytes().map(|b| b == b'1').collect());
    }
    Ok(Dictionary { name, size, markers })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_dictionary_holds_opencvs_first_markers() {
        let d = Dictionary::dict_4x4_1000();
        assert_eq!((d.markers.len(), d.size), (1000, 4));
        // OpenCV's marker 0 of DICT_4X4_1000 (generateImageMarker), row by row.
        let zero: Vec<bool> = "1011010100110010".bytes().map(|b| b == b'1').collect();
        assert_eq!(d.marker(0).unwrap(), zero.as_slice());
        assert!(d.marker(1000).unwrap_err().to_string().contains("ids 0 to 999"));
    }
}
