//! Jerk-limited S-curve references: a sequence of point-to-point steps
//! forward, then the same steps backward, with dwells between them (the
//! paper's Figure 8, Section 5.2: "a sequence of smoothed step references,
//! every step designed using an S-curve velocity profile").
//!
//! Each step is the time-optimal rest-to-rest motion under `|v| <= v_max`,
//! `|a| <= a_max`, `|j| <= jerk`: piecewise-constant jerk in up to seven
//! phases (+j, 0, -j, cruise, -j, 0, +j). When the step is too short to reach
//! `v_max` (or `a_max`), the peak velocity is lowered (bisection) until the
//! acceleration and deceleration exactly fill it. Positions are evaluated
//! in closed form at `t = k Ts` (cubic per phase), so sampling adds no
//! integration error; and since a finite difference of a sampled
//! piecewise polynomial is a positive-weighted average of the derivative it
//! approximates, the sampled reference never exceeds the limits either.
//!
//! The defaults give a paper-like trajectory of about 1.5 s (three 10 mm
//! steps out and back) whose 10 ms jerk phases put energy near the shipped
//! axis's antiresonance (~60 Hz) and resonance (~95 Hz).

use crate::error::{Error, Result};

/// The longest reference `trajectory` writes, samples (3.5 hours at 4 kHz;
/// a 50-million-row CSV is about 2 GB).
pub const MAX_SAMPLES: usize = 50_000_000;

/// The largest position a reference may reach: what milc's CSV readers
/// accept ([`crate::io::table::MAX_ABS_VALUE`]).
pub const MAX_POSITION_MM: f64 = crate::io::table::MAX_ABS_VALUE;

/// The trajectory's options (all in mm and s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SCurveOptions {
    /// Length of one step, mm.
    pub step_mm: f64,
    /// Number of steps forward (the same number follows backward).
    pub steps: usize,
    /// Velocity limit, mm/s.
    pub v_max: f64,
    /// Acceleration limit, mm/s^2.
    pub a_max: f64,
    /// Jerk limit, mm/s^3.
    pub jerk: f64,
    /// Rest between two steps, s.
    pub dwell_s: f64,
    /// Rest before the first step, s.
    pub lead_in_s: f64,
    /// Rest after the last step (lets the axis settle within the trial), s.
    pub tail_s: f64,
}

impl Default for SCurveOptions {
    fn default() -> Self {
        SCurveOptions {
            step_mm: 10.0,
            steps: 3,
            v_max: 100.0,
            a_max: 5000.0,
            jerk: 5.0e5,
            dwell_s: 0.1,
            lead_in_s: 0.05,
            tail_s: 0.15,
        }
    }
}

/// A phase of constant jerk.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Phase {
    dur: f64,
    jerk: f64,
    /// A rest phase (lead-in, dwell, tail): the position the axis holds,
    /// exactly. The walk in [`SCurveOptions::sample`] restarts from it, so the
    /// rounding of a move's integrated state (its velocity left at
    /// `|v| eps` instead of 0, times a dwell of many samples) cannot carry
    /// into the positions after it: with `--v-max 4e100 --a-max 2e269
    /// --jerk 1e300` that residue put the dwell far beyond the step.
    rest_at: Option<f64>,
}

/// Acceleration time (both jerk phases included) and distance to reach `v` from rest.
fn accel_to(v: f64, a_max: f64, jerk: f64) -> (f64, f64, f64) {
    // Returns (tj, ta, distance): tj one jerk phase, ta the whole acceleration.
    if v * jerk >= a_max * a_max {
        let tj = a_max / jerk;
        let ta = v / a_max + tj;
        (tj, ta, v * ta / 2.0)
    } else {
        let tj = (v / jerk).sqrt();
        (tj, 2.0 * tj, v * tj)
    }
}

/// The phases of one rest-to-rest step of length `d > 0` in direction `sign`.
fn step_phases(d: f64, o: &SCurveOptions, sign: f64) -> Vec<Phase> {
    let (mut v, a_max, j) = (o.v_max, o.a_max, o.jerk);
    let (_, _, dist) = accel_to(v, a_max, j);
    if 2.0 * dist > d {
        // Lower the peak velocity until acceleration + deceleration = d,
        // bisecting from `sqrt(a_max d)`, the peak of the acceleration-only
        // triangle, which bounds the jerk-limited one (its distance is at
        // least `v^2 / a_max`): a `--v-max` far above what the step reaches
        // (1e300) left the bisection at 0 and the trajectory infinite.
        // Until the bracket is one ulp wide: from `hi` down to the answer
        // may take up to ~2100 halvings (f64's exponent range) when the
        // limits are absurd (v = a = j = 1e300 stopped 200 halvings short,
        // at lo = 0: an "inf s" trajectory); a sane one takes ~60.
        let (mut lo, mut hi) = (0.0, v.min((a_max * d).sqrt()));
        for _ in 0..2200 {
            if hi - lo <= f64::EPSILON * hi {
                break;
            }
            let mid = 0.5 * (lo + hi);
            if 2.0 * accel_to(mid, a_max, j).2 > d {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        v = lo;
    }
    let (tj, ta, dist) = accel_to(v, a_max, j);
    let tc = ((d - 2.0 * dist) / v).max(0.0);
    let flat = (ta - 2.0 * tj).max(0.0);
    let j = j * sign;
    let moving = |dur, jerk| Phase {
        dur,
        jerk,
        rest_at: None,
    };
    vec![
        moving(tj, j),
        moving(flat, 0.0),
        moving(tj, -j),
        moving(tc, 0.0),
        moving(tj, -j),
        moving(flat, 0.0),
        moving(tj, j),
    ]
}

/// The shortest step `trajectory` writes, mm: a nanometre, below the
/// resolution of any feed drive's encoder.
pub const MIN_STEP_MM: f64 = 1e-6;

impl SCurveOptions {
    /// Check the options (a usage error names the bad one).
    pub fn check(&self) -> Result<()> {
        for (name, v) in [
            ("--step-mm", self.step_mm.abs()),
            ("--v-max", self.v_max),
            ("--a-max", self.a_max),
            ("--jerk", self.jerk),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::Usage(format!(
                    "{name} must be a positive finite number, found {v}"
                )));
            }
        }
        for (name, v) in [
            ("--dwell", self.dwell_s),
            ("--lead-in", self.lead_in_s),
            ("--tail", self.tail_s),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::Usage(format!(
                    "{name} must be a finite number >= 0, found {v}"
                )));
            }
        }
        if self.steps == 0 {
            return Err(Error::Usage("--steps must be at least 1".into()));
        }
        // A step no encoder resolves is no motion to learn (and a step of
        // 1e-300 mm is a unit slip, not a move).
        if self.step_mm.abs() < MIN_STEP_MM {
            return Err(Error::Usage(format!(
                "--step-mm {:e}: below {MIN_STEP_MM:e} mm (a nanometre), finer than any encoder resolves: give the step's length in mm",
                self.step_mm
            )));
        }
        Ok(())
    }

    /// All phases of the trajectory: lead-in, steps forward, steps back, tail.
    fn phases(&self) -> Vec<Phase> {
        let rest = |dur: f64, at: f64| Phase {
            dur,
            jerk: 0.0,
            rest_at: Some(at),
        };
        let d = self.step_mm.abs();
        let s = self.step_mm.signum();
        // Where the axis rests after move `i`: steps out, then back to 0.
        let after = |i: usize| {
            let held = if i < self.steps {
                i + 1
            } else {
                2 * self.steps - i - 1
            };
            held as f64 * self.step_mm
        };
        let mut p = vec![rest(self.lead_in_s, 0.0)];
        for i in 0..2 * self.steps {
            if i > 0 {
                p.push(rest(self.dwell_s, after(i - 1)));
            }
            let sign = if i < self.steps { s } else { -s };
            p.extend(step_phases(d, self, sign));
        }
        p.push(rest(self.tail_s, 0.0));
        p
    }

    /// Duration of the whole trajectory, s.
    pub fn duration_s(&self) -> f64 {
        self.phases().iter().map(|p| p.dur).sum()
    }

    /// The sampled reference `r_d[k] = r_d(k Ts)`, from `t = 0` to the end
    /// (inclusive, rounded up to a whole sample).
    pub fn sample(&self, ts: f64) -> Result<Vec<f64>> {
        self.check()?;
        if !(ts.is_finite() && ts > 0.0) {
            return Err(Error::Usage(format!(
                "sample period must be > 0, found {ts}"
            )));
        }
        // Bound the length *before* anything is built or cast: one step's
        // phases give the whole duration (`--tail 1e300` or `--v-max 1e-300`
        // otherwise wrapped the sample count to 0, issue 15), and `steps`
        // phases are only allocated once it is known to be sane.
        let step_s: f64 = step_phases(self.step_mm.abs(), self, 1.0)
            .iter()
            .map(|p| p.dur)
            .sum();
        let moves = 2.0 * self.steps as f64;
        let total = self.lead_in_s + self.tail_s + moves * step_s + (moves - 1.0) * self.dwell_s;
        let samples = total / ts;
        if !(samples.is_finite() && samples < MAX_SAMPLES as f64) {
            return Err(Error::Usage(format!(
                "the options give a trajectory of {total:e} s, {samples:e} samples at {ts} s per sample; at most {MAX_SAMPLES} samples: shorten --tail/--dwell/--lead-in/--steps or raise --v-max/--a-max/--jerk/--step-mm"
            )));
        }
        let reach = self.steps as f64 * self.step_mm.abs();
        if reach > MAX_POSITION_MM {
            return Err(Error::Usage(format!(
                "--steps {} x --step-mm {} reach {reach:e} mm, beyond the {MAX_POSITION_MM:e} mm that milc's readers accept in a file",
                self.steps, self.step_mm
            )));
        }
        let phases = self.phases();
        let n = samples.ceil() as usize + 1;
        let mut out = Vec::with_capacity(n);
        // Walk the phases with the exact state (p, v, a) at each phase start.
        let (mut t0, mut p0, mut v0, mut a0) = (0.0, 0.0, 0.0, 0.0);
        let mut i = 0;
        for k in 0..n {
            let t = k as f64 * ts;
            while i < phases.len() && t > t0 + phases[i].dur {
                let (d, j) = (phases[i].dur, phases[i].jerk);
                p0 += v0 * d + a0 * d * d / 2.0 + j * d * d * d / 6.0;
                v0 += a0 * d + j * d * d / 2.0;
                a0 += j * d;
                t0 += d;
                i += 1;
                if let Some(at) = phases.get(i).and_then(|p| p.rest_at) {
                    (p0, v0, a0) = (at, 0.0, 0.0);
                }
            }
            let j = phases.get(i).map_or(0.0, |p| p.jerk);
            let dt = t - t0;
            out.push(p0 + v0 * dt + a0 * dt * dt / 2.0 + j * dt * dt * dt / 6.0);
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn returns_to_zero_and_reaches_the_steps() {
        let o = SCurveOptions::default();
        let r = o.sample(2.5e-4).unwrap();
        let peak = r.iter().fold(f64::MIN, |m, &v| m.max(v));
        assert!((peak - 30.0).abs() < 1e-9, "peak {peak}");
        assert!(r.last().unwrap().abs() < 1e-9);
        assert!(r[0] == 0.0);
        let dur = o.duration_s();
        assert!((1.0..=2.0).contains(&dur), "duration {dur}");
    }
}
