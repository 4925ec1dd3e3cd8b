//! Spectral bands: groups of TIME's spectral channels mapped on their own beside the
//! co-add of all of them, so a beam's size can be followed across the band (a beam
//! limited by diffraction grows with wavelength).

use crate::beam::Band;
use crate::error::{Error, Result};
use crate::instrument::channels::{nominal_frequency_hz, SPECTRAL_CHANNELS};

/// How the selected spectral channels are grouped into bands.
#[derive(Debug, Clone, PartialEq)]
pub enum SpecBinning {
    /// `n` contiguous bands with as equal a number of spectral channels as they divide.
    Equal(usize),
    /// Explicit groups of spectral indices, one band each, in the order given.
    Groups(Vec<Vec<u32>>),
}

/// One band of the reduction: which spectral channels it co-adds, and where it lies.
#[derive(Debug, Clone, PartialEq)]
pub struct SpectralBand {
    pub band: Band,
    pub specs: Vec<u32>,
}

impl std::fmt::Display for SpecBinning {
    /// How provenance records the binning: `4 equal bands`, `groups 0,1,2 / 3,4`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SpecBinning::Equal(n) => write!(f, "{n} equal bands"),
            SpecBinning::Groups(groups) => {
                let groups: Vec<String> =
                    groups.iter().map(|g| g.iter().map(u32::to_string).collect::<Vec<_>>().join(",")).collect();
                write!(f, "groups {}", groups.join(" / "))
            }
        }
    }
}

impl SpecBinning {
    /// What is wrong with the binning itself (before any channel is known), if anything.
    pub fn problem(&self) -> Option<String> {
        match self {
            SpecBinning::Equal(n) if *n == 0 || *n > SPECTRAL_CHANNELS as usize => {
                Some(format!("asks for {n} bands: 1 to {SPECTRAL_CHANNELS} (one per spectral channel at most)"))
            }
            SpecBinning::Groups(groups) if groups.is_empty() => Some("lists no group".into()),
            SpecBinning::Groups(groups) => {
                let mut seen = std::collections::BTreeSet::new();
                groups.iter().enumerate().find_map(|(k, group)| {
                    if group.is_empty() {
                        return Some(format!("group {} is empty", k + 1));
                    }
                    group
                        .iter()
                        .find(|s| !seen.insert(**s))
                        .map(|s| format!("spectral channel {s} is in more than one group (group {} again)", k + 1))
                })
            }
            SpecBinning::Equal(_) => None,
        }
    }

    /// The bands over the spectral channels the reduction selected (`present`, any order,
    /// repeats allowed). Refuses more bands than channels and groups that hold none of them.
    pub fn resolve(&self, present: &[u32]) -> Result<Vec<SpectralBand>> {
        if let Some(problem) = self.problem() {
            return Err(Error::Rejected(format!("the spectral binning {problem}")));
        }
        let mut specs: Vec<u32> = present.to_vec();
        specs.sort_unstable();
        specs.dedup();
        let groups: Vec<Vec<u32>> = match self {
            SpecBinning::Equal(n) => {
                if *n > specs.len() {
                    return Err(Error::Rejected(format!(
                        "{n} spectral bands asked for, but the selected channels cover only {} spectral channels",
                        specs.len()
                    )));
                }
                // Band k takes channels [k·m/n, (k+1)·m/n): sizes differ by at most one.
                let m = specs.len();
                (0..*n).map(|k| specs[k * m / n..(k + 1) * m / n].to_vec()).collect()
            }
            SpecBinning::Groups(groups) => groups
                .iter()
                .enumerate()
                .map(|(k, group)| {
                    let kept: Vec<u32> = group.iter().copied().filter(|s| specs.binary_search(s).is_ok()).collect();
                    if kept.is_empty() {
                        return Err(Error::Rejected(format!(
                            "spectral group {} ({}) holds none of the selected channels' spectral indices",
                            k + 1,
                            group.iter().map(u32::to_string).collect::<Vec<_>>().join(",")
                        )));
                    }
                    Ok(kept)
                })
                .collect::<Result<_>>()?,
        };
        Ok(groups
            .into_iter()
            .enumerate()
            .map(|(k, specs)| {
                let hz = specs.iter().map(|&s| nominal_frequency_hz(s)).sum::<f64>() / specs.len() as f64;
                SpectralBand { band: Band { index: k as u32, frequency_ghz: hz / 1e9 }, specs }
            })
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equal_bands_split_the_present_channels_contiguously() {
        let present: Vec<u32> = (0..60).rev().chain(0..10).collect();
        let bands = SpecBinning::Equal(4).resolve(&present).unwrap();
        assert_eq!(bands.iter().map(|b| b.specs.len()).collect::<Vec<_>>(), [15, 15, 15, 15]);
        assert_eq!(bands[1].specs.first(), Some(&15));
        // Band 0 (channels 0–14) is centred on channel 7: 186 + 138·7/59 GHz.
        assert!((bands[0].band.frequency_ghz - (186.0 + 138.0 * 7.0 / 59.0)).abs() < 1e-9);
        let uneven = SpecBinning::Equal(3).resolve(&[0, 1, 2, 3, 4, 5, 6]).unwrap();
        assert_eq!(uneven.iter().map(|b| b.specs.clone()).collect::<Vec<_>>(), [vec![0, 1], vec![2, 3], vec![4, 5, 6]]);
    }

    #[test]
    fn impossible_binnings_are_refused_with_the_reason() {
        assert!(SpecBinning::Equal(5).resolve(&[1, 2, 3]).unwrap_err().to_string().contains("only 3"));
        assert!(SpecBinning::Equal(0).problem().is_some());
        assert!(SpecBinning::Groups(vec![vec![1, 2], vec![2]]).problem().unwrap().contains("more than one"));
        let err = SpecBinning::Groups(vec![vec![1], vec![40, 41]]).resolve(&[1, 2]).unwrap_err().to_string();
        assert!(err.contains("group 2 (40,41)"), "{err}");
    }
}
