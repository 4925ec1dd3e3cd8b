//! Plans as a user asks for them: a pattern with a grid given by span and counts, span and
//! pixel size, or pixel size and counts (a span of "max" fills the workspace), resolved
//! against the set-up into a concrete plan.

use crate::error::{Error, Result};
use crate::geometry::Point;
use crate::plan::patterns::{self, GridSpec, TieEvery};
use crate::plan::Plan;
use crate::setup::{max_span, Setup};

/// How big the grid is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Span {
    Given(Point),
    /// As large as the workspace allows around the centre (whole millimetres).
    Max,
}

/// A grid request as the CLI gives it: span with point counts or a pixel size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridRequest {
    pub center: Option<Point>,
    pub span: Option<Span>,
    pub counts: Option<(usize, usize)>,
    pub pixel: Option<Point>,
}

/// A pattern to plan.
#[derive(Debug, Clone, PartialEq)]
pub enum PatternRequest {
    Snake { grid: GridRequest, tie: Option<(Point, TieEvery)> },
    Raster { grid: GridRequest, tie: Option<(Point, TieEvery)> },
    Circle { center: Option<Point>, radius: f64, n: usize },
    Point { at: Point },
    Repeat { a: Point, b: Point, n: usize },
}

fn resolve_grid(setup: &Setup, request: &GridRequest) -> Result<GridSpec> {
    let center = request.center.unwrap_or_else(|| setup.geometry.default_center());
    let span = match request.span {
        Some(Span::Given(s)) => Some(s),
        Some(Span::Max) => Some(max_span(setup, center)?),
        None => None,
    };
    for (name, p) in [("centre", Some(center)), ("span", span), ("pixel size", request.pixel)] {
        if let Some(p) = p {
            within_frame_scale(name, p)?;
        }
    }
    if let Some(pixel) = request.pixel.filter(|p| !(p.x > 0.0 && p.y > 0.0)) {
        return Err(Error::Rejected(format!("the pixel size must be positive, found ({}, {}) m", pixel.x, pixel.y)));
    }
    if let Some((nx, ny)) = request.counts {
        check_count(nx.saturating_mul(ny))?;
    }
    let spec = match (span, request.counts, request.pixel) {
        (Some(span), Some((nx, ny)), None) => GridSpec { center, span, nx, ny },
        (Some(span), None, Some(pixel)) => {
            // The counts a span and pitch imply, checked before any point is made.
            let (nx, ny) = ((span.x / pixel.x).abs() + 1.0, (span.y / pixel.y).abs() + 1.0);
            if nx * ny > MAX_POINTS as f64 {
                return Err(too_many(nx * ny));
            }
            GridSpec::from_pixel(center, span, pixel)?
        }
        (None, Some((nx, ny)), Some(pixel)) => GridSpec::from_pixel_count(center, pixel, nx, ny),
        _ => return Err(Error::Rejected(
            "give the grid as a span with point counts, a span with a pixel size, or a pixel size with point counts"
                .into(),
        )),
    };
    Ok(spec)
}

/// Most points one plan may have (a 25 × 25 map has 650 with its tie points).
const MAX_POINTS: usize = 1_000_000;

fn too_many(points: f64) -> Error {
    Error::Rejected(format!("{points:.0} points: a plan holds at most {MAX_POINTS}"))
}

fn check_count(points: usize) -> Result<()> {
    if points > MAX_POINTS {
        return Err(too_many(points as f64));
    }
    Ok(())
}

/// A position or length of a request, refused beyond the frame's scale.
fn within_frame_scale(name: &str, p: Point) -> Result<()> {
    let limit = crate::geometry::LARGEST_M;
    if p.x.abs() <= limit && p.y.abs() <= limit {
        Ok(())
    } else {
        Err(Error::Rejected(format!("the {name} ({}, {}) m lies outside ±{limit} m", p.x, p.y)))
    }
}

/// Builds a plan for a pattern (not yet checked).
pub fn build_plan(setup: &Setup, pattern: &PatternRequest, sources: Option<u8>) -> Result<Plan> {
    let sources = sources.unwrap_or_else(|| setup.geometry.default_sources());
    if sources > 7 {
        return Err(Error::Rejected(format!("the emitter sources must be a group bitmask 0..7, found {sources}")));
    }
    match pattern {
        PatternRequest::Snake { grid, tie } => patterns::snake(&resolve_grid(setup, grid)?, sources, *tie),
        PatternRequest::Raster { grid, tie } => patterns::raster(&resolve_grid(setup, grid)?, sources, *tie),
        PatternRequest::Circle { center, radius, n } => {
            let center = center.unwrap_or_else(|| setup.geometry.default_center());
            within_frame_scale("centre", center)?;
            within_frame_scale("radius", Point::new(*radius, 0.0))?;
            check_count(*n)?;
            patterns::circle(center, *radius, *n, sources)
        }
        PatternRequest::Point { at } => {
            within_frame_scale("point", *at)?;
            Ok(patterns::point(*at, sources))
        }
        PatternRequest::Repeat { a, b, n } => {
            within_frame_scale("point A", *a)?;
            within_frame_scale("point B", *b)?;
            check_count(n.saturating_mul(2))?;
            patterns::repeat(*a, *b, *n, sources)
        }
    }
}
