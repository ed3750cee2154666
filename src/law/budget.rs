//! What a dense (lifted) computation will cost, known before it allocates:
//! the `(pN) x (mN)` Toeplitz `H` of eq. (2), the `(mN) x (mN)` normal
//! matrix `X` and its Cholesky factor, all in `f64`; the factorisation
//! takes `(mN)^3 / 3` multiply-adds. A 400 000-sample trial would ask for
//! 15 TB: refuse with the estimate and the O(N) route instead of aborting
//! in the allocator.

use crate::error::{Error, Result};

/// Multiply-adds per second assumed for the time estimate (nalgebra's
/// dense Cholesky and products on one core of a small machine).
pub const FLOPS_PER_S: f64 = 1.0e9;
/// Share of the machine's available memory a dense computation may take.
pub const MEMORY_SHARE: f64 = 0.5;
/// Memory assumed when `/proc/meminfo` cannot be read, bytes.
pub const FALLBACK_MEMORY: f64 = 8.0 * (1u64 << 30) as f64;

/// The estimate of a dense computation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DenseCost {
    /// Peak memory, bytes.
    pub bytes: f64,
    /// Time, s (at [`FLOPS_PER_S`]).
    pub seconds: f64,
}

/// The lifted solver's cost for `m` inputs, `p` outputs, `n` samples.
pub fn lifted_cost(m: usize, p: usize, n: usize) -> DenseCost {
    let (m, p, n) = (m as f64, p as f64, n as f64);
    let mn = m * n;
    DenseCost {
        bytes: 8.0 * (p * n * mn + 2.0 * mn * mn),
        seconds: (mn.powi(3) / 3.0 + p * n * mn * mn) / FLOPS_PER_S,
    }
}

/// Memory this process may still take, bytes: the least of the machine's
/// `MemAvailable`, what its address-space limit (`ulimit -v`,
/// `RLIMIT_AS`, from `/proc/self/limits`) leaves above its current size,
/// and what its cgroup's `memory.max` leaves above `memory.current` (a
/// container, a systemd slice). The machine alone once let a dense learn
/// abort (134) or be OOM-killed (137) under a 2 GB limit (issue 23).
pub fn available_memory() -> f64 {
    let machine = std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|t| field_kib(&t, "MemAvailable:"))
        .map_or(FALLBACK_MEMORY, |kb| kb * 1024.0);
    [machine, rlimit_room(), cgroup_room()]
        .into_iter()
        .fold(f64::INFINITY, f64::min)
}

/// `NAME:   123 kB` in a /proc file, in KiB.
fn field_kib(text: &str, name: &str) -> Option<f64> {
    text.lines()
        .find(|l| l.starts_with(name))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|kb| kb.parse::<f64>().ok())
}

/// `RLIMIT_AS` (soft) minus this process's virtual size; infinite when unlimited.
fn rlimit_room() -> f64 {
    let limit = std::fs::read_to_string("/proc/self/limits")
        .ok()
        .and_then(|t| {
            let l = t.lines().find(|l| l.starts_with("Max address space"))?;
            l["Max address space".len()..]
                .split_whitespace()
                .next()?
                .parse::<f64>()
                .ok()
        });
    let Some(limit) = limit else {
        return f64::INFINITY;
    };
    let used = std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|t| field_kib(&t, "VmSize:"))
        .map_or(0.0, |kb| kb * 1024.0);
    (limit - used).max(0.0)
}

/// The cgroup (v2, else v1) memory limit minus its usage; infinite when none.
fn cgroup_room() -> f64 {
    let read = |p: &str| -> Option<f64> { std::fs::read_to_string(p).ok()?.trim().parse().ok() };
    let own = std::fs::read_to_string("/proc/self/cgroup")
        .ok()
        .and_then(|t| {
            t.lines()
                .find_map(|l| l.strip_prefix("0::"))
                .map(|p| p.trim().to_string())
        });
    let mut candidates = vec![];
    if let Some(p) = own {
        candidates.push(format!("/sys/fs/cgroup{}", p.trim_end_matches('/')));
    }
    candidates.push("/sys/fs/cgroup".into());
    for dir in candidates {
        if let Some(max) = read(&format!("{dir}/memory.max")) {
            let cur = read(&format!("{dir}/memory.current")).unwrap_or(0.0);
            return (max - cur).max(0.0);
        }
    }
    match read("/sys/fs/cgroup/memory/memory.limit_in_bytes") {
        // v1 says "no limit" with a huge number (2^63 rounded to pages).
        Some(max) if max < 1e18 => {
            let cur = read("/sys/fs/cgroup/memory/memory.usage_in_bytes").unwrap_or(0.0);
            (max - cur).max(0.0)
        }
        _ => f64::INFINITY,
    }
}

/// Refuse (exit 2) a lifted computation that would not fit in
/// [`MEMORY_SHARE`] of the available memory, with the estimate and the
/// O(N) alternative.
pub fn check_lifted(
    m: usize,
    p: usize,
    n: usize,
    what: &str,
    alternative: &str,
) -> Result<DenseCost> {
    let c = lifted_cost(m, p, n);
    let avail = available_memory();
    if !(c.bytes <= MEMORY_SHARE * avail) {
        let gib = |b: f64| b / (1u64 << 30) as f64;
        return Err(Error::Usage(format!(
            "{what} for N = {n} samples would need about {:.1} GiB of memory (dense {}x{} matrices, O(N^2)) \
             and about {} of computing (O(N^3)); this process has {:.1} GiB available (the machine's free memory, its ulimit -v and cgroup limit). {alternative}",
            gib(c.bytes),
            p as u128 * n as u128,
            m as u128 * n as u128,
            human_seconds(c.seconds),
            gib(avail)
        )));
    }
    Ok(c)
}

/// A duration for a message.
pub fn human_seconds(s: f64) -> String {
    if s < 120.0 {
        format!("{s:.0} s")
    } else if s < 7200.0 {
        format!("{:.0} min", s / 60.0)
    } else if s < 2.0 * 86400.0 {
        format!("{:.1} h", s / 3600.0)
    } else {
        format!("{:.0} days", s / 86400.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The issue's 400k-sample MILC trial: 5.12e12 bytes for H alone.
    #[test]
    fn cost_of_the_issue_case() {
        let c = lifted_cost(2, 2, 400_000);
        assert!((8.0f64 * 2.0 * 400_000.0 * 800_000.0 - 5.12e12).abs() < 1e6);
        assert!(c.bytes > 5.12e12);
        assert!(check_lifted(2, 2, 400_000, "x", "y").is_err());
        assert!(check_lifted(2, 2, 400, "x", "y").is_ok());
    }
}
