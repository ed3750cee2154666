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

/// The cgroup (v2, else v1) memory limit minus its usage; infinite when
/// none. A v2 limit may sit on any ancestor of the process's cgroup (a
/// systemd slice around a service): the least room on the way up counts.
fn cgroup_room() -> f64 {
    let read = |p: &str| std::fs::read_to_string(p).ok();
    let own = read("/proc/self/cgroup").and_then(|t| {
        t.lines()
            .find_map(|l| l.strip_prefix("0::"))
            .map(|p| p.trim().to_string())
    });
    let mut v2 = None;
    if let Some(p) = own {
        let mut dir =
            std::path::PathBuf::from(format!("/sys/fs/cgroup{}", p.trim_end_matches('/')));
        loop {
            let d = dir.display().to_string();
            if let Some(r) = read(&format!("{d}/memory.max"))
                .and_then(|max| limit_room(&max, read(&format!("{d}/memory.current")).as_deref()))
            {
                v2 = Some(v2.map_or(r, |v: f64| v.min(r)));
            }
            if d == "/sys/fs/cgroup" || !dir.pop() {
                break;
            }
        }
    }
    // v1: the memory controller's own group (`N:memory:/path`), else its root.
    let v1_own = read("/proc/self/cgroup").and_then(|t| {
        t.lines()
            .find_map(|l| l.split_once(":memory:").map(|(_, p)| p.trim().to_string()))
    });
    v2.or_else(|| {
        let mut dirs = vec![];
        if let Some(p) = v1_own {
            dirs.push(format!("/sys/fs/cgroup/memory{}", p.trim_end_matches('/')));
        }
        dirs.push("/sys/fs/cgroup/memory".into());
        dirs.iter().find_map(|d| {
            let max = read(&format!("{d}/memory.limit_in_bytes"))?;
            limit_room(&max, read(&format!("{d}/memory.usage_in_bytes")).as_deref())
        })
    })
    .unwrap_or(f64::INFINITY)
}

/// The room under one cgroup limit from its files' text: `max` is v2's
/// `memory.max` ("max": none) or v1's `memory.limit_in_bytes` (none is a
/// huge number, 2^63 rounded down to pages), `current` the usage beside it
/// (`memory.current`, `memory.usage_in_bytes`; missing: 0). `None` when
/// `max` is not a limit milc can read.
fn limit_room(max: &str, current: Option<&str>) -> Option<f64> {
    let max = max.trim();
    if max == "max" {
        return Some(f64::INFINITY);
    }
    let max: f64 = max.parse().ok().filter(|v: &f64| *v >= 0.0)?;
    if max >= 1e18 {
        return Some(f64::INFINITY);
    }
    let cur = current
        .and_then(|c| c.trim().parse::<f64>().ok())
        .unwrap_or(0.0);
    Some((max - cur).max(0.0))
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

    /// The cgroup files as the kernel writes them (issue 23 item 12): a
    /// v2 `memory.max` of 2 GiB with 0.5 GiB in use leaves 1.5 GiB; "max"
    /// and v1's "no limit" (2^63 rounded down to 4 KiB pages) leave all;
    /// a limit below its usage leaves nothing; garbage is no limit read.
    #[test]
    fn cgroup_limits_are_read_from_their_text() {
        let gib = (1u64 << 30) as f64;
        assert_eq!(
            limit_room("2147483648\n", Some("536870912\n")),
            Some(1.5 * gib)
        );
        assert_eq!(
            limit_room("max\n", Some("536870912\n")),
            Some(f64::INFINITY)
        );
        assert_eq!(
            limit_room("9223372036854771712\n", Some("4096\n")),
            Some(f64::INFINITY)
        );
        assert_eq!(limit_room("2147483648", None), Some(2.0 * gib));
        assert_eq!(limit_room("1073741824", Some("2147483648")), Some(0.0));
        assert_eq!(limit_room("", Some("1")), None);
        assert_eq!(limit_room("-1", None), None);
        // Whatever this machine's cgroup says, the room is a number >= 0.
        let r = cgroup_room();
        assert!(r >= 0.0, "{r}");
    }
}
