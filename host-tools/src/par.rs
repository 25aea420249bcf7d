//! Many independent solves on a worker pool behind a progress bar: the
//! pattern of `s3f nlp`, dataset generation and the NLP reference cache,
//! written once.

use anyhow::Result;
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// A progress bar of `n` steps labelled `what`, in the CLI's style.
pub fn progress(n: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(n);
    pb.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} {per_sec} eta {eta} {msg}")
            .expect("static template")
            .progress_chars("=> "),
    );
    pb.set_prefix(what.to_string());
    pb
}

/// How a [`solve_all`] went.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tally {
    /// Results handed to the sink.
    pub done: usize,
    /// Of those, the ones the sink counted as converged.
    pub converged: usize,
    /// Wall time from the first solve to the last result.
    pub elapsed: Duration,
}

/// Solve every item with `solve` on `threads` workers (`None`: all cores)
/// while a progress bar labelled `what` counts them and shows the share
/// that converged.
///
/// `sink` receives each result on the calling thread as soon as it is
/// ready (completion order, so a caller can append it to a file and a
/// killed run keeps its work), with the item's position in `items`; it
/// returns whether the result counts as converged. An error from `sink`
/// ends the run: items not yet started are skipped and the error returned.
pub fn solve_all<T: Sync, R: Send>(
    items: &[T],
    threads: Option<usize>,
    what: &str,
    solve: impl Fn(&T) -> R + Sync,
    mut sink: impl FnMut(usize, &T, R) -> Result<bool>,
) -> Result<Tally> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads.unwrap_or(0))
        .build()?;
    let pb = progress(items.len() as u64, what);
    let stop = AtomicBool::new(false);
    let (tx, rx) = std::sync::mpsc::channel();
    let (mut done, mut converged) = (0usize, 0usize);
    let run = std::thread::scope(|sc| -> Result<()> {
        let (pool, stop, solve) = (&pool, &stop, &solve);
        sc.spawn(move || {
            pool.install(|| {
                items
                    .par_iter()
                    .enumerate()
                    .for_each_with(tx, |tx, (i, item)| {
                        if !stop.load(Ordering::Relaxed) {
                            // The receiver only goes away after an error,
                            // when the remaining results are moot.
                            let _ = tx.send((i, solve(item)));
                        }
                    })
            })
        });
        for (i, r) in rx {
            match sink(i, &items[i], r) {
                Ok(ok) => converged += ok as usize,
                Err(e) => {
                    stop.store(true, Ordering::Relaxed);
                    return Err(e);
                }
            }
            done += 1;
            pb.inc(1);
            pb.set_message(format!(
                "{:.0}% converged",
                100.0 * converged as f64 / done as f64
            ));
        }
        Ok(())
    });
    pb.finish_and_clear();
    run?;
    Ok(Tally {
        done,
        converged,
        elapsed: pb.elapsed(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_item_reaches_the_sink_once() {
        let items: Vec<u64> = (0..50).collect();
        let mut seen = vec![None; items.len()];
        let t = solve_all(
            &items,
            Some(2),
            "test",
            |&x| x * x,
            |i, &x, r| {
                assert_eq!(r, x * x);
                assert!(seen[i].replace(r).is_none());
                Ok(x % 2 == 0)
            },
        )
        .unwrap();
        assert_eq!((t.done, t.converged), (50, 25));
        assert!(seen.iter().all(Option::is_some));
    }

    #[test]
    fn a_sink_error_ends_the_run() {
        let items: Vec<u32> = (0..1000).collect();
        let mut calls = 0;
        let e = solve_all(
            &items,
            Some(1),
            "test",
            |&x| x,
            |_, _, _| {
                calls += 1;
                anyhow::bail!("disk full")
            },
        )
        .unwrap_err();
        assert_eq!(e.to_string(), "disk full");
        assert_eq!(calls, 1);
    }
}
