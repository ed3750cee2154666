//! The part of a certificate that does not depend on the robustness
//! filter's cutoff, its form or the gain ([`prepare`]): per measured line
//! the margin's plants `G`, the plain update's map `T_f` and its weighted
//! error map, the lines the data rules out and the bands nothing is
//! certified in. `milc certify` builds it once; `milc tune`, which judges
//! some 25 cutoffs on one FRF, built all of it again for each (issue 21:
//! 5.6 s) and now asks only [`Prepared::summary`] per cutoff.

use super::*;

/// One plant within a line's margin: the plain update's map `T_f`, the
/// factors of its weighted error maps ([`Sandwich`]) and the plain
/// update's one-step factor `||M_0||`, `M_0 = W^{1/2} G T_f G^{-1}
/// W^{-1/2}`, padded 2x2 ([`W2`]).
#[derive(Debug, Clone, Copy)]
pub(super) struct Plant {
    pub tf: M2,
    pub sw: Sandwich,
    pub c0: f64,
    /// `M_0` and its eigenvalues.
    pub m0: M2,
    pub l0: (C64, C64),
}

impl Plant {
    /// The plant `g` (padded loop response) under the model `h`.
    pub fn new(h: &M2, g: &M2, w: &W2) -> Result<Self> {
        let tf = f_map2(h, g, w)?;
        let sw = Sandwich::new(g, w)?;
        let m0 = sw.of(&tf, w);
        Ok(Plant {
            tf,
            sw,
            c0: sv2(&m0),
            m0,
            l0: eig2(&m0),
        })
    }

    /// The weighted error map of the iteration as built with the filter
    /// gains `qf`, `form` and `gamma`, and its eigenvalues when they come
    /// for free. With one gain on every channel both forms' maps are `a I
    /// + b M_0` in the weighted error's coordinates (`W^{1/2} G` commutes
    /// with scalars): standard `(1 - gamma) I + gamma q M_0`, increment
    /// `(1 - gamma q) I + gamma q M_0`, with eigenvalues `a + b l_0`;
    /// formed so, a candidate cutoff costs a few flops per plant (issue
    /// 21), and the numbers agree with the products to rounding.
    pub fn map(&self, qf: [f64; 2], form: QForm, gamma: f64, w: &W2) -> (M2, Option<(C64, C64)>) {
        let n = w.n;
        if n == 2 && qf[0] != qf[1] {
            return (
                self.sw.of(&iteration_map2(&self.tf, qf, form, gamma, n), w),
                None,
            );
        }
        let b = gamma * qf[0];
        let a = match form {
            QForm::Standard => 1.0 - gamma,
            QForm::Increment => 1.0 - b,
        };
        let m = id2(n) * C64::new(a, 0.0) + self.m0 * C64::new(b, 0.0);
        let eig = if n == 2 {
            (self.l0.0 * b + a, self.l0.1 * b + a)
        } else {
            (m[(0, 0)], C64::new(0.0, 0.0))
        };
        (m, Some(eig))
    }

    /// [`growth_of`] of [`Plant::map`].
    pub fn growth(
        &self,
        (qf, form, gamma): ([f64; 2], QForm, f64),
        w: &W2,
        budget: usize,
        stop_above: Option<f64>,
    ) -> Growth {
        let (m, eig) = self.map(qf, form, gamma, w);
        growth_with(
            &m,
            sv2(&m),
            eig.unwrap_or_else(|| eig2(&m)),
            budget,
            stop_above,
        )
    }
}

/// One measured line.
#[derive(Debug, Clone)]
pub(super) struct Line {
    pub f_hz: f64,
    /// Uncertified by the data (noisy, at the floor), whatever the law.
    pub verdict_pre: Option<Verdict>,
    /// The discs `P_x`, `P_z` were moved within.
    pub rx: f64,
    pub rz: f64,
    pub floor_rel: Option<f64>,
    /// The measured plant first, then the perturbed ones; on a line the
    /// data rules out only the measured one (nothing else is looked at).
    pub plants: Vec<Plant>,
}

/// The numbers of one line as built: the measured plant's growth, and
/// the worst `rho`, `G_K` and plain one-step factor over the margin.
pub(super) struct AsBuilt {
    pub measured: Growth,
    pub rho_worst: f64,
    pub growth_worst: f64,
    pub contraction_worst: f64,
}

/// A certificate's lines and margins before any filter, form or gain.
#[derive(Debug, Clone)]
pub struct Prepared {
    pub(super) method: Method,
    pub(super) w: W2,
    pub(super) ts: f64,
    pub(super) f: Vec<f64>,
    pub(super) budget: usize,
    pub(super) margin: MarginKind,
    pub(super) conf: f64,
    pub(super) warnings: Vec<String>,
    pub(super) lines: Vec<Line>,
    /// Indices of the lines the data does not rule out.
    pub(super) certified: Vec<usize>,
    pub(super) uncertified_bands: Vec<UncertifiedBand>,
}

/// The filter of each channel of `f` at one cutoff per channel, built
/// once for all lines (`None`: no filter, gains 1).
pub(super) struct Filters(Option<Vec<ZeroPhaseLowPass>>);

impl Filters {
    pub fn new(cut: Option<&[f64]>, ts: f64) -> Result<Self> {
        Ok(Filters(match cut {
            Some(c) => Some(
                c.iter()
                    .map(|&fc| ZeroPhaseLowPass::new(fc, ts))
                    .collect::<Result<_>>()?,
            ),
            None => None,
        }))
    }

    /// The gains at a line (the second is 0 for one channel: the padding
    /// of [`W2`] makes it irrelevant).
    pub fn gains(&self, f_hz: f64) -> [f64; 2] {
        match &self.0 {
            Some(q) => [q[0].gain(f_hz), q.get(1).map_or(0.0, |q| q.gain(f_hz))],
            None => [1.0, 1.0],
        }
    }
}

/// `f` over `items`, in order, on the machine's cores (at most 4: the
/// lines are independent; issue 21). The first error in item order wins,
/// as in a plain loop.
pub(super) fn par_map<T: Sync, R: Send>(
    items: &[T],
    f: impl Fn(&T) -> Result<R> + Sync,
) -> Result<Vec<R>> {
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(4);
    if threads < 2 || items.len() < 64 {
        return items.iter().map(f).collect();
    }
    let chunk = items.len().div_ceil(threads);
    let f = &f;
    let parts: Vec<Result<Vec<R>>> = std::thread::scope(|s| {
        let hs: Vec<_> = items
            .chunks(chunk)
            .map(|c| s.spawn(move || c.iter().map(f).collect::<Result<Vec<R>>>()))
            .collect();
        hs.into_iter()
            .map(|h| h.join().expect("a certificate thread panicked"))
            .collect()
    });
    let mut out = Vec::with_capacity(items.len());
    for p in parts {
        out.extend(p?);
    }
    Ok(out)
}

/// The margin's plants and maps of every line of `frf` for the loop of
/// `cfg` and the model and weights of `learning` (its cutoff, form and
/// gain are the [`certify_with`] caller's; the gain is checked here).
pub fn prepare(
    cfg: &AxisConfig,
    frf: &MeasuredFrf,
    learning: &LearningSection,
    budget: usize,
) -> Result<Prepared> {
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
    let blocks = cfg.blocks()?;
    let model = LearningModel::new(method, &blocks, learning)?;
    let w = W2::of(&model.weights);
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
    let ks: Vec<usize> = (0..f.len()).collect();
    let lines = par_map(&ks, |&k| -> Result<Line> {
        let (px, pz) = (frf.px.value[k], frf.pz.value[k]);
        let (fx, fz) = floors[k];
        // The disc: the measurement's spread, or the floor where wider.
        let rx = radius(&frf.px, k).max(fx.map_or(0.0, |r| z95 * r * px.norm()));
        let rz = radius(&frf.pz, k).max(fz.map_or(0.0, |r| z95 * r * pz.norm()));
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
        let moved = |p: C64, r: f64| -> Vec<C64> {
            let mut v = vec![p];
            if r > 0.0 && verdict_pre.is_none() {
                v.extend(dirs.iter().map(|d| p + d * r));
            }
            v
        };
        let h = pad(&hs[k], 1.0);
        let mut plants = Vec::new();
        for pxp in moved(px, rx) {
            for &pzp in &moved(pz, rz) {
                let g = loop_response2(method, pxp, pzp, cp[k], cv[k], gi[k]);
                plants.push(Plant::new(&h, &g, &w)?);
            }
        }
        Ok(Line {
            f_hz: f[k],
            verdict_pre,
            rx,
            rz,
            floor_rel,
            plants,
        })
    })?;
    let certified: Vec<usize> = (0..lines.len())
        .filter(|&k| lines[k].verdict_pre.is_none())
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
    for [lo, hi] in runs(lines.iter().map(|l| (l.f_hz, l.verdict_pre.is_some()))) {
        let floor = lines
            .iter()
            .filter(|l| l.f_hz >= lo && l.f_hz <= hi)
            .any(|l| l.verdict_pre == Some(Verdict::UncertifiedFloor));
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
    Ok(Prepared {
        method,
        w,
        ts,
        f,
        budget,
        margin,
        conf,
        warnings,
        lines,
        certified,
        uncertified_bands: unc,
    })
}

impl Prepared {
    /// The bands nothing is certified in, with the reason (they do not
    /// depend on the law).
    pub fn uncertified_bands(&self) -> &[UncertifiedBand] {
        &self.uncertified_bands
    }

    /// Line `line` as built with the filter gains `qf`, `form`, `gamma`.
    pub(super) fn as_built(
        &self,
        line: &Line,
        qf: [f64; 2],
        form: QForm,
        gamma: f64,
    ) -> Result<AsBuilt> {
        let mut out = AsBuilt {
            measured: Growth {
                one_step: 0.0,
                rho: 0.0,
                growth: 0.0,
                growth_trial: 0,
            },
            rho_worst: 0.0,
            growth_worst: 0.0,
            contraction_worst: 0.0,
        };
        for (i, p) in line.plants.iter().enumerate() {
            let (m, eig) = p.map(qf, form, gamma, &self.w);
            out.contraction_worst = out.contraction_worst.max(p.c0);
            let one = sv2(&m);
            // A margin plant whose one-step factor is at most 1 has `G_K
            // = ||M||` and `rho <= ||M||`: when that is below both maxima
            // so far it changes neither, and its eigenvalues are not needed.
            if i > 0 && one <= 1.0 && one <= out.rho_worst && one <= out.growth_worst {
                continue;
            }
            let eig = eig.unwrap_or_else(|| eig2(&m));
            let gr = growth_with(&m, one, eig, self.budget, None);
            out.rho_worst = out.rho_worst.max(gr.rho);
            out.growth_worst = out.growth_worst.max(gr.growth);
            if i == 0 {
                out.measured = gr;
            }
        }
        Ok(out)
    }

    /// The [`Summary`] of the iteration with cutoffs `cutoff` (one per
    /// channel of `f`; `None`: no filter), `form` and `gamma`: what
    /// [`certify_with`] says of it, without the per-line report and the
    /// recommended cutoff.
    pub fn summary(&self, cutoff: Option<&[f64]>, form: QForm, gamma: f64) -> Result<Summary> {
        let filters = Filters::new(cutoff, self.ts)?;
        let worst = par_map(&self.certified, |&k| {
            let l = &self.lines[k];
            let a = self.as_built(l, filters.gains(l.f_hz), form, gamma)?;
            Ok((l.f_hz, a.rho_worst, a.growth_worst))
        })?;
        Ok(self.summary_of(&worst))
    }

    /// The summary from the certified lines' `(f_hz, rho_worst,
    /// growth_worst)`, in line order (the first of equal maxima counts).
    pub(super) fn summary_of(&self, worst: &[(f64, f64, f64)]) -> Summary {
        let argmax = |v: &dyn Fn(&(f64, f64, f64)) -> f64| -> (f64, f64) {
            worst
                .iter()
                .map(|x| (v(x), x.0))
                .fold(
                    (f64::NEG_INFINITY, f64::NAN),
                    |a, b| if b.0 > a.0 { b } else { a },
                )
        };
        let (worst_rho, worst_rho_hz) = argmax(&|x| x.1);
        let (worst_growth, worst_growth_hz) = argmax(&|x| x.2);
        Summary {
            certified: worst_growth <= GROWTH_ALLOWANCE,
            worst_rho,
            worst_rho_hz,
            worst_growth,
            worst_growth_hz,
            uncertified_bands: self.uncertified_bands.clone(),
        }
    }
}

#[cfg(test)]
mod tests;
