//! The integration suite, one test binary with a module per subject.
//!
//! Each file was once its own test binary; every binary links the whole library with polars
//! and rerun (~150 MB each), and thirty of them filled CI's disk and spent minutes linking.
//! `HOTSPOT_LONG_TESTS=1 cargo test` also runs the long studies (see `common::long_tests`).

mod common;

mod accuracy;
mod align;
mod batch;
mod calibrate_geometry;
mod conventions;
mod executive;
mod fit;
mod follow;
mod frequency;
mod geometry;
mod hardware;
mod independent_alignment;
mod independent_defaults;
mod independent_measurement;
mod instrument;
mod kinematics;
mod layers;
mod lockin;
mod mutation;
mod netcdf;
mod optics;
mod photo;
mod pipeline;
mod plan;
mod publish;
mod qa;
mod reduce;
mod robustness;
mod synth;
mod telemetry;
mod workspace;
