//! Arguments of the data commands: timestream sources, the requirement inputs, `reduce`
//! and `synth`, and the list and triple parsers they share.

use std::path::PathBuf;

use clap::Args;
use hotspot::accuracy::requirements::RequirementInputs;
use hotspot::commands;
use hotspot::commands::timestreams::TimestreamSource;
use hotspot::geometry::Point;
use hotspot::instrument::synth::{SynthConfig, SynthFormat};
use hotspot::instrument::FrameTiming;
use hotspot::reduce::bands::SpecBinning;
use hotspot::reduce::{ClockOffset, ReduceConfig, ReduceInputs};

use super::plan_args::parse_point;
use super::progress::TerminalProgress;

/// A timestream file and how to time it.
#[derive(Args)]
pub(crate) struct SourceArgs {
    /// MCE flat file or `.parquet`.
    pub(crate) file: PathBuf,
    /// Runfile (default: FILE.run).
    #[arg(long)]
    pub(crate) runfile: Option<PathBuf>,
    /// UNIX time of the first frame (default: the runfile's CTIME).
    #[arg(long, conflicts_with = "sync", value_parser = parse_unix_time)]
    pub(crate) t0: Option<f64>,
    /// Sync table CSV `sync,t` giving the time of each sync-box number.
    #[arg(long)]
    pub(crate) sync: Option<PathBuf>,
    /// MCE index (= polarisation) for channel names `m{mce}r..c..`.
    #[arg(long, default_value_t = 0)]
    pub(crate) mce: usize,
}

impl SourceArgs {
    pub(crate) fn source(&self) -> hotspot::Result<TimestreamSource> {
        let timing = match (&self.t0, &self.sync) {
            (Some(t0), _) => Some(FrameTiming::Start(*t0)),
            (None, Some(sync)) => Some(FrameTiming::read_sync_table(sync)?),
            (None, None) => None,
        };
        Ok(TimestreamSource { file: self.file.clone(), runfile: self.runfile.clone(), timing, mce: self.mce })
    }
}

/// Inputs of the requirement derivation (defaults: the paper's).
#[derive(Args)]
pub(crate) struct RequirementArgs {
    /// FWHM of the smallest beam (m).
    #[arg(long, default_value_t = 0.040)]
    pub(crate) fwhm_min: f64,
    /// In-plane footprint shift per unit out-of-plane error (~1.7 at 55° incidence).
    #[arg(long, default_value_t = 1.7)]
    pub(crate) parallax: f64,
    /// Tolerated fractional amplitude error.
    #[arg(long, default_value_t = 0.2)]
    pub(crate) amp_tolerance: f64,
    /// The paper's rounded steepest beam gradient (1/mm).
    #[arg(long, default_value_t = 0.04)]
    pub(crate) rounded_gradient_per_mm: f64,
    /// Emitter film temperature (K).
    #[arg(long, default_value_t = 920.0)]
    pub(crate) temperature: f64,
    /// Emitter film emissivity.
    #[arg(long, default_value_t = 0.8)]
    pub(crate) emissivity: f64,
    /// Side of the square emitter film (m).
    #[arg(long, default_value_t = 1.7e-3)]
    pub(crate) emitter_side: f64,
    /// System efficiency.
    #[arg(long, default_value_t = 0.3)]
    pub(crate) efficiency: f64,
    /// Observing frequency (GHz).
    #[arg(long, default_value_t = 250.0)]
    pub(crate) freq_ghz: f64,
    /// Beam FWHM on the mirror for the visibility estimate (m).
    #[arg(long, default_value_t = 0.120)]
    pub(crate) beam_fwhm_mirror: f64,
    /// The same beam's FWHM on the sky (arcsec).
    #[arg(long, default_value_t = 30.0)]
    pub(crate) sky_fwhm_arcsec: f64,
    /// NEFD range LOW,HIGH (Jy s^0.5).
    #[arg(long, default_value = "0.15,0.19", value_parser = parse_point)]
    pub(crate) nefd: Point,
    /// Detector sample time (s).
    #[arg(long, default_value_t = 0.01)]
    pub(crate) sample_time: f64,
}

impl RequirementArgs {
    pub(crate) fn inputs(&self) -> RequirementInputs {
        RequirementInputs {
            fwhm_min: self.fwhm_min,
            parallax: self.parallax,
            amp_tolerance: self.amp_tolerance,
            rounded_gradient: self.rounded_gradient_per_mm * 1e3,
            emitter_temperature: self.temperature,
            emissivity: self.emissivity,
            emitter_side: self.emitter_side,
            efficiency: self.efficiency,
            frequency: self.freq_ghz * 1e9,
            beam_fwhm_mirror: self.beam_fwhm_mirror,
            sky_fwhm: self.sky_fwhm_arcsec / 206_264.806,
            nefd: (self.nefd.x, self.nefd.y),
            sample_time: self.sample_time,
        }
    }
}

/// Arguments of `hotspot reduce`.
#[derive(Args)]
pub(crate) struct ReduceArgs {
    /// MCE flat files (channel names m{N} from "mce{N}" in the name, else file order) or Parquet.
    #[arg(long, num_args = 1.., required = true)]
    pub(crate) timestreams: Vec<PathBuf>,
    /// Runfile for MCE files (default: FILE.run).
    #[arg(long)]
    pub(crate) runfile: Option<PathBuf>,
    /// UNIX time of the first frame, for netCDF archives whose `time` and `hk_time` hold none.
    #[arg(long, value_parser = parse_unix_time)]
    pub(crate) t0: Option<f64>,
    /// Channel map (channels.csv).
    #[arg(long)]
    pub(crate) channels: PathBuf,
    /// Run directory (dwells.csv, chop_edges.csv).
    #[arg(long)]
    pub(crate) run: PathBuf,
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// Spectral channels to use, e.g. 0-59.
    #[arg(long, value_parser = parse_list)]
    pub(crate) specs: Option<IndexList>,
    /// Also map and fit N spectral bands of (near) equal width beside the co-add of every
    /// spectral channel: maps.parquet and fits.csv carry the band, the report plots FWHM
    /// against frequency per feed.
    #[arg(long, value_name = "N", conflicts_with = "spec_group")]
    pub(crate) spec_bins: Option<usize>,
    /// One explicit spectral band (e.g. 0-19); repeat for more bands, in the order given.
    #[arg(long, value_parser = parse_list, value_name = "LIST")]
    pub(crate) spec_group: Vec<IndexList>,
    /// Polarisations to use.
    #[arg(long, value_parser = parse_list)]
    pub(crate) pols: Option<IndexList>,
    /// Spike threshold (robust σ).
    #[arg(long, default_value_t = 6.0)]
    pub(crate) spike_threshold: f64,
    /// Samples masked either side of a spike.
    #[arg(long, default_value_t = 2)]
    pub(crate) spike_dilate: usize,
    /// Largest fraction of a dwell's window that may be masked before the dwell is flagged.
    #[arg(long, default_value_t = 0.2)]
    pub(crate) max_masked_fraction: f64,
    /// Per-dwell SNR above which a dwell pins its channel's response phase.
    #[arg(long, default_value_t = 5.0)]
    pub(crate) phase_snr_min: f64,
    /// Baseline polynomial order of the lock-in fit.
    #[arg(long, default_value_t = 1)]
    pub(crate) baseline_order: usize,
    /// `auto` or a detector − mapper offset in seconds.
    #[arg(long, default_value = "auto")]
    pub(crate) clock_offset: String,
    /// Skip the tie-point drift correction.
    #[arg(long)]
    pub(crate) no_drift: bool,
    /// Pixel DX,DY (m) for plans without a grid.
    #[arg(long, value_parser = parse_point)]
    pub(crate) pixel: Option<Point>,
    /// Co-add both polarisations of a feed into one map (labelled pol 2).
    #[arg(long)]
    pub(crate) combine_pols: bool,
    /// Memory budget (MB) for one block of streamed samples.
    #[arg(long, default_value_t = 1024.0)]
    pub(crate) memory_mb: f64,
    /// Predicted beams to compare the fits with.
    #[arg(long)]
    pub(crate) predicted: Option<PathBuf>,
    /// An alignment model (as for `hotspot align`): the fits are solved against it and the
    /// report gains the alignment solution (files in OUT/alignment/).
    #[arg(long)]
    pub(crate) model: Option<PathBuf>,
    /// Print the wall time of every stage (read, clock, lock-in, QA, calibration, co-add,
    /// write, fit, report, publish); they are in provenance.json and summary.json either way.
    #[arg(long)]
    pub(crate) timings: bool,
    /// Channels whose timestreams beammap.rrd records, e.g. m0r03c05,m1r03c05 (default: one
    /// channel of each feed with a converged fit; at most 64).
    #[arg(long, value_delimiter = ',')]
    pub(crate) channels_to_log: Vec<String>,
    /// Print summary.json (software, command, inputs, per-beam results with errors, the
    /// mirror's headline, warnings) instead of the tables.
    #[arg(long)]
    pub(crate) json: bool,
    /// Reduce the run while it is being made: each dwell is demodulated as soon as the
    /// timestreams cover it (one `live:` line per dwell), and when the plan is complete or
    /// the run records its end (or on Ctrl-C, marked partial) the products of `reduce` are
    /// written. MCE flat files and netCDF archive folders can be followed; Parquet cannot.
    #[arg(long)]
    pub(crate) follow: bool,
    /// With --follow: seconds without a new frame or dwell after which the reduction stops
    /// waiting and writes what it has, marked partial (default: wait until the run ends).
    #[arg(long, value_name = "S", requires = "follow")]
    pub(crate) give_up_after: Option<f64>,
    /// With --follow: stream the live view (maps filling, ellipses converging, the raft,
    /// progress) to a running Rerun viewer or server, e.g. rerun+http://127.0.0.1:9876/proxy.
    #[arg(long, value_name = "URL", requires = "follow", conflicts_with_all = ["spawn", "live_rrd"])]
    pub(crate) connect: Option<String>,
    /// With --follow: start a Rerun viewer for the live view.
    #[arg(long, requires = "follow", conflicts_with = "live_rrd")]
    pub(crate) spawn: bool,
    /// With --follow: record the live view to FILE.rrd (beside the final beammap.rrd).
    #[arg(long, value_name = "FILE", requires = "follow")]
    pub(crate) live_rrd: Option<PathBuf>,
}

impl ReduceArgs {
    pub(crate) fn run(&self) -> hotspot::Result<String> {
        if self.follow {
            // Before anything else is read: a file that cannot grow cannot be followed.
            hotspot::pipeline::follow::refuse_static_inputs(&self.timestreams)?;
        }
        let clock_offset = match self.clock_offset.as_str() {
            "auto" => ClockOffset::auto(),
            text => {
                ClockOffset::Fixed(text.parse::<f64>().ok().filter(|s| s.is_finite() && s.abs() < 1e6).ok_or_else(
                    || hotspot::Error::Rejected(format!("--clock-offset must be 'auto' or seconds, found {text:?}")),
                )?)
            }
        };
        let spec_bands = match (self.spec_bins, self.spec_group.is_empty()) {
            (Some(n), _) => Some(SpecBinning::Equal(n)),
            (None, false) => Some(SpecBinning::Groups(self.spec_group.iter().map(|g| g.0.clone()).collect())),
            (None, true) => None,
        };
        if let Some(problem) = spec_bands.as_ref().and_then(SpecBinning::problem) {
            let flag = if self.spec_bins.is_some() { "--spec-bins" } else { "--spec-group" };
            return Err(hotspot::Error::Rejected(format!("{flag} {problem}")));
        }
        let config = ReduceConfig {
            specs: self.specs.clone().map(|l| l.0),
            spec_bands,
            pols: self.pols.clone().map(|l| l.0),
            spike_threshold: self.spike_threshold,
            spike_dilate: self.spike_dilate,
            max_masked_fraction: self.max_masked_fraction,
            phase_snr_min: self.phase_snr_min,
            baseline_order: self.baseline_order,
            clock_offset,
            drift: !self.no_drift,
            pixel: self.pixel,
            combine_pols: self.combine_pols,
            memory_mb: self.memory_mb,
        };
        // The CLI names its own flags for the settings it cannot use.
        if let Some((name, problem)) = config.invalid_setting() {
            let flag = name.replace('_', "-");
            return Err(hotspot::Error::Rejected(format!("--{flag} {problem}")));
        }
        // And for a selection that keeps no channel of the map (the reduction would refuse
        // it naming the map's column; here it is the flag that is wrong).
        let map = hotspot::instrument::channels::ChannelMap::read(&self.channels)?;
        if let Some((name, problem)) = map.selection_problem(config.specs.as_deref(), config.pols.as_deref()) {
            return Err(hotspot::Error::Rejected(format!("--{name} {problem} ({})", self.channels.display())));
        }
        let inputs = ReduceInputs {
            timestreams: self.timestreams.clone(),
            runfile: self.runfile.clone(),
            archive_t0: self.t0,
            channels: self.channels.clone(),
            run: self.run.clone(),
            out: self.out.clone(),
        };
        let printing = commands::beams::Printing { timings: self.timings, json: self.json };
        let choice = commands::beams::ReduceChoice {
            predicted: self.predicted.as_deref(),
            channels_to_log: &self.channels_to_log,
            model: self.model.as_deref(),
        };
        if self.follow {
            use hotspot::publish::rerun_log::RerunTarget;
            let view = match (&self.connect, self.spawn, &self.live_rrd) {
                (Some(url), _, _) => Some(RerunTarget::Connect(url.clone())),
                (None, true, _) => Some(RerunTarget::Spawn),
                (None, false, Some(file)) => Some(RerunTarget::Save(file.clone())),
                (None, false, None) => None,
            };
            let settings =
                hotspot::pipeline::follow::FollowSettings { give_up_s: self.give_up_after, view, ..Default::default() };
            if settings.give_up_s.is_some_and(|s| !(s.is_finite() && s > 0.0)) {
                return Err(hotspot::Error::Rejected("--give-up-after must be a positive number of seconds".into()));
            }
            let stop = crate::cli::stop_flag();
            let say = |line: &str| crate::cli::output::out_line(format_args!("{line}"));
            return commands::beams::reduce_follow(&inputs, &config, choice, &settings, &stop, &say, &TerminalProgress);
        }
        commands::beams::reduce(&inputs, &config, choice, printing, &TerminalProgress)
    }
}

/// Arguments of `hotspot synth`.
#[derive(Args)]
pub(crate) struct SynthArgs {
    /// Run directory (dwells.csv, chop_edges.csv).
    #[arg(long)]
    pub(crate) run: PathBuf,
    /// Beams `feed,pol,x0_m,y0_m,fwhm_major_m,fwhm_minor_m,theta_rad` (pol may be *).
    #[arg(long)]
    pub(crate) beams: PathBuf,
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// mce, parquet or both.
    #[arg(long, default_value = "both")]
    pub(crate) format: SynthFormat,
    #[arg(long, default_value_t = 1)]
    pub(crate) seed: u64,
    /// Feeds, e.g. 0-15 or 0,3,5.
    #[arg(long, default_value = "0-15", value_parser = parse_list)]
    pub(crate) feeds: IndexList,
    /// Polarisations (= MCEs).
    #[arg(long, default_value = "0-1", value_parser = parse_list)]
    pub(crate) pols: IndexList,
    /// Spectral channels.
    #[arg(long, default_value = "0-59", value_parser = parse_list)]
    pub(crate) specs: IndexList,
    /// Per-sample SNR at the beam peak (inf = noiseless).
    #[arg(long, default_value_t = 1.0)]
    pub(crate) snr: f64,
    /// Detector time constant (s).
    #[arg(long, default_value_t = 0.01)]
    pub(crate) tau: f64,
    /// 1/f knee (Hz); 0 = white noise.
    #[arg(long, default_value_t = 0.0)]
    pub(crate) knee: f64,
    /// Fractional gain drift over the run.
    #[arg(long, default_value_t = 0.0)]
    pub(crate) drift: f64,
    /// Spike probability per sample.
    #[arg(long, default_value_t = 0.0, value_parser = parse_probability)]
    pub(crate) spikes: f64,
    /// Frames to drop.
    #[arg(long, default_value_t = 0)]
    pub(crate) dropped_frames: usize,
    /// Dead channels.
    #[arg(long, default_value_t = 0)]
    pub(crate) dead: usize,
    /// Detector clock minus mapper clock (s).
    #[arg(long, default_value_t = 0.0)]
    pub(crate) clock_offset: f64,
    /// FWHM ∝ 1/ν across the band.
    #[arg(long)]
    pub(crate) fwhm_scaling: bool,
    /// Source amplitude at the beam peak (detector units).
    #[arg(long, default_value_t = 1000.0)]
    pub(crate) amplitude: f64,
}

impl SynthArgs {
    pub(crate) fn config(&self) -> SynthConfig {
        SynthConfig {
            feeds: self.feeds.0.clone(),
            pols: self.pols.0.clone(),
            specs: self.specs.0.clone(),
            snr: self.snr,
            tau: self.tau,
            knee: self.knee,
            drift: self.drift,
            spikes: self.spikes,
            dropped_frames: self.dropped_frames,
            dead: self.dead,
            clock_offset: self.clock_offset,
            fwhm_scaling: self.fwhm_scaling,
            amplitude: self.amplitude,
            format: self.format,
            seed: self.seed,
        }
    }
}

/// A list of indices given as ranges.
#[derive(Clone, Debug)]
pub(crate) struct IndexList(Vec<u32>);

/// "0-15", "0,3,5" or "0-3,8".
/// Most indices a list may name.
const MAX_LIST: u32 = 10_000;

pub(crate) fn parse_list(text: &str) -> Result<IndexList, String> {
    let mut values = Vec::new();
    for part in text.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let number = |s: &str| {
            s.trim().parse::<u32>().map_err(|_| format!("expected an index or a range like 0-15, found {part:?}"))
        };
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b) = (number(a)?, number(b)?);
                // TIME has 60 spectral channels and 16 feeds: a list of millions is a typo.
                if b.saturating_sub(a) >= MAX_LIST {
                    return Err(format!("the range {part:?} names more than {MAX_LIST} indices"));
                }
                values.extend(a..=b);
            }
            None => values.push(number(part)?),
        }
        if values.len() > MAX_LIST as usize {
            return Err(format!("more than {MAX_LIST} indices"));
        }
    }
    Ok(IndexList(values))
}

/// A probability: a number from 0 to 1.
pub(crate) fn parse_probability(text: &str) -> Result<f64, String> {
    text.trim()
        .parse::<f64>()
        .ok()
        .filter(|p| (0.0..=1.0).contains(p))
        .ok_or_else(|| format!("expected a probability from 0 to 1, found {text:?}"))
}

/// A UNIX time (s) a measurement can carry: finite, within `clock::UNIX_TIMES`.
pub(crate) fn parse_unix_time(text: &str) -> Result<f64, String> {
    let range = hotspot::clock::UNIX_TIMES;
    text.trim().parse::<f64>().ok().filter(|t| range.contains(t)).ok_or_else(|| {
        format!(
            "{text:?} is not a UNIX time a measurement can carry (seconds from {:.0} to {:.0}: 2001 to 5138)",
            range.start(),
            range.end()
        )
    })
}

pub(crate) fn parse_triple(text: &str) -> Result<[f64; 3], String> {
    let values: Vec<f64> = text
        .split(',')
        .map(|v| v.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("expected X,Y,Z in metres, found {text:?}"))?;
    let values = <[f64; 3]>::try_from(values).map_err(|_| format!("expected X,Y,Z in metres, found {text:?}"))?;
    // A position in the mapper frame: NaN or a value past the edge of f64 poisons every
    // error computed from it (and every figure drawn from those).
    if !values.iter().all(|v| v.is_finite() && v.abs() <= MAX_POSITION_M) {
        return Err(format!("expected X,Y,Z in metres, each finite and within ±{MAX_POSITION_M} m, found {text:?}"));
    }
    Ok(values)
}

/// Largest coordinate (m) a position flag takes: far beyond any mapper frame.
const MAX_POSITION_M: f64 = 1000.0;

/// `hotspot photo …`: photogrammetry of the raft.
#[derive(clap::Subcommand)]
pub(crate) enum PhotoCommand {
    /// Printable PNGs of the ChArUco calibration board and the loose targets (each named
    /// with its physical size and carrying its resolution, so it prints true to size), and
    /// the board file they were drawn from.
    Board {
        /// Board file (TOML: dictionary, squares, square_mm, marker_mm, first_id, targets);
        /// default: the reference's 15 × 20 × 12 mm board with 8.82 mm markers and the
        /// 24.93 mm targets 998 (origin) and 999 (raft).
        #[arg(long)]
        board: Option<PathBuf>,
        /// Print resolution (dots per inch).
        #[arg(long, default_value_t = 600.0)]
        dpi: f64,
        /// Folder for the PNGs and board.toml (created if missing).
        #[arg(long)]
        out: PathBuf,
    },
    /// Camera calibration from photographs of the ChArUco board (JPEG/PNG, EXIF
    /// orientation ignored): pinhole + rational distortion, principal point held at the
    /// image centre; a view counts when ≥ 95 % of the corners are found. Writes the camera
    /// file and, beside it, coverage.png and residuals.png.
    Calibrate {
        /// Folder of photographs (every file not hidden must be a JPEG or PNG).
        #[arg(long)]
        images: PathBuf,
        /// Board file (default: the reference's board).
        #[arg(long)]
        board: Option<PathBuf>,
        /// Camera file to write (TOML).
        #[arg(long)]
        out: PathBuf,
    },
    /// What the detector finds in each photograph: every marker (markers.csv: image, id,
    /// corner 0-3 in OpenCV's order, x_px, y_px with pixel centres at integer coordinates,
    /// residual_px) and ChArUco corner (charuco.csv), and one line per photograph.
    Detect {
        /// Folder of photographs (every file not hidden must be a JPEG or PNG).
        #[arg(long)]
        images: PathBuf,
        /// Board file (default: the reference's board and targets).
        #[arg(long)]
        board: Option<PathBuf>,
        /// Camera file: each marker corner's residual_px is then how far the lens-aware
        /// edge refit moves it.
        #[arg(long)]
        camera: Option<PathBuf>,
        /// Also draw what was found over each photograph: OUT/overlays/<photo>.png.
        #[arg(long)]
        overlays: bool,
        /// Folder for markers.csv and charuco.csv (created if missing).
        #[arg(long)]
        out: PathBuf,
    },
    /// Raft positions from photographs of the board and the origin and raft targets, one
    /// photograph per dwell of the plan in order: measured.csv (what `accuracy` reads) and
    /// images.csv (markers, corners, reprojection error, distance per photograph).
    Measure {
        /// Folder of photographs, one per dwell, sorted by name in the plan's order.
        #[arg(long)]
        images: PathBuf,
        /// Camera file from `photo calibrate`.
        #[arg(long)]
        camera: PathBuf,
        /// The plan the photographs follow.
        #[arg(long)]
        plan: PathBuf,
        /// Match photographs to dwells by EXIF capture time against this run directory's
        /// dwell windows instead of by order (photographs outside every dwell are skipped).
        #[arg(long)]
        run: Option<PathBuf>,
        /// The camera clock's offset from UTC (hours, e.g. -7) for photographs whose EXIF
        /// gives local time without a zone; with --run.
        #[arg(long, requires = "run", allow_hyphen_values = true)]
        camera_utc_offset: Option<f64>,
        /// Board file (default: the reference's board and targets 998 origin, 999 raft).
        #[arg(long)]
        board: Option<PathBuf>,
        /// Folder for measured.csv and images.csv (created if missing).
        #[arg(long)]
        out: PathBuf,
        /// Also draw what was found over each photograph: OUT/overlays/<photo>.png.
        #[arg(long)]
        overlays: bool,
    },
}
