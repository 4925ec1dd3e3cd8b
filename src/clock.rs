//! Clocks: the one notion of time the executive and the simulator share.
//!
//! Every timestamp is f64 seconds since the UNIX epoch (UTC). Three clocks:
//! - [`WallClock`]: real time, real sleeps (the telescope);
//! - [`VirtualClock`]: discrete-event time that only moves when someone sleeps or waits,
//!   optionally paced to run K× faster than real time. In-process simulations use it, so
//!   their timestamps are exact and reproducible however loaded the machine is;
//! - [`ScaledClock`]: real time sped up K×, for a simulator in another process (over
//!   pseudo-terminals), where no clock can be shared.

use std::sync::{Mutex, OnceLock};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// Times a measurement can carry (UNIX s, 2001 to 5138): outside, a value is a unit or
/// parse mistake, a sync number, or a fill value — never a time to schedule or reduce by.
pub const UNIX_TIMES: std::ops::RangeInclusive<f64> = 1e9..=1e11;

/// A source of time that can also wait.
pub trait Clock: Send + Sync {
    /// Seconds since the UNIX epoch.
    fn now(&self) -> f64;
    /// Waits `seconds` of this clock's time.
    fn sleep(&self, seconds: f64);
    /// How much real time corresponds to `seconds` of this clock (for I/O timeouts).
    fn real_duration(&self, seconds: f64) -> Duration;
    /// Seconds on a clock that never steps, for scheduling intervals such as chop edges:
    /// UTC can jump when NTP corrects it, and a schedule built on it would stretch or
    /// squeeze a flash. Clocks that cannot step use their own time.
    fn monotonic(&self) -> f64 {
        self.now()
    }
}

/// The current real UNIX time.
pub fn unix_now() -> f64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
}

/// Real time.
#[derive(Debug, Default, Clone, Copy)]
pub struct WallClock;

impl Clock for WallClock {
    fn now(&self) -> f64 {
        unix_now()
    }

    fn sleep(&self, seconds: f64) {
        if seconds > 0.0 {
            std::thread::sleep(Duration::from_secs_f64(seconds));
        }
    }

    fn real_duration(&self, seconds: f64) -> Duration {
        Duration::from_secs_f64(seconds.max(0.0))
    }

    fn monotonic(&self) -> f64 {
        static ORIGIN: OnceLock<Instant> = OnceLock::new();
        ORIGIN.get_or_init(Instant::now).elapsed().as_secs_f64()
    }
}

/// Discrete-event time, optionally paced against real time.
#[derive(Debug)]
pub struct VirtualClock {
    now: Mutex<f64>,
    /// Real seconds slept per virtual second (0 = do not pace).
    pace: f64,
}

impl VirtualClock {
    /// Starts at `start` (UNIX s). `speedup` K > 0 paces it K× faster than real time;
    /// `None` runs as fast as the work allows.
    pub fn new(start: f64, speedup: Option<f64>) -> Self {
        VirtualClock { now: Mutex::new(start), pace: speedup.map_or(0.0, |k| 1.0 / k) }
    }

    /// Moves time forward to `t` (never backward).
    pub fn advance_to(&self, t: f64) {
        let mut now = self.now.lock().expect("clock lock");
        if t > *now {
            let step = t - *now;
            *now = t;
            drop(now);
            if self.pace > 0.0 {
                std::thread::sleep(Duration::from_secs_f64(step * self.pace));
            }
        }
    }
}

impl Clock for VirtualClock {
    fn now(&self) -> f64 {
        *self.now.lock().expect("clock lock")
    }

    fn sleep(&self, seconds: f64) {
        if seconds > 0.0 {
            self.advance_to(self.now() + seconds);
        }
    }

    fn real_duration(&self, seconds: f64) -> Duration {
        Duration::from_secs_f64((seconds * self.pace).max(0.0))
    }
}

/// Real time running K× fast from the moment it is created.
#[derive(Debug, Clone, Copy)]
pub struct ScaledClock {
    origin: Instant,
    origin_unix: f64,
    speedup: f64,
}

impl ScaledClock {
    pub fn new(speedup: f64) -> Self {
        ScaledClock { origin: Instant::now(), origin_unix: unix_now(), speedup: speedup.max(1e-9) }
    }
}

impl Clock for ScaledClock {
    fn now(&self) -> f64 {
        self.origin_unix + self.origin.elapsed().as_secs_f64() * self.speedup
    }

    fn sleep(&self, seconds: f64) {
        if seconds > 0.0 {
            std::thread::sleep(Duration::from_secs_f64(seconds / self.speedup));
        }
    }

    fn real_duration(&self, seconds: f64) -> Duration {
        Duration::from_secs_f64((seconds / self.speedup).max(0.0))
    }
}
