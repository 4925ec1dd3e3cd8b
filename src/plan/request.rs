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
    match (span, request.counts, request.pixel) {
        (Some(span), Some((nx, ny)), None) => Ok(GridSpec { center, span, nx, ny }),
        (Some(span), None, Some(pixel)) => GridSpec::from_pixel(center, span, pixel),
        (None, Some((nx, ny)), Some(pixel)) => Ok(GridSpec::from_pixel_count(center, pixel, nx, ny)),
        _ => Err(Error::Rejected(
            "give the grid as a span with point counts, a span with a pixel size, or a pixel size with point counts"
                .into(),
        )),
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
            patterns::circle(center.unwrap_or_else(|| setup.geometry.default_center()), *radius, *n, sources)
        }
        PatternRequest::Point { at } => Ok(patterns::point(*at, sources)),
        PatternRequest::Repeat { a, b, n } => patterns::repeat(*a, *b, *n, sources),
    }
}
