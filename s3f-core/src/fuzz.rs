//! Settings of the property-based fuzz tests beside each reader: a small
//! fixed number of cases in `cargo test`, more with `S3F_FUZZ_CASES`
//! (e.g. `S3F_FUZZ_CASES=100000 cargo test -p s3f-core fuzz --release`).

use proptest::test_runner::Config;

/// `default` cases, or `S3F_FUZZ_CASES` when set; no regression files are
/// written into the source tree (a failure prints its minimal input).
pub(crate) fn config(default: u32) -> Config {
    let cases = std::env::var("S3F_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default);
    Config {
        failure_persistence: None,
        ..Config::with_cases(cases)
    }
}
