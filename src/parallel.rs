//! Two independent computations side by side ([`both`]): the machine this
//! runs on (and CI's) has two cores, and `learn`'s wall time is what a user
//! waits for (issue 21). Each computation is the same call on the same
//! inputs on either path, so the results are the same bits.

/// From this many samples the two run on two threads when a core is free
/// ([`second_core_free`]): below it a thread's start is not won back. At
/// N = 2000 the smaller halves split this way (the guard's periodograms,
/// the inverse `P_z^{-1} r_d`, the pass-band filtering) take a few hundred
/// microseconds each; the second thread's own cost at N = 4000 is 0.84 ms
/// of CPU over the four splits (`perf stat -r 30`: 12.57 against 11.73 ms
/// task-clock, 722 against 549 page faults, most of them its fresh malloc
/// arena). The crossover on an idle core is not measured (the shared
/// machine of issue 21 had none); on a busy one there is none up to 1e6.
pub const FROM_SAMPLES: usize = 2000;

/// `MILC_THREADS=1` in the environment: everything on one thread (a
/// one-core machine, or to measure what the second thread gains; the
/// results are the same). `MILC_THREADS=2`: two threads from
/// [`FROM_SAMPLES`] even when no core is free (tests, measurements).
/// Unset (or anything else): two threads when a core is free. Read once.
pub const THREADS_VAR: &str = "MILC_THREADS";

/// How this process splits [`both`]'s work; decided once, at the first
/// call that could use two threads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Threads {
    One,
    Two,
}

fn threads() -> Threads {
    static THREADS: std::sync::OnceLock<Threads> = std::sync::OnceLock::new();
    *THREADS.get_or_init(
        || match std::env::var(THREADS_VAR).as_deref().map(str::trim) {
            Ok("1") => Threads::One,
            Ok("2") => Threads::Two,
            _ if second_core_free() => Threads::Two,
            _ => Threads::One,
        },
    )
}

/// Whether a core is idle now, so that a second thread runs at once: fewer
/// tasks runnable this instant (the fourth field of `/proc/loadavg`,
/// `running/total`, this process's reading thread included) than cores
/// this process may use. On a busy machine the second thread waits for a
/// core and costs more than it saves: measured on the shared 2-core machine
/// with every core busy (load average 5-6), in process, fastest of 7 runs
/// interleaved, `iterate` on two threads took 1.16x its one-thread time at
/// N = 2000, 1.13x at 4000, 1.0-1.4x at 1e4, 1.09x at 1e5, 1.13x at 4e5
/// and 1.13x at 1e6 (`MILC_THREADS=2` against `=1`, issue 21). Without
/// `/proc` (not Linux) a core is taken to be free.
fn second_core_free() -> bool {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    if cores < 2 {
        return false;
    }
    let running = std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| runnable(&s));
    running.is_none_or(|r| r < cores)
}

/// The tasks runnable now, from `/proc/loadavg`'s text
/// (`"0.52 0.58 0.59 3/467 12345"`: the fourth field's numerator).
fn runnable(loadavg: &str) -> Option<usize> {
    loadavg
        .split_whitespace()
        .nth(3)?
        .split_once('/')?
        .0
        .parse()
        .ok()
}

/// `(a(), b())`: `a` on a second thread while `b` runs on this one (which
/// keeps this thread's caches, e.g. its FFT plans) for work on `samples`
/// samples from [`FROM_SAMPLES`] (see [`THREADS_VAR`]); one after the
/// other, `a` first, below it, with `MILC_THREADS=1` or when no core is
/// free. A panic in `a` is carried on as it was.
pub fn both<A: Send, B>(
    samples: usize,
    a: impl FnOnce() -> A + Send,
    b: impl FnOnce() -> B,
) -> (A, B) {
    if !two_threads(samples) {
        let ra = a();
        return (ra, b());
    }
    std::thread::scope(|sc| {
        let h = sc.spawn(a);
        let rb = b();
        let ra = h
            .join()
            .unwrap_or_else(|panic| std::panic::resume_unwind(panic));
        (ra, rb)
    })
}

/// Whether work on `samples` samples splits over two threads (see
/// [`both`]): from [`FROM_SAMPLES`], with a core free or `MILC_THREADS=2`.
/// For a split [`both`] does not fit (the Riccati gain pass waits for its
/// probe step by step).
pub fn two_threads(samples: usize) -> bool {
    samples >= FROM_SAMPLES && threads() == Threads::Two
}

/// [`both`] for work on fewer than `up_to` samples, one after the other
/// from there: for two computations whose buffers together would raise the
/// peak memory past what one of them needs by more than it is worth.
pub fn both_below<A: Send, B>(
    samples: usize,
    up_to: usize,
    a: impl FnOnce() -> A + Send,
    b: impl FnOnce() -> B,
) -> (A, B) {
    both(if samples < up_to { samples } else { 0 }, a, b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_paths_give_each_result_in_its_place() {
        for n in [0, FROM_SAMPLES - 1, FROM_SAMPLES, 10 * FROM_SAMPLES] {
            let x: Vec<f64> = (0..n).map(|k| (k as f64).sin()).collect();
            let (a, b) = both(
                n,
                || x.iter().sum::<f64>(),
                || x.iter().map(|v| v * v).sum::<f64>(),
            );
            assert_eq!(a.to_bits(), x.iter().sum::<f64>().to_bits());
            assert_eq!(b.to_bits(), x.iter().map(|v| v * v).sum::<f64>().to_bits());
        }
    }

    #[test]
    fn runnable_tasks_are_read_from_loadavg() {
        assert_eq!(runnable("0.52 0.58 0.59 3/467 12345\n"), Some(3));
        assert_eq!(runnable("5.91 5.63 5.11 12/154 31847"), Some(12));
        assert_eq!(runnable("0.52 0.58 0.59"), None);
        assert_eq!(runnable("0.52 0.58 0.59 x/467 1"), None);
        if let Ok(s) = std::fs::read_to_string("/proc/loadavg") {
            // This test's own thread is running while it reads.
            assert!(runnable(&s).is_some_and(|r| r >= 1), "{s}");
        }
    }

    #[test]
    fn a_panic_on_the_second_thread_is_carried_on() {
        let r =
            std::panic::catch_unwind(|| both(FROM_SAMPLES, || -> u8 { panic!("in a") }, || 1u8));
        let msg = r.expect_err("the panic reaches the caller");
        assert_eq!(msg.downcast_ref::<&str>(), Some(&"in a"));
    }
}
