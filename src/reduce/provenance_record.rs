//! The reduction's provenance record assembled from its inputs (hashed), its settings and
//! its outcome — what `provenance.json` says about one run of `reduce`.

use std::path::PathBuf;

use crate::error::Result;
use crate::reduce::bands::SpecBinning;
use crate::reduce::products::{self, InputFile, Parameters, Provenance, ResultsRecord, Software};
use crate::reduce::{ClockOffset, ReduceConfig, ReduceInputs, ReduceOutcome};
use crate::rundir::{sha256_file, RunFiles};

/// The provenance record: inputs with their SHA-256 (`hashes` were computed while the
/// timestream files were read), every setting, and the outcome.
pub(super) fn provenance(
    inputs: &ReduceInputs,
    hashes: &[(PathBuf, String)],
    config: &ReduceConfig,
    outcome: &ReduceOutcome,
) -> Result<Provenance> {
    let record = |p: &std::path::Path, sha256: String| InputFile::located(p, sha256);
    let mut files: Vec<InputFile> = hashes.iter().map(|(p, h)| record(p, h.clone())).collect();
    let run_files = RunFiles::new(&inputs.run);
    for p in [inputs.channels.clone(), run_files.dwells(), run_files.edges()] {
        files.push(record(&p, sha256_file(&p)?));
    }
    Ok(Provenance {
        inputs: files,
        parameters: Parameters {
            archive_t0: inputs.archive_t0,
            baseline_order: config.baseline_order,
            clock_offset: match config.clock_offset {
                ClockOffset::Auto { range } => format!("auto (±{range} s)"),
                ClockOffset::Fixed(s) => format!("{s} s"),
            },
            combine_pols: config.combine_pols,
            drift_correction: config.drift,
            max_masked_fraction: config.max_masked_fraction,
            memory_mb: config.memory_mb,
            phase_snr_min: config.phase_snr_min,
            pixel_m: config.pixel.map(|p| [p.x, p.y]),
            pols: config.pols.clone(),
            spec_bands: config.spec_bands.as_ref().map(SpecBinning::to_string),
            specs: config.specs.clone(),
            spike_dilate_samples: config.spike_dilate,
            spike_threshold_sigma: config.spike_threshold,
        },
        results: ResultsRecord {
            bands: outcome
                .bands
                .iter()
                .map(|b| products::BandRecord {
                    band: b.band.index,
                    freq_ghz: b.band.frequency_ghz,
                    specs: b.specs.clone(),
                })
                .collect(),
            blocks: outcome.blocks,
            channels_flagged: outcome.channels_flagged.clone(),
            channels_used: outcome.channels_used,
            clock_offset_interval_s: outcome.clock_offset_interval.map(|(low, high)| [low, high]),
            clock_offset_s: outcome.clock_offset,
            misassigned_channels: outcome.misassigned.clone(),
            clock_search: outcome.clock_search.map(|w| products::ClockSearchRecord {
                range_s: w.range,
                step_s: w.step,
                best_s: w.offset,
                runner_up_s: w.runner_up,
                significance_sigma: w.significance,
            }),
            dwells: outcome.dwells,
            dwells_flagged: outcome.dwells_flagged,
            maps: outcome.maps,
            tie_point_gain_scatter: outcome.drift.as_ref().and_then(|d| d.scatter),
            drift: outcome.drift.clone(),
            timestream_gaps: outcome.timestream_gaps.clone(),
            stage_seconds: outcome.timings.clone(),
        },
        software: Software {
            name: "hotspot".into(),
            version: env!("CARGO_PKG_VERSION").into(),
            command: std::env::args().collect(),
            created_utc: crate::rundir::utc_string(crate::clock::unix_now()),
        },
    })
}
