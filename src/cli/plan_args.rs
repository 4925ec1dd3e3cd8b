//! Arguments of the planning commands: the set-up, grids, plan outputs and the patterns.

use std::path::PathBuf;

use clap::{Args, Subcommand};
use hotspot::geometry::Point;
use hotspot::plan::patterns::TieEvery;
use hotspot::plan::request::{GridRequest, Span};

#[derive(Args)]
pub(crate) struct SetupArgs {
    /// Geometry CSV, or a preset: K1, K2, K3, F1, P1, breadboard24, breadboard25.
    #[arg(long)]
    pub(crate) geometry: String,
    /// Rig TOML (defaults: the reference hardware).
    #[arg(long)]
    pub(crate) rig: Option<PathBuf>,
}

#[derive(Args)]
pub(crate) struct GridArgs {
    /// Points along x.
    #[arg(long, requires = "ny")]
    pub(crate) nx: Option<usize>,
    /// Points along y.
    #[arg(long, requires = "nx")]
    pub(crate) ny: Option<usize>,
    /// Full extent WX,WY (m), or `max` for as large as the workspace allows.
    #[arg(long, value_parser = parse_span)]
    pub(crate) span: Option<Span>,
    /// Pixel size DX,DY (m), instead of --nx/--ny.
    #[arg(long, value_parser = parse_point)]
    pub(crate) pixel: Option<Point>,
    /// Grid centre X,Y (m); default: the mirror centre of a preset, else the frame centre.
    #[arg(long, value_parser = parse_point)]
    pub(crate) center: Option<Point>,
    /// Tie point X,Y (m), visited first and then every --tie-every.
    #[arg(long, value_parser = parse_point, requires = "tie_every")]
    pub(crate) tie: Option<Point>,
    /// `row` or a number of grid points between tie-point visits.
    #[arg(long, requires = "tie")]
    pub(crate) tie_every: Option<TieEvery>,
}

impl GridArgs {
    pub(crate) fn request(&self) -> (GridRequest, Option<(Point, TieEvery)>) {
        let counts = self.nx.zip(self.ny);
        let grid = GridRequest { center: self.center, span: self.span, counts, pixel: self.pixel };
        (grid, self.tie.zip(self.tie_every))
    }
}

#[derive(Args)]
pub(crate) struct PlanOutput {
    /// Emitter groups bitmask (bit 0 centre, 1 inner ring, 2 outer ring); default 1 for K1, else 7.
    #[arg(long)]
    pub(crate) sources: Option<u8>,
    /// Measured error field (`error_field.csv` from `accuracy`): pre-distort the commanded
    /// positions so the robot lands on the planned ones.
    #[arg(long)]
    pub(crate) correction: Option<PathBuf>,
    /// Plan CSV to write.
    #[arg(long)]
    pub(crate) out: PathBuf,
}

#[derive(Args)]
pub(crate) struct GridPlanArgs {
    #[command(flatten)]
    pub(crate) setup: SetupArgs,
    #[command(flatten)]
    pub(crate) grid: GridArgs,
    #[command(flatten)]
    pub(crate) output: PlanOutput,
}

#[derive(Subcommand)]
pub(crate) enum PlanCommand {
    /// Snaking raster from the north-west corner, rows alternating, stepping toward −y.
    Snake(GridPlanArgs),
    /// Raster with every row toward +x, from the south-west corner, rows toward +y.
    Raster(GridPlanArgs),
    /// Poses that make the geometry's parameters identifiable (for `calibrate-geometry`):
    /// chosen over the workspace for information, ordered in rows; conditioning reported.
    Calibration {
        #[command(flatten)]
        setup: SetupArgs,
        /// Number of poses.
        #[arg(long)]
        n: usize,
        /// Emitter groups bitmask (default 1 for K1, else 7).
        #[arg(long)]
        sources: Option<u8>,
        /// Plan CSV to write.
        #[arg(long)]
        out: PathBuf,
    },
    /// Points on a circle, counter-clockwise from +x.
    Circle {
        #[command(flatten)]
        setup: SetupArgs,
        #[arg(long, value_parser = parse_point)]
        center: Option<Point>,
        #[arg(long)]
        radius: f64,
        #[arg(long)]
        n: usize,
        #[command(flatten)]
        output: PlanOutput,
    },
    /// A single dwell.
    Point {
        #[command(flatten)]
        setup: SetupArgs,
        #[arg(long, value_parser = parse_point)]
        at: Point,
        #[command(flatten)]
        output: PlanOutput,
    },
    /// N round trips between A and B (repeatability).
    Repeat {
        #[command(flatten)]
        setup: SetupArgs,
        #[arg(long, value_parser = parse_point)]
        a: Point,
        #[arg(long, value_parser = parse_point)]
        b: Point,
        #[arg(long)]
        n: usize,
        #[command(flatten)]
        output: PlanOutput,
    },
    /// Validate a plan or hotspot profile: reachability, statics, estimated duration.
    Check {
        #[command(flatten)]
        setup: SetupArgs,
        #[arg(long)]
        plan: PathBuf,
        #[arg(long)]
        no_spool_correction: bool,
    },
}

pub(crate) fn parse_point(text: &str) -> Result<Point, String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    match parts.as_slice() {
        [x, y] => {
            let number = |s: &str| s.parse::<f64>().ok().filter(|v| v.is_finite());
            match (number(x), number(y)) {
                (Some(x), Some(y)) => Ok(Point::new(x, y)),
                _ => Err(format!("expected two numbers X,Y in metres, found {text:?}")),
            }
        }
        _ => Err(format!("expected X,Y in metres, found {text:?}")),
    }
}

pub(crate) fn parse_span(text: &str) -> Result<Span, String> {
    if text == "max" {
        Ok(Span::Max)
    } else {
        parse_point(text).map(Span::Given)
    }
}
