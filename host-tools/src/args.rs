//! Checked parsers for the CLI's options, for clap's `value_parser`: each
//! refuses what is not a number, NaN, an infinity and a value out of the
//! option's range, and clap prefixes the message with the option's name
//! (`error: invalid value '1e20' for '--time <TIME>': ...`). A number
//! accepted here is one the command can use: `--time` fits a
//! `std::time::Duration` (whose constructor panics past about 1.8e19 s),
//! a count of things to make is at least one.
//!
//! ```
//! # use host_tools::args;
//! assert!(args::positive_secs("1.5").is_ok());
//! assert!(args::positive_secs("1e20").is_err());
//! assert!(args::in_range(0.0f64, 1.0)("NaN").is_err());
//! ```

use crate::robot::RobotKind;
use s3f_core::Real;
use std::fmt::Display;
use std::str::FromStr;
use std::time::Duration;

/// A number an option may hold: parsed from text, ordered, and (for
/// floats) possibly not finite.
pub trait Number: FromStr + PartialOrd + Copy + Display + Send + Sync + 'static {
    /// Whether the value is finite (always, for integers).
    fn finite(self) -> bool;
}

macro_rules! number {
    (float: $($t:ty),*; int: $($i:ty),*) => {
        $(impl Number for $t { fn finite(self) -> bool { self.is_finite() } })*
        $(impl Number for $i { fn finite(self) -> bool { true } })*
    };
}
number!(float: f32, f64; int: u8, u16, u32, u64, usize, i32, i64);

fn parse<T: Number>(s: &str) -> Result<T, String> {
    let v: T = s
        .trim()
        .parse()
        .map_err(|_| format!("`{s}` is not a number"))?;
    if !v.finite() {
        return Err(format!("`{s}` is not a finite number"));
    }
    Ok(v)
}

/// A parser of values in `[lo, hi]`.
pub fn in_range<T: Number>(
    lo: T,
    hi: T,
) -> impl Fn(&str) -> Result<T, String> + Clone + Send + Sync + 'static {
    move |s| {
        let v = parse::<T>(s)?;
        if v < lo || v > hi {
            return Err(format!("{v} is outside [{lo}, {hi}]"));
        }
        Ok(v)
    }
}

/// A parser of values in `[lo, hi)` (e.g. a margin that must leave room).
pub fn in_half_open<T: Number>(
    lo: T,
    hi: T,
) -> impl Fn(&str) -> Result<T, String> + Clone + Send + Sync + 'static {
    move |s| {
        let v = parse::<T>(s)?;
        if v < lo || v >= hi {
            return Err(format!("{v} is outside [{lo}, {hi})"));
        }
        Ok(v)
    }
}

/// A parser of values of at least `lo` (and at most the type's largest).
pub fn at_least<T: Number>(
    lo: T,
) -> impl Fn(&str) -> Result<T, String> + Clone + Send + Sync + 'static {
    move |s| {
        let v = parse::<T>(s)?;
        if v < lo {
            return Err(format!("{v} is below {lo}"));
        }
        Ok(v)
    }
}

/// A parser of values strictly above `lo` (floats: a positive step, radius,
/// rate; `positive(0.0)`).
pub fn above<T: Number>(
    lo: T,
) -> impl Fn(&str) -> Result<T, String> + Clone + Send + Sync + 'static {
    move |s| {
        let v = parse::<T>(s)?;
        if v <= lo {
            return Err(format!("{v} must be above {lo}"));
        }
        Ok(v)
    }
}

/// A count of things to make or solve: at least one.
pub fn count(s: &str) -> Result<usize, String> {
    at_least(1usize)(s)
}

/// [`count`] for u64 counts.
pub fn count_u64(s: &str) -> Result<u64, String> {
    at_least(1u64)(s)
}

/// Seconds of a time budget: positive, finite, and within what a
/// `Duration` holds.
pub fn positive_secs(s: &str) -> Result<f64, String> {
    let v = above(0.0f64)(s)?;
    Duration::try_from_secs_f64(v).map_err(|_| {
        format!(
            "{v} s is beyond the longest budget ({} s)",
            Duration::MAX.as_secs()
        )
    })?;
    Ok(v)
}

/// Worker threads: 0 (all cores) up to [`MAX_THREADS`].
pub fn threads(s: &str) -> Result<usize, String> {
    in_range(0usize, MAX_THREADS)(s)
}

/// Most worker threads an option may ask for.
pub const MAX_THREADS: usize = 1024;

/// A fraction in [0, 1].
pub fn fraction(s: &str) -> Result<f64, String> {
    in_range(0.0f64, 1.0)(s)
}

/// A state of `robot` given to `flag` (values separated by commas or
/// spaces, in the robot's state order): exactly its state size, every value
/// finite; the message names the flag and the state value.
pub fn parse_state_for(robot: RobotKind, flag: &str, s: &str) -> Result<Vec<Real>, String> {
    let names = robot.state_names();
    let vals = s
        .split(|c: char| c == ',' || c.is_whitespace())
        .filter(|t| !t.is_empty())
        .enumerate()
        .map(|(i, t)| {
            let name = names.get(i).copied().unwrap_or("extra");
            parse::<Real>(t).map_err(|e| format!("{flag}: value {} ({name}): {e}", i + 1))
        })
        .collect::<Result<Vec<Real>, String>>()?;
    if vals.len() != robot.nx() {
        return Err(format!(
            "{flag}: {robot} needs {} values ({}), got {}",
            robot.nx(),
            names.join(" "),
            vals.len()
        ));
    }
    Ok(vals)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_budgets() {
        assert_eq!(positive_secs("2.5"), Ok(2.5));
        assert_eq!(positive_secs(" 1e3 "), Ok(1000.0));
        for bad in ["0", "-1", "NaN", "inf", "-inf", "1e20", "abc", ""] {
            let e = positive_secs(bad).unwrap_err();
            assert!(!e.is_empty(), "{bad}");
        }
        assert!(positive_secs("1e20")
            .unwrap_err()
            .contains("longest budget"));
        assert!(positive_secs("NaN")
            .unwrap_err()
            .contains("not a finite number"));
        assert!(positive_secs("x").unwrap_err().contains("not a number"));
    }

    #[test]
    fn ranges_and_counts() {
        let p = in_range(0.0f32, 1.0);
        assert_eq!(p("0.25"), Ok(0.25));
        assert_eq!(p("1"), Ok(1.0));
        assert!(p("1.5").unwrap_err().contains("outside [0, 1]"));
        assert!(p("NaN").is_err() && p("-0.1").is_err());
        let h = in_half_open(0.0f64, 0.5);
        assert_eq!(h("0.495"), Ok(0.495));
        assert!(h("0.5").unwrap_err().contains("outside [0, 0.5)"));
        assert_eq!(count("3"), Ok(3));
        assert!(count("0").unwrap_err().contains("below 1"));
        assert!(count("-2").unwrap_err().contains("not a number"));
        assert!(count_u64("18446744073709551616").is_err(), "past u64");
        assert_eq!(at_least(2u16)("7"), Ok(7));
        assert!(at_least(2u16)("70000").is_err());
        assert!(above(0.0f32)("0").is_err() && above(0.0f32)("1e-9").is_ok());
        assert_eq!(threads("0"), Ok(0));
        assert!(threads("100000").is_err());
        assert!(fraction("1.01").is_err() && fraction("0").is_ok());
    }

    #[test]
    fn states_name_the_flag_and_the_value() {
        assert_eq!(
            parse_state_for(RobotKind::Dubins, "--start", "1, 2 0.5 0"),
            Ok(vec![1.0, 2.0, 0.5, 0.0])
        );
        let e = parse_state_for(RobotKind::Dubins, "--start", "1 NaN 0 0").unwrap_err();
        assert!(
            e.starts_with("--start: value 2 (y)") && e.contains("finite"),
            "{e}"
        );
        let e = parse_state_for(RobotKind::Dubins, "--goal", "1 2 3").unwrap_err();
        assert!(e.contains("--goal") && e.contains("needs 4 values"), "{e}");
        let e = parse_state_for(RobotKind::Dubins, "--goal", "1 2 3 4 5").unwrap_err();
        assert!(e.contains("got 5"), "{e}");
        let e = parse_state_for(RobotKind::Trailer, "--start", "1 2 3 4 1e39").unwrap_err();
        assert!(e.contains("value 5"), "{e}");
    }

    /// The parsers plug into clap's derive as they are.
    #[test]
    fn clap_names_the_option() {
        use clap::Parser;
        #[derive(Parser, Debug)]
        struct A {
            #[arg(long, value_parser = positive_secs)]
            time: f64,
            #[arg(long, value_parser = in_range(0.0f32, 1.0), default_value_t = 0.05)]
            goal_bias: f32,
        }
        let ok = A::try_parse_from(["a", "--time", "3"]).unwrap();
        assert_eq!((ok.time, ok.goal_bias), (3.0, 0.05));
        let e = A::try_parse_from(["a", "--time", "1e20"])
            .unwrap_err()
            .to_string();
        assert!(e.contains("--time") && e.contains("1e20"), "{e}");
        let e = A::try_parse_from(["a", "--time", "1", "--goal-bias", "NaN"])
            .unwrap_err()
            .to_string();
        assert!(e.contains("--goal-bias"), "{e}");
    }
}
