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
    /// The earlier stage this one ran side by side with (their times overlap).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub alongside: Option<String>,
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
        self.record(name, started.elapsed().as_secs_f64(), None);
        value
    }

    /// Records a stage timed elsewhere; `alongside` names the earlier stage it overlapped.
    pub fn record(&mut self, name: &str, seconds: f64, alongside: Option<&str>) {
        self.0.push(StageTime { stage: name.to_string(), seconds, alongside: alongside.map(str::to_string) });
    }

    pub fn extend(&mut self, other: &Timings) {
        self.0.extend(other.0.iter().cloned());
    }

    /// The wall time of all stages: a stage run alongside another adds only what it took
    /// beyond that one.
    pub fn total(&self) -> f64 {
        self.0
            .iter()
            .map(|s| {
                let partner = s.alongside.as_ref().and_then(|a| self.0.iter().find(|o| &o.stage == a));
                partner.map_or(s.seconds, |p| (s.seconds - p.seconds).max(0.0))
            })
            .sum()
    }

    /// `read 0.12 s, clock 0.30 s, …, publish 0.15 s (alongside report) (total 1.23 s)`.
    pub fn line(&self) -> String {
        let stages: Vec<String> = self
            .0
            .iter()
            .map(|s| match &s.alongside {
                Some(a) => format!("{} {:.3} s (alongside {a})", s.stage, s.seconds),
                None => format!("{} {:.3} s", s.stage, s.seconds),
            })
            .collect();
        format!("{} (total {:.3} s)", stages.join(", "), self.total())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stage_run_alongside_another_adds_only_what_it_took_beyond_it() {
        let mut timings = Timings::default();
        timings.record("fit", 0.5, None);
        timings.record("report", 2.0, None);
        timings.record("publish", 3.0, Some("report"));
        // 0.5 + 2.0, then the recording's 3.0 less the 2.0 it shared with the report.
        assert!((timings.total() - 3.5).abs() < 1e-12);
        assert!(timings.line().contains("publish 3.000 s (alongside report)"), "{}", timings.line());
        // The shorter of the two adds nothing; an unknown partner counts in full.
        timings.0[2].seconds = 1.0;
        assert!((timings.total() - 2.5).abs() < 1e-12);
        timings.0[2].alongside = Some("nothing".into());
        assert!((timings.total() - 3.5).abs() < 1e-12);
        // Serialised only where it applies (summary.json's stage entries stay as they were).
        let json = serde_json::to_string(&timings).unwrap();
        assert_eq!(json.matches("alongside").count(), 1, "{json}");
        assert_eq!(serde_json::from_str::<Timings>(&json).unwrap(), timings);
    }
}
