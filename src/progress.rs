//! Progress reporting as the library sees it: a small trait the caller implements (the
//! CLI draws terminal bars with it), so no stage depends on a progress-bar crate and a
//! library user can log, count or ignore progress.

/// Something that can show the progress of named stages.
pub trait Progress: Sync {
    /// A stage of `total` units (frames, rows, …) begins.
    fn stage(&self, name: &str, total: u64) -> Box<dyn Stage + '_>;
}

/// One running stage; it ends when dropped.
pub trait Stage: Send + Sync {
    /// `units` more are done.
    fn advance(&self, units: u64);
}

/// Shows nothing: the default for library callers and tests.
#[derive(Debug, Clone, Copy, Default)]
pub struct Silent;

struct SilentStage;

impl Stage for SilentStage {
    fn advance(&self, _units: u64) {}
}

impl Progress for Silent {
    fn stage(&self, _name: &str, _total: u64) -> Box<dyn Stage + '_> {
        Box::new(SilentStage)
    }
}

/// The wall time of one named stage.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StageTime {
    pub stage: String,
    pub seconds: f64,
}

/// Wall times of a run's stages, in the order they ran: where the time went.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(transparent)]
pub struct Timings(pub Vec<StageTime>);

impl Timings {
    /// Runs `work` as the stage `name`, recording its wall time.
    pub fn time<T>(&mut self, name: &str, work: impl FnOnce() -> T) -> T {
        let started = std::time::Instant::now();
        let value = work();
        self.0.push(StageTime { stage: name.to_string(), seconds: started.elapsed().as_secs_f64() });
        value
    }

    pub fn extend(&mut self, other: &Timings) {
        self.0.extend(other.0.iter().cloned());
    }

    pub fn total(&self) -> f64 {
        self.0.iter().map(|s| s.seconds).sum()
    }

    /// `read 0.12 s, clock 0.30 s, … (total 1.23 s)`.
    pub fn line(&self) -> String {
        let stages: Vec<String> = self.0.iter().map(|s| format!("{} {:.3} s", s.stage, s.seconds)).collect();
        format!("{} (total {:.3} s)", stages.join(", "), self.total())
    }
}
