//! A criterion measurement of the benchmark thread's CPU time, shared by
//! the benches that honour `S3F_BENCH_CPU_TIME=1`.

use criterion::measurement::{Measurement, ValueFormatter, WallTime};

/// The benchmark thread's CPU time (`S3F_BENCH_CPU_TIME=1`): on a machine
/// shared with other work, wall time counts the time the thread waits for a
/// core; CPU time does not (it still counts the caches others disturb).
pub struct CpuTime;

impl CpuTime {
    fn now() -> u64 {
        #[cfg(unix)]
        {
            let mut t = libc::timespec {
                tv_sec: 0,
                tv_nsec: 0,
            };
            // SAFETY: `t` is a valid timespec to write into.
            unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut t) };
            t.tv_sec as u64 * 1_000_000_000 + t.tv_nsec as u64
        }
        #[cfg(not(unix))]
        {
            0
        }
    }
}

impl Measurement for CpuTime {
    type Intermediate = u64;
    type Value = u64;
    fn start(&self) -> u64 {
        Self::now()
    }
    fn end(&self, i: u64) -> u64 {
        Self::now().saturating_sub(i)
    }
    fn add(&self, a: &u64, b: &u64) -> u64 {
        a + b
    }
    fn zero(&self) -> u64 {
        0
    }
    fn to_f64(&self, v: &u64) -> f64 {
        *v as f64
    }
    fn formatter(&self) -> &dyn ValueFormatter {
        // Nanoseconds, as wall time's.
        WallTime.formatter()
    }
}
