//! How every model beam responds to each optical degree of freedom: central finite
//! differences through the project's own propagation and fit, kept in a cache file
//! (`sensitivities.json`, owned here) keyed by the SHA-256 of each beam's field and surface,
//! so a second solve against the same model propagates only the nominal beams it needs.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::align::model::{Dof, Model, ModelBeam, Parameters};
use crate::beam::GaussianBeam;
use crate::csvio::write_atomically;
use crate::error::{Error, Result};
use crate::geometry::Point;

/// A beam's parameters as stored: x0, y0, FWHM major, FWHM minor, θ (m, rad).
pub type BeamVector = [f64; 5];

pub fn to_vector(b: &GaussianBeam) -> BeamVector {
    [b.center.x, b.center.y, b.fwhm_major, b.fwhm_minor, b.theta]
}

pub fn from_vector(v: &BeamVector) -> GaussianBeam {
    GaussianBeam { center: Point::new(v[0], v[1]), fwhm_major: v[2], fwhm_minor: v[3], theta: v[4] }
}

/// A finite-difference step of one dof: its size and the beams at +step and −step.
pub type Step = (f64, BeamVector, BeamVector);

/// One beam's nominal prediction and the beams at ± one step of each optical dof.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BeamResponse {
    pub digest: String,
    pub nominal: BeamVector,
    /// dof name → (step, beam at +step, beam at −step).
    pub steps: BTreeMap<String, Step>,
}

impl BeamResponse {
    /// d(parameter)/d(dof) per unit of the dof; θ differences wrapped (an axis has no sense).
    pub fn derivative(&self, dof: Dof) -> Option<BeamVector> {
        let (step, plus, minus) = self.steps.get(dof.name())?;
        let mut d = [0.0; 5];
        for k in 0..5 {
            let mut delta = plus[k] - minus[k];
            if k == 4 {
                delta = wrap_axis(delta);
            }
            d[k] = delta / (2.0 * step);
        }
        Some(d)
    }
}

/// An axis-angle difference wrapped into [−π/2, π/2).
pub fn wrap_axis(delta: f64) -> f64 {
    let half_turn = std::f64::consts::PI;
    (delta + half_turn / 2.0).rem_euclid(half_turn) - half_turn / 2.0
}

const CACHE_FORMAT: &str = "hotspot alignment sensitivities 1";

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
struct CacheFile {
    format: String,
    version: String,
    beams: Vec<BeamResponse>,
}

/// Every model beam's response, from the cache where it holds the same field, surface and
/// steps, propagated otherwise; the cache is rewritten when anything was added.
pub fn responses(model: &Model, cache: Option<&Path>) -> Result<Vec<BeamResponse>> {
    let optical: Vec<Dof> = model.dofs.iter().copied().filter(|d| !d.is_mapper()).collect();
    // A cache written by another version may come from another propagator or fitter: it is
    // ignored (and replaced), never trusted.
    let mut cached: Vec<BeamResponse> = cache
        .and_then(|path| std::fs::read_to_string(path).ok())
        .and_then(|text| serde_json::from_str::<CacheFile>(&text).ok())
        .filter(|c| c.format == CACHE_FORMAT && c.version == env!("CARGO_PKG_VERSION"))
        .map(|c| c.beams)
        .unwrap_or_default();
    let mut added = false;
    let mut out = Vec::with_capacity(model.beams.len());
    for beam in &model.beams {
        let known = cached.iter().position(|r| r.digest == beam.digest);
        let mut response = match known {
            Some(k) => cached[k].clone(),
            None => {
                added = true;
                BeamResponse {
                    digest: beam.digest.clone(),
                    nominal: to_vector(&model.optics_of(beam, &Parameters::default())?),
                    steps: BTreeMap::new(),
                }
            }
        };
        let missing: Vec<Dof> =
            optical.iter().copied().filter(|d| response.steps.get(d.name()).is_none_or(|s| s.0 != d.step())).collect();
        if !missing.is_empty() {
            added = true;
            for (dof, entry) in step_beams(model, beam, &missing)? {
                response.steps.insert(dof.name().to_string(), entry);
            }
        }
        match known {
            Some(k) => cached[k] = response.clone(),
            None => cached.push(response.clone()),
        }
        out.push(response);
    }
    if let (true, Some(path)) = (added, cache) {
        let file = CacheFile { format: CACHE_FORMAT.into(), version: env!("CARGO_PKG_VERSION").into(), beams: cached };
        let text = serde_json::to_string(&file).map_err(|e| Error::Runtime(e.to_string()))?;
        write_atomically(path, |w| w.write_all(text.as_bytes()))?;
    }
    Ok(out)
}

/// The beam at ± one step of each dof (propagated in parallel).
fn step_beams(model: &Model, beam: &ModelBeam, dofs: &[Dof]) -> Result<Vec<(Dof, Step)>> {
    use rayon::prelude::*;
    dofs.par_iter()
        .map(|&dof| {
            let h = dof.step();
            let plus = model.optics_of(beam, &Parameters::default().with(dof, h))?;
            let minus = model.optics_of(beam, &Parameters::default().with(dof, -h))?;
            Ok((dof, (h, to_vector(&plus), to_vector(&minus))))
        })
        .collect()
}
