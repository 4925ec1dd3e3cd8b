//! What to move, and by how much: the alignment model (the prediction itself, with physical
//! degrees of freedom), its sensitivities from the project's own propagation and fit, and
//! the weighted least-squares solution from one or several reductions' fits, with its
//! errors, correlations, residuals and named degeneracies. `alignment.json` is owned here.

pub mod model;
pub mod sensitivity;
pub mod solve;

use std::path::{Path, PathBuf};

use crate::beam::results::{read_coadd_fits, FeedResult};
use crate::csvio::write_atomically;
use crate::error::{Error, Location, Result};
use crate::reduce::products::ReductionPaths;

pub use model::{Dof, Model};
pub use solve::Solution;

/// The name of the sensitivity cache kept beside a solution.
pub const SENSITIVITY_CACHE: &str = "sensitivities.json";

/// The co-add fits of each reduction directory, in order.
pub fn read_reductions(reduced: &[PathBuf]) -> Result<Vec<(PathBuf, Vec<FeedResult>)>> {
    reduced
        .iter()
        .map(|dir| {
            let fits = ReductionPaths::new(dir).fits();
            if !fits.is_file() {
                return Err(Error::input(
                    Location::file(&fits),
                    "no fits.csv here: reduce (or report) this directory first",
                ));
            }
            Ok((dir.clone(), read_coadd_fits(&fits)?))
        })
        .collect()
}

/// Solves `reductions` against `model`, the sensitivities cached in `cache` (a file).
pub fn solve_reductions(
    model: &Model,
    reductions: &[(PathBuf, Vec<FeedResult>)],
    cache: Option<&Path>,
) -> Result<Solution> {
    // Each model beam compared at its measurement's frequency: the co-add's effective
    // frequency as the reduction recorded it (the first reduction that has it).
    let frequencies: Vec<Option<f64>> = model
        .beams
        .iter()
        .map(|b| {
            reductions
                .iter()
                .flat_map(|(_, fits)| fits.iter())
                .filter(|r| r.band.is_none() && b.matches(r.feed, r.pol))
                .find_map(|r| r.predicted_freq_ghz)
        })
        .collect();
    let model = model.at_frequencies(&frequencies);
    let responses = sensitivity::responses(&model, cache)?;
    solve::solve(&model, &responses, reductions)
}

impl Solution {
    /// `alignment.json` (undefined numbers as `null`).
    pub fn write(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string_pretty(self).map_err(|e| Error::Runtime(e.to_string()))?;
        write_atomically(path, |w| w.write_all(text.as_bytes()))
    }

    pub fn read(path: &Path) -> Result<Solution> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::reading(path, e))?;
        serde_json::from_str(&text).map_err(|e| {
            Error::input(Location::file(path).at_line(e.line() as u64), format!("not a hotspot alignment: {e}"))
        })
    }

    /// What the solution says, quoting each number with its σ: the axial offset first (and
    /// its secondary-mirror equivalent), then the lateral and angular terms, the
    /// degeneracies and the fit's quality.
    pub fn sentences(&self, mirror: &str) -> Vec<String> {
        let mut out = Vec::new();
        let show = |dof: Dof| -> Option<(f64, f64, &'static str)> {
            let p = self.parameter(dof)?;
            let (value, sigma) = (p.value?, p.sigma?);
            let (v, u) = dof.display(value);
            Some((v, dof.display(sigma).0, u))
        };
        if let Some((v, s, u)) = show(Dof::Dz) {
            let side = if v >= 0.0 { "too close to" } else { "too far from" };
            let mut sentence = if (v.abs()) > 2.0 * s {
                format!("The feed plane sits {:.1} ± {s:.1} {u} {side} {mirror} (dz = {v:+.1} ± {s:.1} {u} along the chief ray, positive toward the mirror)", v.abs())
            } else {
                format!("The feed plane's axial position agrees with the model (dz = {v:+.1} ± {s:.1} {u}, positive toward {mirror})")
            };
            if let Some(m2) = &self.secondary {
                sentence.push_str(&format!(
                    "; the equivalent secondary-mirror move is {:+.3} ± {:.3} mm (Δz_M2 ≈ dz / M², M = {})",
                    m2.value * 1e3,
                    m2.sigma * 1e3,
                    m2.magnification
                ));
            }
            sentence.push('.');
            out.push(sentence);
        }
        let others: Vec<String> = self
            .parameters
            .iter()
            .filter_map(|p| Dof::parse(&p.name).filter(|d| *d != Dof::Dz))
            .filter_map(|dof| show(dof).map(|(v, s, u)| format!("{} = {v:+.2} ± {s:.2} {u}", dof.name())))
            .collect();
        if !others.is_empty() {
            out.push(format!("Solved with it: {}.", others.join(", ")));
        }
        for d in &self.degenerate {
            match (&d.combination, d.value, d.sigma) {
                (Some(text), Some(v), Some(s)) => {
                    let dof = Dof::parse(&d.parameters[0]).unwrap_or(Dof::Dx);
                    let (v, u) = dof.display(v);
                    out.push(format!(
                        "Not solved: {} are degenerate in these maps; only {text} = {v:+.2} ± {:.2} {u} is measured.",
                        d.parameters.join(" and "),
                        dof.display(s).0
                    ));
                }
                _ => out.push(format!("Not solved: {}.", d.why)),
            }
        }
        for c in &self.correlated {
            out.push(format!(
                "{} and {} are correlated at {:+.3}: their individual values are less certain than their σ alone suggests.",
                c.parameters[0], c.parameters[1], c.correlation
            ));
        }
        out.push(format!(
            "The model leaves χ² = {:.1} for {} degrees of freedom (χ²/ndof = {:.2}){}.",
            self.chi2,
            self.ndof,
            if self.ndof > 0 { self.chi2 / self.ndof as f64 } else { f64::NAN },
            if self.sigma_scale > 1.0 {
                format!("; the σ are scaled by {:.2} for it", self.sigma_scale)
            } else {
                String::new()
            }
        ));
        out
    }
}
