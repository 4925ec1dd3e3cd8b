//! The alignment solution: measured − predicted beams solved for the model's degrees of
//! freedom by weighted least squares (the fits' 1σ errors), iterated Gauss–Newton through
//! the full propagation, with the covariance, correlations, χ², per-beam residuals and the
//! combinations of degrees of freedom the data cannot tell apart, named rather than solved.

use std::path::PathBuf;

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use crate::align::model::{in_mapper_frame, Dof, Model, Parameters};
use crate::align::sensitivity::{from_vector, wrap_axis, BeamResponse, BeamVector};
use crate::beam::fit::FitStatus;
use crate::beam::results::FeedResult;
use crate::beam::GaussianBeam;
use crate::error::{Error, Location, Result};
use crate::geometry::Point;

/// One solved (or undetermined) degree of freedom, SI units.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParameterValue {
    pub name: String,
    /// None when the data do not determine it (see `degenerate`).
    pub value: Option<f64>,
    pub sigma: Option<f64>,
    pub unit: String,
}

/// Degrees of freedom the data see only in combination.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Degeneracy {
    pub parameters: Vec<String>,
    /// The combination that is measured, e.g. `dx + 1.000 × mapper_dx`; None when none is
    /// (the beams do not respond to the parameter at all).
    pub combination: Option<String>,
    /// Coefficient of each parameter in the combination (in units of the first per unit of
    /// each).
    pub coefficients: Vec<(String, f64)>,
    pub value: Option<f64>,
    pub sigma: Option<f64>,
    pub unit: String,
    pub why: String,
}

/// One measured quantity of one beam, before and after the solution.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Observable {
    pub name: String,
    pub measured: f64,
    pub sigma: f64,
    /// The nominal (unperturbed) model.
    pub predicted: f64,
    /// The model at the solution.
    pub model: f64,
    /// measured − model.
    pub residual: f64,
    pub pull: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BeamResidual {
    /// Index of the reduction (in the order given).
    pub reduction: usize,
    pub feed: u32,
    pub pol: u32,
    /// The frequency the model was propagated at (GHz; None: the field's own).
    pub freq_ghz: Option<f64>,
    pub observables: Vec<Observable>,
}

/// The axial offset as the equivalent move of the telescope's secondary mirror.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SecondaryMove {
    pub magnification: f64,
    pub value: f64,
    pub sigma: f64,
    pub unit: String,
    pub convention: String,
}

/// Two solved parameters the data barely tell apart.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Correlated {
    pub parameters: [String; 2],
    pub correlation: f64,
}

/// Everything `alignment.json` holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Solution {
    pub model: PathBuf,
    pub reductions: Vec<PathBuf>,
    pub parameters: Vec<ParameterValue>,
    /// Names of the solved parameters and their correlation matrix.
    pub correlation: CorrelationMatrix,
    pub chi2: f64,
    pub ndof: usize,
    /// Factor the covariance was scaled by (√(χ²/ndof) when above 1, else 1).
    pub sigma_scale: f64,
    pub degenerate: Vec<Degeneracy>,
    /// Pairs of solved parameters correlated beyond ±0.95.
    pub correlated: Vec<Correlated>,
    pub beams: Vec<BeamResidual>,
    /// Fitted beams left out (no converged fit) and model beams without a measurement.
    pub unused: Vec<String>,
    pub secondary: Option<SecondaryMove>,
    pub iterations: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CorrelationMatrix {
    pub names: Vec<String>,
    pub matrix: Vec<Vec<f64>>,
}

impl Solution {
    pub fn parameter(&self, dof: Dof) -> Option<&ParameterValue> {
        self.parameters.iter().find(|p| p.name == dof.name())
    }

    /// Whether any parameter was left undetermined.
    pub fn is_degenerate(&self) -> bool {
        !self.degenerate.is_empty()
    }
}

/// What a beam's fit measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Quantity {
    X0,
    Y0,
    Major,
    Minor,
    Theta,
    /// √(major·minor), for beams too round for their axes to be told apart.
    Size,
}

impl Quantity {
    fn name(self) -> &'static str {
        match self {
            Quantity::X0 => "x0_m",
            Quantity::Y0 => "y0_m",
            Quantity::Major => "fwhm_major_m",
            Quantity::Minor => "fwhm_minor_m",
            Quantity::Theta => "theta_rad",
            Quantity::Size => "fwhm_size_m",
        }
    }

    fn of(self, b: &GaussianBeam) -> f64 {
        match self {
            Quantity::X0 => b.center.x,
            Quantity::Y0 => b.center.y,
            Quantity::Major => b.fwhm_major,
            Quantity::Minor => b.fwhm_minor,
            Quantity::Theta => b.theta,
            Quantity::Size => (b.fwhm_major * b.fwhm_minor).sqrt(),
        }
    }

    /// d(quantity) from d(x0, y0, major, minor, θ) at `b`.
    fn linear(self, b: &GaussianBeam, d: &BeamVector) -> f64 {
        match self {
            Quantity::X0 => d[0],
            Quantity::Y0 => d[1],
            Quantity::Major => d[2],
            Quantity::Minor => d[3],
            Quantity::Theta => d[4],
            Quantity::Size => Quantity::Size.of(b) / 2.0 * (d[2] / b.fwhm_major + d[3] / b.fwhm_minor),
        }
    }

    fn difference(self, a: f64, b: f64) -> f64 {
        if self == Quantity::Theta {
            wrap_axis(a - b)
        } else {
            a - b
        }
    }
}

/// One row of the least-squares problem.
struct Row {
    beam: usize,
    quantity: Quantity,
    measured: f64,
    sigma: f64,
}

/// A measured beam matched to its model beam.
struct Matched<'a> {
    reduction: usize,
    result: &'a FeedResult,
    model: usize,
}

/// Elliptical enough that its axes and angle are measured: the axes differ by > 3σ.
fn elliptical(r: &FeedResult) -> bool {
    let f = &r.fit;
    !f.round
        && f.theta_err.is_finite()
        && (f.beam.fwhm_major - f.beam.fwhm_minor) > 3.0 * f.fwhm_major_err.hypot(f.fwhm_minor_err)
}

/// Solves `reductions` (each a list of co-add fits, with its directory) against `model`.
pub fn solve(model: &Model, responses: &[BeamResponse], reductions: &[(PathBuf, Vec<FeedResult>)]) -> Result<Solution> {
    let mut matched: Vec<Matched<'_>> = Vec::new();
    let mut unused: Vec<String> = Vec::new();
    let mut uncovered: Vec<String> = Vec::new();
    for (k, (dir, results)) in reductions.iter().enumerate() {
        for r in results.iter().filter(|r| r.band.is_none()) {
            let Some(m) = model.beams.iter().position(|b| b.matches(r.feed, r.pol)) else {
                if r.fit.status == FitStatus::Converged {
                    uncovered.push(format!("feed {} pol {} (of {})", r.feed, r.pol, dir.display()));
                }
                continue;
            };
            if r.fit.status != FitStatus::Converged {
                unused.push(format!("feed {} pol {} of {}: fit {}", r.feed, r.pol, dir.display(), r.fit.status));
                continue;
            }
            matched.push(Matched { reduction: k, result: r, model: m });
        }
    }
    if !uncovered.is_empty() {
        return Err(Error::input(
            Location::file(&model.path).at_column("beam"),
            format!("the model has no [[beam]] for {} fitted beam(s): {}", uncovered.len(), uncovered.join(", ")),
        ));
    }
    for (m, beam) in model.beams.iter().enumerate() {
        if !matched.iter().any(|x| x.model == m) {
            unused.push(format!("{} of the model: not measured", beam.label()));
        }
    }
    if matched.is_empty() {
        return Err(Error::Rejected(format!(
            "no converged fit of the reductions matches a beam of {}: nothing to solve",
            model.path.display()
        )));
    }
    let nominal: Vec<GaussianBeam> = responses.iter().map(|r| from_vector(&r.nominal)).collect();
    let centre = nominal.iter().map(|b| b.center).sum::<Point>() / nominal.len() as f64;

    // The rows: every measured quantity with a usable σ.
    let mut rows: Vec<Row> = Vec::new();
    for (i, m) in matched.iter().enumerate() {
        let f = &m.result.fit;
        let quantities: &[(Quantity, f64)] = &if elliptical(m.result) {
            vec![
                (Quantity::X0, f.x0_err),
                (Quantity::Y0, f.y0_err),
                (Quantity::Major, f.fwhm_major_err),
                (Quantity::Minor, f.fwhm_minor_err),
                (Quantity::Theta, f.theta_err),
            ]
        } else {
            vec![(Quantity::X0, f.x0_err), (Quantity::Y0, f.y0_err), (Quantity::Size, f.size_with_error().1)]
        };
        for &(quantity, sigma) in quantities {
            let measured = quantity.of(&f.beam);
            if sigma.is_finite() && sigma > 0.0 && measured.is_finite() {
                rows.push(Row { beam: i, quantity, measured, sigma });
            }
        }
    }

    // The Jacobian at the nominal model, every dof of the model.
    let dofs = &model.dofs;
    let mut jacobian = DMatrix::<f64>::zeros(rows.len(), dofs.len());
    for (i, row) in rows.iter().enumerate() {
        let m = &matched[row.beam];
        let b = &nominal[m.model];
        for (j, &dof) in dofs.iter().enumerate() {
            let d: BeamVector = if dof.is_mapper() {
                mapper_derivative(dof, b, centre)
            } else {
                responses[m.model].derivative(dof).ok_or_else(|| {
                    Error::Runtime(format!("no sensitivity of {} to {}", model.beams[m.model].label(), dof.name()))
                })?
            };
            jacobian[(i, j)] = row.quantity.linear(b, &d) / row.sigma;
        }
    }
    let analysis = independent_columns(&jacobian, dofs);
    let kept = &analysis.kept;
    let reduced = DMatrix::from_fn(rows.len(), kept.len(), |i, j| jacobian[(i, kept[j])]);
    let normal = reduced.transpose() * &reduced;
    let covariance = normal.clone().try_inverse().ok_or_else(|| {
        Error::Rejected("the alignment problem is singular even after setting aside its degeneracies".into())
    })?;

    // Gauss–Newton through the full model: the step from the residual at the values the
    // beams were last propagated at. The last, converged step (below 5 % of a σ) is not
    // propagated again: the model there is the propagated one plus the Jacobian times that
    // step, exact to second order in a twentieth of a σ — and it saves a propagation of
    // every beam per solve.
    let mut evaluated = Parameters::default();
    let mut model_beams = nominal.clone();
    let mut pending = DVector::<f64>::zeros(kept.len());
    let mut iterations = 0;
    let with_step = |base: Parameters, step: &DVector<f64>| {
        kept.iter().enumerate().fold(base, |v, (j, &k)| v.with(dofs[k], v.get(dofs[k]) + step[j]))
    };
    for _ in 0..6 {
        iterations += 1;
        let residual = DVector::from_fn(rows.len(), |i, _| {
            let row = &rows[i];
            let b = in_mapper_frame(model_beams[matched[row.beam].model], centre, &evaluated);
            row.quantity.difference(row.measured, row.quantity.of(&b)) / row.sigma
        });
        let step = &covariance * (reduced.transpose() * residual);
        let largest = (0..kept.len()).map(|j| step[j].abs() / covariance[(j, j)].sqrt()).fold(0.0, f64::max);
        if largest < 0.05 {
            pending = step;
            break;
        }
        evaluated = with_step(evaluated, &step);
        if kept.iter().any(|&k| !dofs[k].is_mapper()) {
            model_beams = model.optics_at(&evaluated)?;
        }
    }
    let values = with_step(evaluated, &pending);
    let linear = &reduced * &pending;

    // Residuals, χ² and the scaled covariance.
    let mut chi2 = 0.0;
    let mut beams: Vec<BeamResidual> = Vec::new();
    for (i, m) in matched.iter().enumerate() {
        let solved = in_mapper_frame(model_beams[m.model], centre, &evaluated);
        let observables: Vec<Observable> = rows
            .iter()
            .enumerate()
            .filter(|(_, r)| r.beam == i)
            .map(|(row, r)| {
                let model_value = r.quantity.of(&solved) + linear[row] * r.sigma;
                let residual = r.quantity.difference(r.measured, model_value);
                chi2 += (residual / r.sigma).powi(2);
                Observable {
                    name: r.quantity.name().into(),
                    measured: r.measured,
                    sigma: r.sigma,
                    predicted: r.quantity.of(&nominal[m.model]),
                    model: model_value,
                    residual,
                    pull: residual / r.sigma,
                }
            })
            .collect();
        beams.push(BeamResidual {
            reduction: m.reduction,
            feed: m.result.feed,
            pol: m.result.pol,
            freq_ghz: model.beams[m.model].freq_ghz,
            observables,
        });
    }
    let ndof = rows.len().saturating_sub(kept.len());
    let sigma_scale = if ndof > 0 { (chi2 / ndof as f64).sqrt().max(1.0) } else { 1.0 };
    let sigma_of = |j: usize| covariance[(j, j)].sqrt() * sigma_scale;

    let in_group = |k: usize| analysis.groups.iter().any(|g| g.members.contains(&k));
    let parameters: Vec<ParameterValue> = dofs
        .iter()
        .enumerate()
        .map(|(k, dof)| {
            let solved = kept.iter().position(|&j| j == k).filter(|_| !in_group(k));
            ParameterValue {
                name: dof.name().into(),
                value: solved.map(|_| values.get(*dof)),
                sigma: solved.map(sigma_of),
                unit: dof.unit().into(),
            }
        })
        .collect();
    let degenerate: Vec<Degeneracy> = analysis
        .groups
        .iter()
        .map(|g| {
            let names: Vec<String> = g.members.iter().map(|&k| dofs[k].name().to_string()).collect();
            match g.reference {
                None => Degeneracy {
                    parameters: names,
                    combination: None,
                    coefficients: Vec::new(),
                    value: None,
                    sigma: None,
                    unit: dofs[g.members[0]].unit().into(),
                    why: format!(
                        "the fitted beams do not respond to {}: no combination of it is measured",
                        dofs[g.members[0]].name()
                    ),
                },
                Some(reference) => {
                    let j = kept.iter().position(|&k| k == reference).unwrap_or(0);
                    let coefficients: Vec<(String, f64)> = g
                        .members
                        .iter()
                        .map(|&k| (dofs[k].name().to_string(), if k == reference { 1.0 } else { g.coefficient(k) }))
                        .collect();
                    let text = coefficients
                        .iter()
                        .map(|(name, c)| if *c == 1.0 { name.clone() } else { format!("{c:+.4} × {name}") })
                        .collect::<Vec<_>>()
                        .join(" ")
                        .replace(" +", " + ")
                        .replace(" -", " − ");
                    Degeneracy {
                        parameters: names.clone(),
                        combination: Some(text),
                        coefficients,
                        value: Some(values.get(dofs[reference])),
                        sigma: Some(sigma_of(j)),
                        unit: dofs[reference].unit().into(),
                        why: format!(
                            "{} move the fitted beams the same way (the sensitivities agree to better than 1 part in 10⁴): only the combination is measured",
                            names.join(" and ")
                        ),
                    }
                }
            }
        })
        .collect();

    let names: Vec<String> = kept.iter().map(|&k| dofs[k].name().to_string()).collect();
    let correlation: Vec<Vec<f64>> = (0..kept.len())
        .map(|a| {
            (0..kept.len()).map(|b| covariance[(a, b)] / (covariance[(a, a)] * covariance[(b, b)]).sqrt()).collect()
        })
        .collect();
    let mut correlated = Vec::new();
    for a in 0..kept.len() {
        for b in a + 1..kept.len() {
            if correlation[a][b].abs() > 0.95 {
                correlated.push(Correlated {
                    parameters: [names[a].clone(), names[b].clone()],
                    correlation: correlation[a][b],
                });
            }
        }
    }
    let secondary = model.magnification.and_then(|magnification| {
        let dz = parameters.iter().find(|p| p.name == Dof::Dz.name())?;
        let (value, sigma) = (dz.value?, dz.sigma?);
        let m2 = magnification * magnification;
        Some(SecondaryMove {
            magnification,
            value: value / m2,
            sigma: sigma / m2,
            unit: "m".into(),
            convention: format!(
                "Δz_M2 ≈ dz / M² with M = {magnification}: the secondary-mirror move that shifts the telescope's focus by dz along the chief ray toward the mirror, i.e. onto the feeds where they sit (positive: the focus moves toward the mirror)"
            ),
        })
    });
    Ok(Solution {
        model: model.path.clone(),
        reductions: reductions.iter().map(|(d, _)| d.clone()).collect(),
        parameters,
        correlation: CorrelationMatrix { names, matrix: correlation },
        chi2,
        ndof,
        sigma_scale,
        degenerate,
        correlated,
        beams,
        unused,
        secondary,
        iterations,
    })
}

/// d(x0, y0, major, minor, θ) per unit of a mapper dof, exact for a rigid motion.
fn mapper_derivative(dof: Dof, b: &GaussianBeam, centre: Point) -> BeamVector {
    match dof {
        Dof::MapperDx => [1.0, 0.0, 0.0, 0.0, 0.0],
        Dof::MapperDy => [0.0, 1.0, 0.0, 0.0, 0.0],
        _ => [-(b.center.y - centre.y), b.center.x - centre.x, 0.0, 0.0, 1.0],
    }
}

/// Dofs the data see only together.
struct Group {
    /// Model dof indices, the reference (kept) first when there is one.
    members: Vec<usize>,
    /// The kept dof whose solved value is the measured combination; None: not measured.
    reference: Option<usize>,
    /// (dropped dof, its coefficient in the combination).
    coefficients: Vec<(usize, f64)>,
}

impl Group {
    fn coefficient(&self, k: usize) -> f64 {
        self.coefficients.iter().find(|c| c.0 == k).map_or(0.0, |c| c.1)
    }
}

struct ColumnAnalysis {
    /// Dofs solved for (model dof indices).
    kept: Vec<usize>,
    groups: Vec<Group>,
}

/// A column whose response to a large misalignment (10 mm, 0.1 rad) is below this many σ
/// over all observables does not constrain anything.
const UNRESPONSIVE_SIGMA: f64 = 1e-4;
/// Sine of the angle (in σ-weighted observable space) below which a column is a
/// combination of the ones kept before it.
const DEGENERATE_SINE: f64 = 1e-3;

/// Keeps each dof (in the model's order) whose weighted sensitivity is not a combination of
/// those kept before it; each dropped one is expressed in the kept ones it duplicates.
fn independent_columns(jacobian: &DMatrix<f64>, dofs: &[Dof]) -> ColumnAnalysis {
    let mut kept: Vec<usize> = Vec::new();
    let mut basis: Vec<DVector<f64>> = Vec::new(); // orthonormal, spanning the kept columns
    let mut groups: Vec<Group> = Vec::new();
    let mut dropped: Vec<usize> = Vec::new();
    for (k, dof) in dofs.iter().enumerate() {
        let column = jacobian.column(k).into_owned();
        let norm = column.norm();
        let large = if dof.is_angle() { 0.1 } else { 0.01 };
        if norm * large < UNRESPONSIVE_SIGMA {
            groups.push(Group { members: vec![k], reference: None, coefficients: Vec::new() });
            continue;
        }
        let mut rest = column.clone();
        for b in &basis {
            rest -= b * b.dot(&rest);
        }
        if rest.norm() / norm < DEGENERATE_SINE {
            dropped.push(k);
        } else {
            basis.push(rest.normalize());
            kept.push(k);
        }
    }
    // Each dropped column as a least-squares combination of the kept ones.
    if !dropped.is_empty() && !kept.is_empty() {
        let a = DMatrix::from_fn(jacobian.nrows(), kept.len(), |i, j| jacobian[(i, kept[j])]);
        let ata = a.transpose() * &a;
        if let Some(inverse) = ata.try_inverse() {
            for &d in &dropped {
                let column = jacobian.column(d).into_owned();
                let c = &inverse * (a.transpose() * &column);
                // Normalised so that a coefficient compares the columns' sizes.
                let partners: Vec<usize> = (0..kept.len())
                    .filter(|&j| (c[j] * jacobian.column(kept[j]).norm() / column.norm()).abs() > 0.05)
                    .collect();
                // The combination measured is x_ref + Σ c·x_dropped: the reference is the
                // strongest partner; groups sharing a reference merge.
                let Some(&strongest) = partners.iter().max_by(|&&a, &&b| {
                    (c[a] * jacobian.column(kept[a]).norm())
                        .abs()
                        .total_cmp(&(c[b] * jacobian.column(kept[b]).norm()).abs())
                }) else {
                    groups.push(Group { members: vec![d], reference: None, coefficients: Vec::new() });
                    continue;
                };
                let reference = kept[strongest];
                // J_ref·x_ref + J_d·x_d ≈ J_ref·(x_ref + c·x_d): the data see the combination.
                let coefficient = c[strongest];
                let at = match groups.iter().position(|g| g.reference == Some(reference)) {
                    Some(g) => g,
                    None => {
                        groups.push(Group {
                            members: vec![reference],
                            reference: Some(reference),
                            coefficients: Vec::new(),
                        });
                        groups.len() - 1
                    }
                };
                let group = &mut groups[at];
                group.members.push(d);
                group.coefficients.push((d, coefficient));
                // A partner beside the strongest is tangled in the same combination: it is
                // not reported as solved either.
                for &j in &partners {
                    if !group.members.contains(&kept[j]) {
                        group.members.push(kept[j]);
                    }
                }
            }
        }
    } else {
        for &d in &dropped {
            groups.push(Group { members: vec![d], reference: None, coefficients: Vec::new() });
        }
    }
    ColumnAnalysis { kept, groups }
}
