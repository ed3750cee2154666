//! The guard's checks: the levels, each comparison, the trend over the
//! recent trials and where a growth lies ([`evaluate`]).

use super::*;

/// How many of the last trials' residual levels the guard takes the median
/// of ([`LevelSource::RecentTrials`]): robust to one trial whose residual
/// held a model error (the first learned trial's large step, friction).
pub const LEVEL_TRIALS: usize = 5;

/// A sign flip is said when the error grew by this factor range over the
/// previous trial with its shape kept (correlation at least
/// [`SIGN_CORRELATION`]): a feedforward played negated makes the error
/// `e_{j-1} + H Delta` instead of `e_{j-1} - H Delta`, which for an update
/// that would have cancelled the error (`H Delta ~ e_{j-1}`) is `2 e_{j-1}`.
pub const SIGN_RATIO: [f64; 2] = [1.6, 2.5];

/// See [`SIGN_RATIO`].
pub const SIGN_CORRELATION: f64 = 0.9;

/// Which part of the spectrum a check or level is of.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Band {
    /// The whole band (no Q filter).
    Full,
    /// Q's pass band: the errors low-passed by [`GuardInput::band`].
    Pass,
    /// Above it: the errors less their low-passed part.
    Above,
}

impl Band {
    fn name(self) -> &'static str {
        match self {
            Band::Full => "full",
            Band::Pass => "pass",
            Band::Above => "above",
        }
    }

    fn take(self, x: &[f64], f: Option<&crate::lti::filter::ZeroPhaseLowPass>) -> Vec<f64> {
        match (self, f) {
            (Band::Pass, Some(f)) => f.apply(x),
            (Band::Above, Some(f)) => x.iter().zip(f.apply(x)).map(|(a, b)| a - b).collect(),
            _ => x.to_vec(),
        }
    }

    /// The share of white noise's variance the band passes: `(2/fs) int
    /// |g(f)|^2 df` over `[0, fs/2]` with `g` the filter's closed-form
    /// response (or `1 - g` above), by the midpoint rule on 4000 points.
    fn white_share(self, f: Option<&crate::lti::filter::ZeroPhaseLowPass>) -> f64 {
        let Some(f) = f else { return 1.0 };
        let m = 4000;
        let nyquist = 0.5 / f.ts();
        (0..m)
            .map(|i| {
                let g = f.gain((i as f64 + 0.5) / m as f64 * nyquist);
                match self {
                    Band::Above => (1.0 - g).powi(2),
                    _ => g * g,
                }
            })
            .sum::<f64>()
            / m as f64
    }
}

/// A signal and, with a Q filter, its pass-band part: every band's view of
/// it from one filtering and one buffer, not one per band (issue 21). The
/// same values as [`Band::take`].
pub(super) struct Split<'a> {
    x: &'a [f64],
    pass: Option<Vec<f64>>,
    /// `pass` now holds the band above (`x - pass`).
    above: bool,
}

impl<'a> Split<'a> {
    pub(super) fn new(x: &'a [f64], f: Option<&crate::lti::filter::ZeroPhaseLowPass>) -> Self {
        Split {
            x,
            pass: f.map(|f| f.apply(x)),
            above: false,
        }
    }

    /// The signal in `band`, the bands asked in the guard's order (the
    /// pass band before the band above, whose view is then made in place).
    pub(super) fn view(&mut self, band: Band) -> &[f64] {
        match (band, self.pass.as_mut()) {
            (Band::Pass, Some(p)) => {
                assert!(!self.above, "the pass band is asked before the band above");
                p
            }
            (Band::Above, Some(p)) => {
                if !self.above {
                    p.iter_mut().zip(self.x).for_each(|(p, a)| *p = a - *p);
                    self.above = true;
                }
                p
            }
            _ => self.x,
        }
    }
}

/// What the guard reads of one signal's spectrum, which does not depend
/// on the band: taken once per signal, not once per band (issue 21), from
/// one periodogram of this trial (its floor and its octave bands) and, with
/// a previous trial, one of the difference; only the figures are kept (a
/// periodogram is 4 MB at N = 1e6).
pub(super) struct Floors {
    /// [`nonrepeating::hf_floor_sigma`] of this trial.
    own: Option<f64>,
    /// The same of this trial less the previous one; `None` without a
    /// previous trial of the same length.
    consecutive: Option<Option<f64>>,
    /// [`nonrepeating::band_mean_squares`] of this trial in the octaves.
    octave_ms: Vec<f64>,
}

impl Floors {
    pub(super) fn new(
        now: &[f64],
        previous: Option<&[f64]>,
        ts: f64,
        octaves: &[[f64; 2]],
    ) -> Self {
        let (own, octave_ms) = match nonrepeating::Spectrum::of(now) {
            Some(s) => (s.hf_floor_sigma(), s.band_mean_squares(ts, octaves)),
            None => (None, vec![0.0; octaves.len()]),
        };
        let consecutive = previous.filter(|p| p.len() == now.len()).map(|prev| {
            let d: Vec<f64> = now.iter().zip(prev).map(|(a, b)| a - b).collect();
            nonrepeating::hf_floor_sigma(&d)
        });
        Floors {
            own,
            consecutive,
            octave_ms,
        }
    }
}

/// The non-repeating standard deviation per sample of one trial (mm) of
/// one signal in one band, best estimate first (see
/// [`crate::iteration::nonrepeating`]): the largest of
///
/// - the spread of this iteration's repeated trials in the band;
/// - the median of the last trials' residual levels in the band
///   ([`LEVEL_TRIALS`]; the residual is the difference of consecutive
///   trials less the model's predicted change, so what the update changed
///   is not counted as noise, and a low-frequency disturbance that changes
///   from trial to trial is: the high-frequency floor alone cannot see it);
/// - the white part: the high-frequency floor of the difference of this
///   and the previous trial (`[fs/4, fs/2)`, where the repeating error
///   cancels and the update changes nothing), times the share of white
///   noise the band passes; without a previous trial, this trial's own
///   floor (an upper bound);
///
/// never below `floor` (mm). This trial's own residual is not used for
/// itself: a diverging trial would raise its own allowance.
pub(super) fn level(
    floors: &Floors,
    n_now: usize,
    repeats: &[Vec<f64>],
    n_prev: usize,
    recent: &[f64],
    white_share: f64,
    floor: f64,
) -> (f64, LevelSource) {
    let reps: Vec<&[f64]> = repeats.iter().map(|r| r.as_slice()).collect();
    let mut found: Vec<(Option<f64>, LevelSource)> = vec![(
        nonrepeating::spread_sigma(&reps),
        LevelSource::RepeatedTrials,
    )];
    if !recent.is_empty() {
        let mut r = recent.to_vec();
        r.sort_by(|a, b| a.total_cmp(b));
        let m = r.len() / 2;
        let med = if r.len() % 2 == 1 {
            r[m]
        } else {
            0.5 * (r[m - 1] + r[m])
        };
        found.push((Some(med), LevelSource::RecentTrials));
    }
    if let Some(floor_d) = floors.consecutive {
        // The difference holds sigma^2 (1/n_now + 1/n_prev).
        let scale = (1.0 / n_now as f64 + 1.0 / n_prev as f64).sqrt();
        found.push((
            floor_d.map(|s| s / scale * white_share.sqrt()),
            LevelSource::ConsecutiveTrials,
        ));
    }
    let largest = |f: &[(Option<f64>, LevelSource)]| {
        f.iter()
            .filter_map(|(v, s)| v.filter(|v| v.is_finite()).map(|v| (v, *s)))
            .max_by(|a, b| a.0.total_cmp(&b.0))
    };
    let mut best = largest(&found);
    if best.is_none() {
        best = largest(&[(
            floors.own.map(|s| s * (n_now as f64 * white_share).sqrt()),
            LevelSource::HighFrequencyFloor,
        )]);
    }
    match best {
        Some((v, s)) if v >= floor => (v, s),
        Some(_) => (floor, LevelSource::Configured),
        None if floor > 0.0 => (floor, LevelSource::Configured),
        None => (0.0, LevelSource::None),
    }
}

/// Compare this trial with the previous update's prediction and the
/// previous trial, each with its noise allowance (module doc), band by
/// band; test the last trials for a trend ([`trend`]) and the previous
/// trial's shape for a sign flip.
///
/// - Against the previous trial: growth beyond `factor x (previous +
///   allowance)` trips, unless the previous update predicted it (the
///   measured error within its prediction check's limit).
/// - Against the prediction: missing `factor x (prediction + allowance)`
///   trips only when the error also grew over the previous trial (without
///   a previous trial the prediction alone decides). In the pass band (or
///   the full band) only: the prediction is of that.
/// - With a Q filter the band above it is checked against the previous
///   trial with its own level: the update leaves the feedforward as `f_b`
///   there, so a growth there is the machine's, or a learning that leaks.
///
/// For MILC (`q` has two channels) `e_c` is checked the same way.
pub fn evaluate(cfg: &GuardConfig, input: &GuardInput) -> GuardReport {
    let um = crate::metrics::UM_PER_MM;
    let milc = input.q.len() == 2;
    let n_now = input.repeats.len().max(1);
    // Signals guarded: (name, weight index, accessor).
    type Pick = for<'a, 'b> fn(&'b TrialErrors<'a>) -> &'a [f64];
    let mut signals: Vec<(&str, usize, Pick)> = vec![("e_z", input.q.len() - 1, |t| t.e_z)];
    if milc {
        signals.push(("e_c", 0, |t| t.e_c));
    }
    let bands: &[Band] = if input.band.is_some() {
        &[Band::Pass, Band::Above]
    } else {
        &[Band::Full]
    };
    let f = input.band;
    let n_prev = input.previous.as_ref().map_or(1, |p| p.trials.max(1));
    let scale = (1.0 / n_now as f64 + 1.0 / n_prev as f64).sqrt();
    let mut levels = Vec::new();
    // Per signal, what every band reads of it: the floors, then (for the
    // checks) this trial and the previous one split by the band filter.
    let prev_errors = |pick: Pick| {
        input
            .previous
            .as_ref()
            .and_then(|p| p.errors.as_ref().map(pick))
    };
    // The octave bands of this trial, for the trend test now and later.
    let octaves = nonrepeating::octave_bands(input.ts);
    let floors: Vec<Floors> = signals
        .iter()
        .map(|&(_, _, pick)| {
            Floors::new(pick(&input.current), prev_errors(pick), input.ts, &octaves)
        })
        .collect();
    // sigma (mm) per band, per weight index.
    let mut sigma_mm = vec![vec![0.0; input.q.len()]; bands.len()];
    for (bi, &band) in bands.iter().enumerate() {
        let share = band.white_share(f);
        for (si, &(name, qi, pick)) in signals.iter().enumerate() {
            let repeats: Vec<Vec<f64>> = input
                .repeats
                .iter()
                .map(|r| band.take(pick(r), f))
                .collect();
            let recent: Vec<f64> = input
                .history
                .iter()
                .take(LEVEL_TRIALS)
                .flat_map(|r| &r.nonrepeating)
                .filter(|l| l.signal == name && l.band == band.name())
                .filter_map(|l| l.residual_um.map(|v| v / um))
                .collect();
            let (s, source) = level(
                &floors[si],
                n_now,
                &repeats,
                n_prev,
                &recent,
                share,
                cfg.floor_um / um,
            );
            let residual_um = input
                .residual
                .as_ref()
                .and_then(|r| nonrepeating::robust_sigma(&band.take(pick(r), f), input.ts))
                .map(|v| v / scale * um);
            sigma_mm[bi][qi] = s;
            levels.push(NonRepeating {
                signal: name.to_string(),
                sigma_um: s * um,
                source,
                band: band.name().to_string(),
                residual_um,
            });
        }
    }
    // Signal by signal, after the floors (whose periodograms are then
    // gone), one signal's band views held at a time; the checks are put
    // in the order band by band.
    let mut per: Vec<Vec<Vec<GuardCheck>>> = vec![vec![Vec::new(); signals.len()]; bands.len()];
    for (si, &(name, qi, pick)) in signals.iter().enumerate() {
        let mut now_split = Split::new(pick(&input.current), f);
        let mut prev_split = prev_errors(pick).map(|e| Split::new(e, f));
        for (bi, &band) in bands.iter().enumerate() {
            let checks = &mut per[bi][si];
            let weighted: f64 = input
                .q
                .iter()
                .zip(&sigma_mm[bi])
                .map(|(q, s)| q * s * s)
                .sum();
            let now = now_split.view(band);
            let m = crate::metrics::rms(&now) * um;
            let sigma = sigma_mm[bi][qi] * um;
            let echo = if input.q[qi] > 0.0 {
                (weighted / input.q[qi]).sqrt() * um
            } else {
                0.0
            };
            let prev_band = prev_split.as_mut().map(|p| p.view(band));
            // The reference figure in this band: from the errors when at
            // hand, else the figure given (of the pass band: `band`'s doc).
            let figure = |r: &Reference, errors_band: Option<&[f64]>| -> Option<f64> {
                match (errors_band, band) {
                    (Some(e), _) => Some(crate::metrics::rms(e) * um),
                    (None, Band::Above) => None,
                    (None, _) => Some(if name == "e_z" {
                        r.rms_e_z_um
                    } else {
                        r.rms_e_c_um
                    }),
                }
            };
            let allowance_of = |r: &Reference| {
                let noise2 = sigma * sigma * (1.0 / n_now as f64 + 1.0 / r.trials.max(1) as f64);
                (noise2 + 2.0 * echo * echo).sqrt()
            };
            let prev_fig = input
                .previous
                .as_ref()
                .and_then(|p| figure(p, prev_band).map(|v| (p, v)));
            // Grown over the previous trial by more than noise explains: at
            // convergence the error wanders up and down by that much, and a
            // prediction the machine cannot meet (friction, lead error) must
            // not turn every upward wander into a refusal.
            let grew = prev_fig.is_none_or(|(p, v)| m > v.hypot(allowance_of(p)));
            let pred = input
                .prediction
                .as_ref()
                .filter(|_| band != Band::Above)
                .and_then(|p| figure(p, None).map(|v| (p, v)));
            // Beyond what the update itself predicted (or no prediction): a
            // growth over the previous trial that the model predicted is the
            // law's own trade (e.g. error moved within the trial), not a
            // model that fails; the machine then did what the model said.
            let unpredicted = pred
                .is_none_or(|(p, v)| !v.is_finite() || m > cfg.factor * v.hypot(allowance_of(p)));
            for (against, r) in [("prediction", pred), ("previous_trial", prev_fig)] {
                let Some((r, reference)) = r else { continue };
                if !reference.is_finite() {
                    continue;
                }
                let allowance = allowance_of(r);
                let limit = cfg.factor * reference.hypot(allowance);
                let tripped = m > limit
                    && if against == "previous_trial" {
                        unpredicted
                    } else {
                        grew
                    };
                checks.push(GuardCheck {
                    signal: name.to_string(),
                    against: against.to_string(),
                    band: band.name().to_string(),
                    file: r.file.display().to_string(),
                    reference_rms_um: reference,
                    allowance_um: allowance,
                    limit_um: limit,
                    measured_rms_um: m,
                    ratio: m / reference.max(f64::MIN_POSITIVE),
                    tripped,
                });
            }
            // The shape: doubled and the same (a feedforward played negated).
            if let (Some(pb), Some((r, reference)), Band::Full | Band::Pass) =
                (prev_band.as_ref(), prev_fig, band)
            {
                let c = correlation(&now, pb);
                let ratio = m / reference.max(f64::MIN_POSITIVE);
                let expected_less = pred.is_none_or(|(_, p)| p < 0.8 * reference);
                if c >= SIGN_CORRELATION
                    && (SIGN_RATIO[0]..=SIGN_RATIO[1]).contains(&ratio)
                    && expected_less
                    && m > reference.hypot(allowance_of(r))
                {
                    checks.push(GuardCheck {
                        signal: name.to_string(),
                        against: "sign".to_string(),
                        band: band.name().to_string(),
                        file: r.file.display().to_string(),
                        reference_rms_um: reference,
                        allowance_um: allowance_of(r),
                        limit_um: SIGN_RATIO[0] * reference,
                        measured_rms_um: m,
                        ratio: c,
                        tripped: true,
                    });
                }
            }
        }
    }
    let mut checks: Vec<GuardCheck> = per.into_iter().flatten().flatten().collect();
    let mut figures = Vec::new();
    for (si, &(name, _, _)) in signals.iter().enumerate() {
        let ms = floors[si].octave_ms.clone();
        figures.extend(octaves.iter().zip(ms).map(|(b, v)| BandFigure {
            signal: name.to_string(),
            band_hz: *b,
            ms_um2: v * um * um,
        }));
    }
    let found = trend(cfg, &figures, input.history);
    if let Some(t) = &found {
        checks.push(GuardCheck {
            signal: t.signal.clone(),
            against: "trend".to_string(),
            band: format!("{:.1}-{:.1} Hz", t.band_hz[0], t.band_hz[1]),
            file: format!("the last {} trials", t.trials),
            reference_rms_um: t.from_um,
            allowance_um: 0.0,
            limit_um: t.from_um,
            measured_rms_um: t.to_um,
            ratio: t.to_um / t.from_um.max(f64::MIN_POSITIVE),
            tripped: true,
        });
    }
    let mut report = GuardReport {
        verdict: Verdict::Ok,
        factor: cfg.factor,
        floor_um: cfg.floor_um,
        nonrepeating: levels,
        checks,
        bands: figures,
        trend: found,
        ..GuardReport::default()
    };
    if report.tripped() {
        report.verdict = Verdict::Refused;
        let sigma_full: Vec<f64> = (0..input.q.len())
            .map(|qi| sigma_mm.iter().map(|s| s[qi] * s[qi]).sum::<f64>().sqrt())
            .collect();
        locate(&mut report, input, &sigma_full);
    }
    report
}

/// The normalised correlation `<a, b> / (|a| |b|)` (0 for a zero signal).
pub(super) fn correlation(a: &[f64], b: &[f64]) -> f64 {
    let ab: f64 = a.iter().zip(b).map(|(x, y)| x * y).sum();
    let (aa, bb): (f64, f64) = (a.iter().map(|x| x * x).sum(), b.iter().map(|x| x * x).sum());
    if aa > 0.0 && bb > 0.0 {
        ab / (aa * bb).sqrt()
    } else {
        0.0
    }
}

/// The trend test: did an octave band's error grow over the last
/// `cfg.trend_trials` trials (this one and the ones in `history`, newest
/// first)?
///
/// For each signal and octave band ([`nonrepeating::octave_bands`]) the
/// band's mean squares `y_1..y_K` of the window's trials are tested with
/// the Mann-Kendall statistic `S = sum_{i<j} sign(y_j - y_i)`
/// ([`nonrepeating::mann_kendall_s`]). A band trends when
///
/// 1. `S >= s*`, the least threshold with `P(S >= s* | H0) <= alpha`,
///    `alpha = cfg.trend_false_alarm / (bands x signals)`;
/// 2. its RMS grew by at least `cfg.trend_min_growth` per trial (Theil-Sen
///    slope of `ln y`, at least `2 ln(1 + g)`);
/// 3. its mean square rose over the window by at least `cfg.trend_min_share`
///    of the signal's whole mean square at the window's best trial (a growth
///    the RMS figure does not feel yet is not refused yet).
///
/// **False alarms.** `H0`: the loop is stationary, its trials' errors are
/// the same repeating error plus independent, identically distributed
/// non-repeating parts, so the `y_i` of a band are i.i.d. and every one of
/// the `K!` orders of them is equally likely; `S = K(K-1)/2 - 2 I` with
/// `I` the number of inversions of the order, so `P(S >= s)` is the exact
/// Mahonian tail [`nonrepeating::mann_kendall_tail`] (no normal
/// approximation: for `K = 10` it is 5.8e-5 at `S >= 39`). Conditions 2 and
/// 3 only remove alarms, and by the union bound over the `bands x signals`
/// tests of a trial, `P(false alarm per trial) <= cfg.trend_false_alarm`
/// (default 1e-3: one per thousand trials of a stationary loop, at most).
/// The bound is for i.i.d. trials; a learning loop's consecutive errors
/// share the learned noise (`e_j` holds `-gamma n_{j-1}`), which correlates
/// the `y_i` positively (for gain 1 by `rho^2 = 1/4` between neighbours)
/// and makes runs likelier; condition 3 and the `K = 10` window keep that
/// small (tests/guard_production.rs measures the false alarms of i.i.d.
/// sequences against the bound, and of stationary learning loops).
///
/// **Detection.** A component growing at a rate `g` per trial multiplies
/// its band's mean square by `(1 + g)^2` each trial; once it dominates its
/// band the `y_i` rise monotonically and `S = K(K-1)/2`, the largest value
/// (a strictly rising run of `K` trials: about `K` trials after the onset).
pub fn trend(cfg: &GuardConfig, now: &[BandFigure], history: &[GuardReport]) -> Option<Trend> {
    let k = cfg.trend_trials;
    if history.len() + 1 < k {
        return None;
    }
    let window: Vec<&[BandFigure]> = std::iter::once(now)
        .chain(history.iter().take(k - 1).map(|r| r.bands.as_slice()))
        .collect();
    // The trials must hold the same bands (same sample rate).
    if window.iter().any(|w| {
        w.len() != now.len()
            || w.iter()
                .zip(now)
                .any(|(a, b)| a.signal != b.signal || a.band_hz != b.band_hz)
    }) {
        return None;
    }
    let tests = now.len().max(1);
    let alpha = cfg.trend_false_alarm / tests as f64;
    let threshold = nonrepeating::mann_kendall_threshold(k, alpha)?;
    let p_band = nonrepeating::mann_kendall_tail(k, threshold);
    // Oldest first.
    let series = |i: usize| -> Vec<f64> { window.iter().rev().map(|w| w[i].ms_um2).collect() };
    let total = |sig: &str| -> f64 {
        window
            .iter()
            .map(|w| {
                w.iter()
                    .filter(|b| b.signal == sig)
                    .map(|b| b.ms_um2)
                    .sum::<f64>()
            })
            .fold(f64::INFINITY, f64::min)
    };
    let mut hits: Vec<(usize, f64, i64, f64)> = vec![];
    for (i, b) in now.iter().enumerate() {
        let y = series(i);
        if y.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
            continue;
        }
        let s = nonrepeating::mann_kendall_s(&y);
        if s < threshold {
            continue;
        }
        let ln: Vec<f64> = y.iter().map(|v| v.ln()).collect();
        let slope = nonrepeating::theil_sen_slope(&ln);
        let rise = y[k - 1] - y[0];
        if slope >= 2.0 * (1.0 + cfg.trend_min_growth).ln()
            && rise >= cfg.trend_min_share * total(&b.signal)
        {
            hits.push((i, rise, s, slope));
        }
    }
    // Where it grew: the signal's shortest run of adjacent octaves holding
    // [`nonrepeating::LOCATED_SHARE`] of the rise of all its octaves over the
    // window (each octave's rise its Theil-Sen slope times the window, 0 when
    // falling), as `locate_growth` does within one trial: one octave is a
    // narrow band, more a broadband growth.
    let &(best, _, s, slope) = hits.iter().max_by(|a, b| a.1.total_cmp(&b.1))?;
    let sig = &now[best].signal;
    let idx: Vec<usize> = (0..now.len()).filter(|&i| &now[i].signal == sig).collect();
    let rises: Vec<f64> = idx
        .iter()
        .map(|&i| (nonrepeating::theil_sen_slope(&series(i)) * (k - 1) as f64).max(0.0))
        .collect();
    let (lo, hi) = nonrepeating::shortest_span(&rises, nonrepeating::LOCATED_SHARE)
        .map(|(a, b)| (idx[a], idx[b]))
        .unwrap_or((best, best));
    let y: Vec<f64> = (lo..=hi).map(series).fold(vec![0.0; k], |acc, v| {
        acc.iter().zip(v).map(|(a, b)| a + b).collect()
    });
    // The located span must itself have grown over the window: a band that
    // rose while the error around it fell (a converging loop whose octaves
    // trade places; its trials are correlated by the learned noise, beyond
    // the i.i.d. bound above) is no divergence. Seen on the flexible axis's
    // tuned DILC loop: one octave's run of rises while RMS e_z fell from
    // 0.103 to 0.073 um over the window.
    if y[k - 1] <= y[0] {
        return None;
    }
    Some(Trend {
        signal: sig.clone(),
        band_hz: [now[lo].band_hz[0], now[hi].band_hz[1]],
        trials: k,
        s,
        threshold,
        false_alarm_per_band: p_band,
        growth_per_trial: (0.5 * slope).exp() - 1.0,
        from_um: y[0].sqrt(),
        to_um: y[k - 1].sqrt(),
    })
}

/// The remedy for a trend located in `band_hz`: narrow (one octave, or all
/// of it below [`nonrepeating::LOW_BAND_HZ`], the rule `locate_growth` uses
/// within one trial) from below `LOW_BAND_HZ` is a drift being learned;
/// narrow above it, a band the model gets wrong (a cutoff below it); wider,
/// a broadband slow growth (the gain). A span from 0 Hz up to 1 kHz starts
/// in the low band but is broadband: it gets the gain, not "a narrow band".
pub(super) fn trend_remedy(band_hz: [f64; 2]) -> Remedy {
    let [lo, hi] = band_hz;
    let narrow = hi <= nonrepeating::LOW_BAND_HZ || (lo > 0.0 && hi <= 2.0 * lo);
    match narrow {
        true if lo < nonrepeating::LOW_BAND_HZ => Remedy::LowBand { band_hz },
        true => Remedy::QFilter { below_hz: lo },
        false => Remedy::LowerGain,
    }
}

/// Where the tripped signal grew and what to do about it.
pub(super) fn locate(report: &mut GuardReport, input: &GuardInput, sigma_mm: &[f64]) {
    // A sign flip explains everything else.
    if let Some(c) = report
        .checks
        .iter()
        .find(|c| c.tripped && c.against == "sign")
    {
        report.remedy = Some(Remedy::SignFlip {
            correlation: c.ratio,
            ratio: c.measured_rms_um / c.reference_rms_um.max(f64::MIN_POSITIVE),
        });
        report.growth_signal = Some(c.signal.clone());
        return;
    }
    // The trend test names its band.
    if let Some(t) = report.trend.clone() {
        report.remedy = Some(trend_remedy(t.band_hz));
        report.growth_signal = Some(t.signal.clone());
        return;
    }
    // The tripped signal that grew most over its reference.
    let Some(worst) = report
        .checks
        .iter()
        .filter(|c| c.tripped)
        .max_by(|a, b| a.ratio.total_cmp(&b.ratio))
        .cloned()
    else {
        return;
    };
    let qi = if worst.signal == "e_c" {
        0
    } else {
        input.q.len() - 1
    };
    let pick = |t: &TrialErrors<'_>| -> Vec<f64> {
        if worst.signal == "e_c" {
            t.e_c.to_vec()
        } else {
            t.e_z.to_vec()
        }
    };
    // Growth per trial over the previous one (the prediction check trips
    // first, while the growth over the previous trial is still small).
    let per_trial = report
        .checks
        .iter()
        .filter(|c| c.signal == worst.signal && c.against == "previous_trial")
        .map(|c| c.ratio)
        .next()
        .unwrap_or(worst.ratio);
    let Some(prev) = input
        .previous
        .as_ref()
        .and_then(|p| p.errors.map(|e| (p, e)))
    else {
        report.remedy = Some(Remedy::NotLocated);
        return;
    };
    let n_min = input.repeats.len().max(1).min(prev.0.trials.max(1));
    let sigma = sigma_mm[qi] / (n_min as f64).sqrt();
    let g = nonrepeating::locate_growth(&pick(&input.current), &pick(&prev.1), input.ts, sigma);
    report.remedy = Some(match &g {
        Some(g) if g.narrow && g.band_hz[0] < nonrepeating::LOW_BAND_HZ => {
            Remedy::LowBand { band_hz: g.band_hz }
        }
        Some(g) if g.narrow => Remedy::QFilter {
            below_hz: g.band_hz[0],
        },
        Some(_) if per_trial < 2.0 => Remedy::LowerGain,
        Some(_) => Remedy::CheckModel,
        None => Remedy::LowerGain,
    });
    report.growth = g;
    report.growth_signal = Some(worst.signal.clone());
}
