//! A measurement on disk, as `docs/formats.md` describes the files: `run/` (`run.toml`,
//! `dwells.csv`, `chop_edges.csv`, `events.log`), `channels.csv` (with any misassignments)
//! and `channels_true.csv`, `timestreams.parquet`, and the truth: `truth.csv` (the beams, in
//! the beam-table format so `reduce --predicted` reads it, plus `amplitude_adu`),
//! `channel_truth.csv`, `dwell_truth.csv`, `glitches.csv`, `glitch_samples.csv` and
//! `truth.toml`. Every file is written to a temporary name and renamed into place.

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use polars::prelude::*;

use crate::{Measurement, Tie};

/// The paths of a written measurement.
#[derive(Clone, Debug)]
pub struct Written {
    pub dir: PathBuf,
    pub run: PathBuf,
    pub channels: PathBuf,
    pub channels_true: PathBuf,
    pub timestreams: PathBuf,
    pub truth: PathBuf,
}

fn atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let tmp = path.with_extension(format!("{}.tmp", path.extension().and_then(|e| e.to_str()).unwrap_or("")));
    {
        let mut file = std::fs::File::create(&tmp)?;
        file.write_all(bytes)?;
        file.sync_all()?;
    }
    std::fs::rename(&tmp, path)
}

/// UTC text of a UNIX time, `YYYY-MM-DDTHH:MM:SS.sssZ` (civil date from days since the epoch).
fn utc(unix: f64) -> String {
    let millis = (unix * 1000.0).round() as i64;
    let (days, ms) = (millis.div_euclid(86_400_000), millis.rem_euclid(86_400_000));
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}.{:03}Z",
        ms / 3_600_000,
        ms / 60_000 % 60,
        ms / 1000 % 60,
        ms % 1000
    )
}

impl Measurement {
    /// Writes everything into `dir` (created if needed).
    pub fn write(&self, dir: &Path) -> std::io::Result<Written> {
        let run = dir.join("run");
        std::fs::create_dir_all(&run)?;
        self.write_run(&run)?;
        let channels = dir.join("channels.csv");
        let channels_true = dir.join("channels_true.csv");
        self.write_channels(&channels, |c| c.written_feed, |_| true)?;
        self.write_channels(&channels_true, |c| c.feed, |_| true)?;
        let timestreams = dir.join("timestreams.parquet");
        self.write_timestreams(&timestreams)?;
        let truth = dir.join("truth.csv");
        self.write_truth(dir)?;
        Ok(Written { dir: dir.to_path_buf(), run, channels, channels_true, timestreams, truth })
    }

    /// A channel map, each channel under `feed(channel)` and marked good where `good(channel)`.
    pub fn write_channels(
        &self,
        path: &Path,
        feed: impl Fn(&crate::Channel) -> u32,
        good: impl Fn(&crate::Channel) -> bool,
    ) -> std::io::Result<()> {
        let mut text = String::from("channel,mce,mux_row,mux_col,feed,pol,spec,good\n");
        for c in &self.channels {
            let ok = u8::from(good(c));
            writeln!(text, "{},{},{},{},{},{},{},{ok}", c.name, c.mce, c.mux_row, c.mux_col, feed(c), c.pol, c.spec)
                .unwrap();
        }
        atomic(path, text.as_bytes())
    }

    fn write_run(&self, run: &Path) -> std::io::Result<()> {
        let cfg = &self.config;
        let mut toml = String::new();
        writeln!(toml, "software_version = \"hotspot-measurement 0.1.0\"").unwrap();
        writeln!(toml, "start_time_unix = {:?}", cfg.run_start_unix).unwrap();
        writeln!(toml, "start_time_utc = \"{}\"", utc(cfg.run_start_unix)).unwrap();
        writeln!(toml, "plan_points = {}", self.dwells.len()).unwrap();
        writeln!(toml, "geometry = \"independent {} x {} raster\"", cfg.nx, cfg.ny).unwrap();
        writeln!(toml, "\n[hardware]\nmode = \"simulator\"\nseed = {}\nfaults = \"none\"", cfg.seed).unwrap();
        writeln!(toml, "\n[chop]\nhz = {:?}\nn_flashes = {}\nduty = 0.5", cfg.chop_hz, cfg.periods_per_dwell).unwrap();
        atomic(&run.join("run.toml"), toml.as_bytes())?;

        let mut dwells = String::from(
            "point_id,role,row,col,x_m,y_m,sources,t_start,t_end,chop_hz,n_flashes,duty,enc_sw,enc_nw,enc_ne,enc_se\n",
        );
        let mut edges = String::from("point_id,t,state\n");
        // Encoder counts are metadata the reduction does not use: cable lengths from the
        // corners of a 0.6 × 0.46 m frame at 40 000 ticks per 0.1 m of cable.
        let corners = [(0.0, 0.0), (0.0, 0.46), (0.6, 0.46), (0.6, 0.0)];
        let mut events =
            format!("{} run started: {} points (hotspot-measurement)\n", utc(cfg.run_start_unix), self.dwells.len());
        for d in &self.dwells {
            let enc: Vec<String> = corners
                .iter()
                .map(|(cx, cy)| (((d.x - cx).powi(2) + (d.y - cy).powi(2)).sqrt() * 400_000.0).round().to_string())
                .collect();
            writeln!(
                dwells,
                "{},{},{},{},{:?},{:?},1,{:?},{:?},{:?},{},0.5,{}",
                d.point_id,
                d.role.name(),
                d.row,
                d.col,
                d.x,
                d.y,
                d.t_start(),
                d.t_end(),
                cfg.chop_hz,
                cfg.periods_per_dwell,
                enc.join(",")
            )
            .unwrap();
            for (t, state) in &d.edges {
                writeln!(edges, "{},{t:?},{state}", d.point_id).unwrap();
            }
        }
        let end = self.dwells.last().map_or(cfg.run_start_unix, |d| d.t_end());
        writeln!(events, "{} run complete: {} dwells", utc(end), self.dwells.len()).unwrap();
        atomic(&run.join("dwells.csv"), dwells.as_bytes())?;
        atomic(&run.join("chop_edges.csv"), edges.as_bytes())?;
        atomic(&run.join("events.log"), events.as_bytes())
    }

    /// Wide Parquet: `t` (f64, detector clock) and one f32 column per channel.
    pub fn write_timestreams(&self, path: &Path) -> std::io::Result<()> {
        let mut columns: Vec<Column> = vec![Column::new("t".into(), &self.t)];
        for (c, channel) in self.channels.iter().enumerate() {
            columns.push(Column::new(channel.name.as_str().into(), &self.data[c]));
        }
        let mut frame = DataFrame::new(self.t.len(), columns).map_err(std::io::Error::other)?;
        let tmp = path.with_extension("parquet.tmp");
        {
            let file = std::fs::File::create(&tmp)?;
            // Uncompressed: the dev-profile codec would cost more than the disk it saves.
            ParquetWriter::new(file)
                .with_compression(ParquetCompression::Uncompressed)
                .finish(&mut frame)
                .map_err(std::io::Error::other)?;
        }
        std::fs::rename(&tmp, path)
    }

    fn write_truth(&self, dir: &Path) -> std::io::Result<()> {
        let cfg = &self.config;
        let mut beams = String::from("feed,pol,x0_m,y0_m,fwhm_major_m,fwhm_minor_m,theta_rad,amplitude_adu\n");
        for b in &cfg.beams {
            writeln!(
                beams,
                "{},{},{:?},{:?},{:?},{:?},{:?},{:?}",
                b.feed, b.pol, b.x0, b.y0, b.fwhm_major, b.fwhm_minor, b.theta, b.amplitude
            )
            .unwrap();
        }
        atomic(&dir.join("truth.csv"), beams.as_bytes())?;

        let mut channels =
            String::from("channel,feed,pol,spec,written_feed,gain,sigma_white_adu,knee_hz,tau_s,dc_adu,dead\n");
        for c in &self.channels {
            writeln!(
                channels,
                "{},{},{},{},{},{:?},{:?},{:?},{:?},{:?},{}",
                c.name, c.feed, c.pol, c.spec, c.written_feed, c.gain, c.sigma, c.knee_hz, c.tau_s, c.dc, c.dead
            )
            .unwrap();
        }
        atomic(&dir.join("channel_truth.csv"), channels.as_bytes())?;

        let mut dwells = String::from("point_id,role,x_m,y_m,window_start_detector,window_end_detector,gain_drift\n");
        for (d, dwell) in self.dwells.iter().enumerate() {
            let (w0, w1) = dwell.window();
            writeln!(
                dwells,
                "{},{},{:?},{:?},{:?},{:?},{:?}",
                dwell.point_id,
                dwell.role.name(),
                dwell.x,
                dwell.y,
                w0 + cfg.clock_offset_s,
                w1 + cfg.clock_offset_s,
                self.dwell_gain[d]
            )
            .unwrap();
        }
        atomic(&dir.join("dwell_truth.csv"), dwells.as_bytes())?;

        let mut events =
            String::from("channel,first_sample,t_first,width,amplitude_adu,amplitude_sigma,tail_samples\n");
        let mut samples = String::from("channel,sample,t,added_adu,part\n");
        for g in &self.glitches {
            let name = &self.channels[g.channel].name;
            writeln!(
                events,
                "{name},{},{:?},{},{:?},{:?},{:?}",
                g.first_sample, self.t[g.first_sample], g.width, g.amplitude_adu, g.amplitude_sigma, g.tail_samples
            )
            .unwrap();
            // Every sample the glitch moves by at least 0.1 σ.
            for (k, added) in g.samples(self.t.len(), 0.1 * self.channels[g.channel].sigma) {
                let part = if k < g.first_sample + g.width { "core" } else { "tail" };
                writeln!(samples, "{name},{k},{:?},{added:?},{part}", self.t[k]).unwrap();
            }
        }
        atomic(&dir.join("glitches.csv"), events.as_bytes())?;
        atomic(&dir.join("glitch_samples.csv"), samples.as_bytes())?;

        let (tx, ty) = cfg.tie_position();
        let tie = match cfg.tie {
            Tie::OnBeam { feed } => format!("on_beam_of_feed_{feed}"),
            Tie::MirrorCentre => "mirror_centre".into(),
            Tie::At { .. } => "given".into(),
        };
        let names = |pick: &dyn Fn(&crate::Channel) -> bool| {
            let list: Vec<String> =
                self.channels.iter().filter(|c| pick(c)).map(|c| format!("\"{}\"", c.name)).collect();
            format!("[{}]", list.join(", "))
        };
        let mut toml = String::new();
        writeln!(toml, "seed = {}", cfg.seed).unwrap();
        writeln!(toml, "snr = {:?}", cfg.snr).unwrap();
        writeln!(toml, "sample_rate_hz = {:?}", cfg.sample_rate_hz).unwrap();
        writeln!(toml, "first_sample_t = {:?}", self.t[0]).unwrap();
        writeln!(toml, "samples = {}", self.t.len()).unwrap();
        writeln!(toml, "clock_offset_s = {:?}", cfg.clock_offset_s).unwrap();
        writeln!(toml, "tie = \"{tie}\"\ntie_x_m = {tx:?}\ntie_y_m = {ty:?}").unwrap();
        writeln!(toml, "gain_drift = \"{:?}\"", cfg.gain_drift).unwrap();
        writeln!(toml, "run_mean_gain = {:?}", self.run_mean_gain()).unwrap();
        writeln!(toml, "dead_channels = {}", names(&|c| c.dead)).unwrap();
        writeln!(toml, "misassigned_channels = {}", names(&|c| c.written_feed != c.feed)).unwrap();
        writeln!(toml, "glitch_events = {}", self.glitches.len()).unwrap();
        atomic(&dir.join("truth.toml"), toml.as_bytes())
    }
}
