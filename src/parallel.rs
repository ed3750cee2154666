//! Two independent computations side by side ([`both`]): the machine this
//! runs on (and CI's) has two cores, and `learn`'s wall time is what a user
//! waits for (issue 21). Each computation is the same call on the same
//! inputs on either path, so the results are the same bits.

/// From this many samples the two run on two threads: below it a thread's
/// start (tens of microseconds) is not won back. At N = 2000 the smaller
/// halves split this way (the guard's periodograms, the inverse `P_z^{-1}
/// r_d`, the pass-band filtering) take a few hundred microseconds each.
pub const FROM_SAMPLES: usize = 2000;

/// With `MILC_THREADS=1` in the environment everything runs on one thread
/// (a one-core machine, or to measure what the second thread gains; the
/// results are the same). Read once.
pub const THREADS_VAR: &str = "MILC_THREADS";

fn one_thread() -> bool {
    static ONE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *ONE.get_or_init(|| std::env::var(THREADS_VAR).is_ok_and(|v| v.trim() == "1"))
}

/// `(a(), b())`: `a` on a second thread while `b` runs on this one (which
/// keeps this thread's caches, e.g. its FFT plans) for work on `samples`
/// samples from [`FROM_SAMPLES`]; one after the other, `a` first, below it
/// or with [`THREADS_VAR`]` = 1`. A panic in `a` is carried on as it was.
pub fn both<A: Send, B>(
    samples: usize,
    a: impl FnOnce() -> A + Send,
    b: impl FnOnce() -> B,
) -> (A, B) {
    if samples < FROM_SAMPLES || one_thread() {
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
    fn a_panic_on_the_second_thread_is_carried_on() {
        let r =
            std::panic::catch_unwind(|| both(FROM_SAMPLES, || -> u8 { panic!("in a") }, || 1u8));
        let msg = r.expect_err("the panic reaches the caller");
        assert_eq!(msg.downcast_ref::<&str>(), Some(&"in a"));
    }
}
