//! The certificate of one config on one measured FRF: per line, the
//! iteration map's growth, the margins, and the verdict ([`certify_with`]).

use super::prepared::{par_map, Filters, Plant};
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
    let p = prepare(cfg, frf, learning, budget)?;
    let (method, w, ts, f) = (p.method, p.w, p.ts, &p.f);
    let gamma = learning.gain.unwrap_or(1.0);
    let form = learning.q_form;
    let mut warnings = p.warnings.clone();
    let q_cfg = cutoffs(learning, method);
    let filters = Filters::new(q_cfg.as_deref(), ts)?;
    let mut out = par_map(&p.lines, |line| {
        let a = p.as_built(line, filters.gains(line.f_hz), form, gamma)?;
        let gr = a.measured;
        let tf0 = &line.plants[0].tf;
        let (l1, l2) = eig2(tf0);
        Ok(LineFactor {
            f_hz: line.f_hz,
            verdict: line.verdict_pre.unwrap_or_else(|| Verdict::of(&gr)),
            one_step: gr.one_step,
            rho: gr.rho,
            growth: gr.growth,
            growth_trial: gr.growth_trial,
            rho_worst: a.rho_worst,
            growth_worst: a.growth_worst,
            contraction: line.plants[0].c0,
            contraction_with_q: q_cfg.as_ref().map(|_| gr.one_step),
            contraction_with_recommended_q: None,
            growth_with_recommended_q: None,
            contraction_worst: a.contraction_worst,
            spectral_radius: l1.norm().max(l2.norm()),
            f_map_gain: sv2(tf0),
            px_radius: line.rx,
            pz_radius: line.rz,
            floor_rel: line.floor_rel,
        })
    })?;
    let certified = &p.certified;
    let worst: Vec<(f64, f64, f64)> = certified
        .iter()
        .map(|&k| (out[k].f_hz, out[k].rho_worst, out[k].growth_worst))
        .collect();
    let summary = p.summary_of(&worst);
    let (cmax, cmax_hz) = certified
        .iter()
        .map(|&k| (out[k].contraction, out[k].f_hz))
        .fold(
            (f64::NEG_INFINITY, f64::NAN),
            |a, b| {
                if b.0 > a.0 {
                    b
                } else {
                    a
                }
            },
        );
    // The recommended cutoff for the config's form and gain. A plant whose
    // plain map M0 (no filter, gain 1) has G_K(M0) within the allowance
    // stays within it with any filter and gain: both forms' maps are
    // `a I + b M0` with `a, b >= 0`, `a + b <= 1`, whose powers are convex
    // combinations of `M0^i` (`i <= k`), norm at most `max(1, G_K(M0))`.
    let mut risky: Vec<(f64, &Plant)> = Vec::new();
    for &k in certified {
        for pl in &p.lines[k].plants {
            if growth_of(&pl.m0, budget, Some(GROWTH_ALLOWANCE)).growth > GROWTH_ALLOWANCE {
                risky.push((p.lines[k].f_hz, pl));
            }
        }
    }
    let unfiltered_holds = {
        let mut ok = true;
        for &(_, pl) in &risky {
            let g = pl.growth(
                ([1.0, 1.0], form, gamma),
                &w,
                budget,
                Some(GROWTH_ALLOWANCE),
            );
            if g.growth > GROWTH_ALLOWANCE {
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
            &w,
            ts,
            (form, gamma, budget),
            f[0],
            f[f.len() - 1],
        )?)
    };
    let mut recommended_growth_worst = None;
    if let Some(fc) = recommended_q_cutoff_hz {
        let q = ZeroPhaseLowPass::new(fc, ts)?;
        // Per line: the measured plant's one-step factor and growth, and
        // the largest growth over the margin.
        let per = par_map(&p.lines, |gl| {
            let qf = [q.gain(gl.f_hz); 2];
            let g0 = gl.plants[0].growth((qf, form, gamma), &w, budget, None);
            let mut worst = g0.growth;
            for pl in &gl.plants[1..] {
                // `||M|| <= 1` gives `G_K = ||M||`: below the maximum so
                // far it changes nothing.
                let (m, _) = pl.map(qf, form, gamma, &w);
                let one = sv2(&m);
                if one <= 1.0 && one <= worst {
                    continue;
                }
                worst = worst.max(pl.growth((qf, form, gamma), &w, budget, None).growth);
            }
            Ok((g0.one_step, g0.growth, worst))
        })?;
        let mut worst = 0.0f64;
        for (l, (one, growth, w_line)) in out.iter_mut().zip(per) {
            l.contraction_with_recommended_q = Some(one);
            l.growth_with_recommended_q = Some(growth);
            if l.verdict.is_certified() {
                worst = worst.max(w_line);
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
            100.0 * p.conf,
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
        diverging_bands_hz: runs(
            out.iter()
                .map(|l| (l.f_hz, l.verdict == Verdict::Diverging)),
        ),
        growing_bands_hz: runs(out.iter().map(|l| (l.f_hz, l.verdict == Verdict::Grows))),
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
        margin: p.margin,
        margin_confidence: p.conf,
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
    risky: &[(f64, &Plant)],
    w: &W2,
    ts: f64,
    (form, gamma, budget): (QForm, f64, usize),
    f_lo: f64,
    f_hi: f64,
) -> Result<f64> {
    let ok = |fc: f64| -> Result<bool> {
        let q = ZeroPhaseLowPass::new(fc, ts)?;
        for &(f_hz, pl) in risky {
            let g = q.gain(f_hz);
            let gr = pl.growth(([g, g], form, gamma), w, budget, Some(GROWTH_ALLOWANCE));
            if gr.growth > GROWTH_ALLOWANCE {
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
