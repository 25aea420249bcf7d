//! Time for the loop: a microsecond [`Clock`] the caller owns. The loop only
//! measures with it (how long a tick's work took, against its deadline);
//! how much it plans per tick is fixed in iterations, so a run does the same
//! work on any clock.

/// Microsecond time source.
pub trait Clock {
    /// Microseconds since an arbitrary origin.
    fn now_us(&self) -> u64;
}

/// A deterministic clock for tests: it moves when told, and also by
/// `per_read` microseconds at every read, which models the cost of the work
/// done between two reads.
#[derive(Debug, Default)]
pub struct MockClock {
    now: core::cell::Cell<u64>,
    per_read: core::cell::Cell<u64>,
}

impl MockClock {
    /// A clock charging `per_read` microseconds per read.
    pub fn new(per_read: u64) -> Self {
        Self {
            now: core::cell::Cell::new(0),
            per_read: core::cell::Cell::new(per_read),
        }
    }

    /// Move time forward.
    pub fn advance(&self, us: u64) {
        self.now.set(self.now.get() + us);
    }

    /// Charge `us` per read from now on (work got slower or faster).
    pub fn set_per_read(&self, us: u64) {
        self.per_read.set(us);
    }
}

impl Clock for MockClock {
    fn now_us(&self) -> u64 {
        let t = self.now.get();
        self.now.set(t + self.per_read.get());
        t
    }
}

/// The host's monotonic clock.
#[cfg(feature = "std")]
#[derive(Debug)]
pub struct StdClock(std::time::Instant);

#[cfg(feature = "std")]
impl Default for StdClock {
    fn default() -> Self {
        Self(std::time::Instant::now())
    }
}

#[cfg(feature = "std")]
impl Clock for StdClock {
    fn now_us(&self) -> u64 {
        self.0.elapsed().as_micros() as u64
    }
}
