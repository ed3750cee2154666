//! The certificate of one config on one measured FRF: per line, the
//! iteration map's growth, the margins, and the verdict ([`certify_with`]).

use super::*;

/// Certify the config's learning iteration against a measured FRF over
/// [`DEFAULT_TRIAL_BUDGET`] trials: [`certify_with`] with the config's
/// `[learning]`.
pub fn certify(cfg: &AxisConfig, frf: &MeasuredFrf) -> Result<Certificate> {
    certify_with(cfg, frf, &cfg.learning, DEFAULT_TRIAL_BUDGET)
}

/// Certify the learning iteration that `learning` describes (method,
/// weights, `q_cutoff_hz`, `q_form`, `gain`) on the loop of `cfg` against
/// the measured FRF, over `budget` trials: per line the verdict, `rho`
/// and `G_K` as built, and the [`Summary`] (certified up to `budget`
/// trials or not, worst `rho`, worst `G_K`, uncertified bands). The entry
/// point for a command that tries candidate cutoffs, forms and gains.
pub fn certify_with(
    cfg: &AxisConfig,
    frf: &MeasuredFrf,
    learning: &LearningSection,
    budget: usize,
) -> Result<Certificate> {
    let method = learning.method;
    let gamma = learning.gain.unwrap_or(1.0);
    if !(gamma > 0.0 && gamma <= 1.0) {
        return Err(Error::Usage(format!(
            "[learning] gain must lie in (0, 1], found {gamma}"
        )));
    }
    if budget < 1 {
        return Err(Error::Usage("the trial budget must be at least 1".into()));
    }
    let form = learning.q_form;
    let blocks = cfg.blocks()?;
    let model = LearningModel::new(method, &blocks, learning)?;
    let w = &model.weights;
    let ts = blocks.ts;
    let nyq = 0.5 / ts;
    let f = frf.freq_hz().to_vec();
    if f.is_empty() {
        return Err(Error::Usage(
            "the FRF has no lines: nothing to certify".into(),
        ));
    }
    if let Some(k) = f.iter().position(|&v| v >= nyq) {
        return Err(Error::Usage(format!(
            "the FRF has a line at {} Hz, at or above the config's Nyquist frequency {nyq} Hz: was it measured at another sample rate?",
            f[k]
        )));
    }
    let mut warnings = Vec::new();
    // The margin's radii per line, absolute.
    let (margin, conf) = if frf.has_complex_std() {
        match frf.blocks {
            Some(_) => (MarginKind::FQuantile, MARGIN_CONFIDENCE),
            None => (MarginKind::Gaussian, MARGIN_CONFIDENCE),
        }
    } else if frf.has_std() {
        (MarginKind::CoherenceStd, 0.0)
    } else {
        (MarginKind::None, 0.0)
    };
    let scale = match margin {
        MarginKind::FQuantile => {
            let p = frf.blocks.expect("periods") as f64;
            f_quantile_2(2.0 * (p - 1.0), 1.0 - MARGIN_CONFIDENCE).sqrt()
        }
        MarginKind::Gaussian => floor_radius_rel(),
        MarginKind::CoherenceStd => MARGIN_SIGMAS,
        MarginKind::None => 0.0,
    };
    match margin {
        MarginKind::CoherenceStd => warnings.push(format!(
            "the FRF file has no complex standard deviation (px_se, pz_se: written by milc identify since issue 19): the margin is {MARGIN_SIGMAS} times the coherence formula's std, which underestimates the complex spread; run identify --frf again"
        )),
        MarginKind::None => warnings.push(
            "the FRF carries no standard deviation (fewer than 3 averaged periods): no margin for measurement error; measure more periods".to_string(),
        ),
        MarginKind::Gaussian => warnings.push(
            "the FRF file gives no period count (Welch averaging): the margin is the Gaussian 95 % disc of its complex standard deviation, without the small-sample F quantile".to_string(),
        ),
        MarginKind::FQuantile => {}
    }
    let radius = |p: &crate::ident::frf::Frf, k: usize| -> f64 {
        match margin {
            MarginKind::FQuantile | MarginKind::Gaussian => scale * p.se[k],
            MarginKind::CoherenceStd => scale * p.std_rel[k] * p.value[k].norm(),
            MarginKind::None => 0.0,
        }
    };
    // The encoder floor relative to the outputs, per line.
    let rel = |a: &Option<Vec<f64>>, fl: &Option<Vec<f64>>, k: usize| -> Option<f64> {
        match (a, fl) {
            (Some(a), Some(fl)) if fl[k].is_finite() => Some(fl[k] / a[k].max(f64::MIN_POSITIVE)),
            _ => None,
        }
    };
    let floors: Vec<(Option<f64>, Option<f64>)> = (0..f.len())
        .map(|k| {
            let m = rel(&frf.ym_amp, &frf.ym_floor, k);
            let t = rel(&frf.yt_amp, &frf.yt_floor, k);
            let z = match (m, t) {
                (Some(m), Some(t)) => Some((m * m + t * t).sqrt()),
                (None, t) => t,
                (m, None) => m,
            };
            (m, z)
        })
        .collect();
    if floors.iter().all(|(m, z)| m.is_none() && z.is_none()) {
        warnings.push(
            "the FRF file has no encoder levels (ym_amp .. yt_floor: written by milc identify since issue 19, periodic averaging only): lines at the encoder floor are not recognised".to_string(),
        );
    }
    let omega: Vec<f64> = f.iter().map(|v| 2.0 * std::f64::consts::PI * v).collect();
    let hs = model.h.frequency_response(&omega);
    let cp = blocks.cp.freqresp_siso(&omega);
    let cv = blocks.cv.freqresp_siso(&omega);
    let gi = blocks.gi.freqresp_siso(&omega);
    let dirs: Vec<C64> = (0..MARGIN_DIRECTIONS)
        .map(|i| {
            C64::from_polar(
                1.0,
                2.0 * std::f64::consts::PI * i as f64 / MARGIN_DIRECTIONS as f64,
            )
        })
        .collect();
    let z95 = floor_radius_rel();
    let n_in = model.input_names().len();
    let q_cfg = cutoffs(learning, method);
    let mut lines = Vec::with_capacity(f.len());
    let mut out = Vec::with_capacity(f.len());
    for k in 0..f.len() {
        let (px, pz) = (frf.px.value[k], frf.pz.value[k]);
        let (fx, fz) = floors[k];
        // The disc: the measurement's spread, or the floor where wider.
        let rx = radius(&frf.px, k).max(fx.map_or(0.0, |r| z95 * r * px.norm()));
        let rz = radius(&frf.pz, k).max(fz.map_or(0.0, |r| z95 * r * pz.norm()));
        let moved = |p: C64, r: f64| -> Vec<C64> {
            let mut v = vec![p];
            if r > 0.0 {
                v.extend(dirs.iter().map(|d| p + d * r));
            }
            v
        };
        let mut plants = Vec::new();
        for pxp in moved(px, rx) {
            for &pzp in &moved(pz, rz) {
                let g = loop_response(method, pxp, pzp, cp[k], cv[k], gi[k]);
                let tf = f_map(&hs[k], &g, w)?;
                plants.push((g, tf));
            }
        }
        let floor_rel = match (fx, fz) {
            (Some(a), Some(b)) => Some(a.max(b)),
            (a, b) => a.or(b),
        };
        let verdict_pre = if floor_rel.is_some_and(|r| r > FLOOR_MAX_REL) {
            Some(Verdict::UncertifiedFloor)
        } else if radius(&frf.px, k) > MAX_RADIUS_REL * px.norm()
            || radius(&frf.pz, k) > MAX_RADIUS_REL * pz.norm()
            || !(rx.is_finite() && rz.is_finite())
        {
            Some(Verdict::UncertifiedNoisy)
        } else {
            None
        };
        let qf = gains(q_cfg.as_deref(), n_in, f[k], ts)?;
        let (mut rho_w, mut gk_w, mut c_w) = (0.0f64, 0.0f64, 0.0f64);
        let mut measured = None;
        let mut plain = (0.0, 0.0);
        for (i, (g, tf)) in plants.iter().enumerate() {
            let t = iteration_map(tf, &qf, form, gamma);
            let m = as2(&weighted_error_map(g, &t, w)?);
            let gr = growth_of(&m, budget, None);
            let c0 = error_contraction(g, tf, w)?;
            rho_w = rho_w.max(gr.rho);
            gk_w = gk_w.max(gr.growth);
            c_w = c_w.max(c0);
            if i == 0 {
                measured = Some(gr);
                plain = (c0, sv2(&as2(tf)));
            }
            // Only the measured plant matters on an uncertified line.
            if verdict_pre.is_some() {
                break;
            }
        }
        let gr = measured.expect("the measured plant is the first");
        let tf0 = &plants[0].1;
        let (l1, l2) = eig2(&as2(tf0));
        out.push(LineFactor {
            f_hz: f[k],
            verdict: verdict_pre.unwrap_or_else(|| Verdict::of(&gr)),
            one_step: gr.one_step,
            rho: gr.rho,
            growth: gr.growth,
            growth_trial: gr.growth_trial,
            rho_worst: rho_w,
            growth_worst: gk_w,
            contraction: plain.0,
            contraction_with_q: q_cfg.as_ref().map(|_| gr.one_step),
            contraction_with_recommended_q: None,
            growth_with_recommended_q: None,
            contraction_worst: c_w,
            spectral_radius: l1.norm().max(l2.norm()),
            f_map_gain: plain.1,
            px_radius: rx,
            pz_radius: rz,
            floor_rel,
        });
        lines.push(Line { f_hz: f[k], plants });
    }
    let certified: Vec<usize> = (0..out.len())
        .filter(|&k| out[k].verdict.is_certified())
        .collect();
    if certified.is_empty() {
        return Err(Error::Usage(
            "no line of the FRF can be certified (every one too noisy or at the encoder floor): more periods or a larger excitation".into(),
        ));
    }
    // Uncertified bands: below the lowest line, runs of uncertified lines, above the highest.
    let mut unc = vec![UncertifiedBand {
        lo_hz: 0.0,
        hi_hz: f[0],
        reason: Uncertified::NotMeasured,
    }];
    // Runs of uncertified lines, whatever the reason: at the floor if
    // any of its lines is (the per-line verdicts say which).
    for [lo, hi] in runs(&out, |l| !l.verdict.is_certified()) {
        let floor = out
            .iter()
            .filter(|l| l.f_hz >= lo && l.f_hz <= hi)
            .any(|l| l.verdict == Verdict::UncertifiedFloor);
        unc.push(UncertifiedBand {
            lo_hz: lo,
            hi_hz: hi,
            reason: if floor {
                Uncertified::EncoderFloor
            } else {
                Uncertified::Noisy
            },
        });
    }
    unc.push(UncertifiedBand {
        lo_hz: f[f.len() - 1],
        hi_hz: nyq,
        reason: Uncertified::NotMeasured,
    });
    unc.sort_by(|a, b| a.lo_hz.total_cmp(&b.lo_hz));
    let argmax = |v: &dyn Fn(&LineFactor) -> f64| -> (f64, f64) {
        certified.iter().map(|&k| (v(&out[k]), out[k].f_hz)).fold(
            (f64::NEG_INFINITY, f64::NAN),
            |a, b| if b.0 > a.0 { b } else { a },
        )
    };
    let (worst_rho, worst_rho_hz) = argmax(&|l| l.rho_worst);
    let (worst_growth, worst_growth_hz) = argmax(&|l| l.growth_worst);
    let (cmax, cmax_hz) = argmax(&|l| l.contraction);
    let summary = Summary {
        certified: worst_growth <= GROWTH_ALLOWANCE,
        worst_rho,
        worst_rho_hz,
        worst_growth,
        worst_growth_hz,
        uncertified_bands: unc,
    };
    // The recommended cutoff for the config's form and gain. A plant whose
    // plain map M0 (no filter, gain 1) has G_K(M0) within the allowance
    // stays within it with any filter and gain: both forms' maps are
    // `a I + b M0` with `a, b >= 0`, `a + b <= 1`, whose powers are convex
    // combinations of `M0^i` (`i <= k`), norm at most `max(1, G_K(M0))`.
    let mut risky: Vec<(f64, &CMat, &CMat)> = Vec::new();
    for &k in &certified {
        for (g, tf) in &lines[k].plants {
            let m0 = as2(&weighted_error_map(g, tf, w)?);
            if growth_of(&m0, budget, Some(GROWTH_ALLOWANCE)).growth > GROWTH_ALLOWANCE {
                risky.push((lines[k].f_hz, g, tf));
            }
        }
    }
    let unfiltered_holds = {
        let mut ok = true;
        for &(f_hz, g, tf) in &risky {
            let _ = f_hz;
            let t = iteration_map(tf, &vec![1.0; n_in], form, gamma);
            let m = as2(&weighted_error_map(g, &t, w)?);
            if growth_of(&m, budget, Some(GROWTH_ALLOWANCE)).growth > GROWTH_ALLOWANCE {
                ok = false;
                break;
            }
        }
        ok
    };
    let recommended_q_cutoff_hz = if unfiltered_holds {
        None
    } else {
        Some(highest_cutoff(
            &risky,
            w,
            n_in,
            ts,
            (form, gamma, budget),
            f[0],
            f[f.len() - 1],
        )?)
    };
    let mut recommended_growth_worst = None;
    if let Some(fc) = recommended_q_cutoff_hz {
        let mut worst = 0.0f64;
        for (l, gl) in out.iter_mut().zip(&lines) {
            let qf = vec![q_filter_gain(l.f_hz, fc, ts)?; n_in];
            for (i, (g, tf)) in gl.plants.iter().enumerate() {
                let t = iteration_map(tf, &qf, form, gamma);
                let m = as2(&weighted_error_map(g, &t, w)?);
                let gr = growth_of(&m, budget, None);
                if i == 0 {
                    l.contraction_with_recommended_q = Some(gr.one_step);
                    l.growth_with_recommended_q = Some(gr.growth);
                }
                if !l.verdict.is_certified() {
                    break;
                }
                worst = worst.max(gr.growth);
            }
        }
        recommended_growth_worst = Some(worst);
        if fc <= f[0] {
            warnings.push(format!(
                "the recommended cutoff {fc:.3} Hz lies at or below the lowest measured line ({} Hz): learning would barely act; check the FRF and the weights",
                f[0]
            ));
        }
    }
    if let Some(l) = certified
        .iter()
        .map(|&k| &out[k])
        .filter(|l| l.verdict.holds() && l.growth_worst > GROWTH_ALLOWANCE)
        .max_by(|a, b| a.growth_worst.total_cmp(&b.growth_worst))
    {
        warnings.push(format!(
            "within the {:.0} % discs of the measured FRF the growth over {budget} trials reaches {:.3} at {:.1} Hz (measured: {:.3}): the certificate is uncertain there; more periods or a larger excitation would narrow it",
            100.0 * conf,
            l.growth_worst,
            l.f_hz,
            l.growth
        ));
    }
    let n_floor = out
        .iter()
        .filter(|l| l.verdict == Verdict::UncertifiedFloor)
        .count();
    let n_noisy = out
        .iter()
        .filter(|l| l.verdict == Verdict::UncertifiedNoisy)
        .count();
    if n_floor + n_noisy > 0 {
        warnings.push(format!(
            "{} of {} lines are not certified ({n_floor} at the encoder floor, {n_noisy} too noisy): more periods or a larger excitation there",
            n_floor + n_noisy,
            f.len()
        ));
    }
    Ok(Certificate {
        method,
        q_form: form,
        gain: gamma,
        q_cutoff_hz: q_cfg.clone(),
        trial_budget: budget,
        growth_allowance: GROWTH_ALLOWANCE,
        diverging_bands_hz: runs(&out, |l| l.verdict == Verdict::Diverging),
        growing_bands_hz: runs(&out, |l| l.verdict == Verdict::Grows),
        summary,
        contraction_max: cmax,
        contraction_max_hz: cmax_hz,
        contraction_max_with_q: q_cfg.as_ref().map(|_| {
            certified
                .iter()
                .map(|&k| out[k].one_step)
                .fold(0.0, f64::max)
        }),
        spectral_radius_max: certified
            .iter()
            .map(|&k| out[k].spectral_radius)
            .fold(0.0, f64::max),
        recommended_q_cutoff_hz,
        recommended_growth_worst,
        margin,
        margin_confidence: conf,
        blocks: frf.blocks,
        lines: out,
        warnings,
    })
}

/// The highest cutoff (3 significant digits, rounded down) at which every
/// risky plant's growth as built stays within the allowance. The growth
/// grows with the cutoff at every line in the standard form (`Q_f` scales
/// the map); bisection on a log scale finds it, and the rounded value is
/// checked again (if rounding crossed a non-monotone step, the bisection's
/// own lower end is kept).
pub(super) fn highest_cutoff(
    risky: &[(f64, &CMat, &CMat)],
    w: &Weights,
    n_in: usize,
    ts: f64,
    (form, gamma, budget): (QForm, f64, usize),
    f_lo: f64,
    f_hi: f64,
) -> Result<f64> {
    let ok = |fc: f64| -> Result<bool> {
        let q = ZeroPhaseLowPass::new(fc, ts)?;
        for &(f_hz, g, tf) in risky {
            let qf = vec![q.gain(f_hz); n_in];
            let m = as2(&weighted_error_map(
                g,
                &iteration_map(tf, &qf, form, gamma),
                w,
            )?);
            if growth_of(&m, budget, Some(GROWTH_ALLOWANCE)).growth > GROWTH_ALLOWANCE {
                return Ok(false);
            }
        }
        Ok(true)
    };
    let mut lo = (f_lo / 100.0).max(1e-3);
    if !ok(lo)? {
        return Err(Error::Numeric(format!(
            "no robustness filter cutoff down to {lo:.3} Hz makes the iteration hold on the measured plant: the model is wrong even at low frequency; identify the plant again"
        )));
    }
    let mut hi = f_hi.min(0.49 / ts);
    for _ in 0..60 {
        let mid = (lo * hi).sqrt();
        if ok(mid)? {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi / lo < 1.0 + 1e-4 {
            break;
        }
    }
    // Round down to 3 significant digits: a cutoff a user can type.
    let e = lo.log10().floor() as i32 - 2;
    let digits = (-e).max(0) as usize;
    let down = (lo / 10f64.powi(e)).floor();
    // Through text so that the value prints as typed (86.1, not 86.10000000000001).
    let typed: f64 = format!("{:.*}", digits, down * 10f64.powi(e))
        .parse()
        .unwrap_or(lo);
    Ok(if ok(typed)? { typed } else { lo })
}
