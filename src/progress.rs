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
