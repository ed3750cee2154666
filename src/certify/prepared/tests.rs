//! The shortcut of [`Plant::map`] (`a I + b M_0`, eigenvalues `a + b l_0`)
//! against the product it replaces (the iteration map of eq. (34)'s `T_f`,
//! then `W^{1/2} G T G^{-1} W^{-1/2}`), and [`csqrt`] against the polar
//! square root.

use super::*;
use crate::law::model::Weights;

fn c(re: f64, im: f64) -> C64 {
    C64::new(re, im)
}

/// Largest entry of `a - b` over the largest entry of `b`.
fn rel(a: &M2, b: &M2) -> f64 {
    let d = (a - b).iter().map(|v| v.norm()).fold(0.0, f64::max);
    d / b.iter().map(|v| v.norm()).fold(f64::MIN_POSITIVE, f64::max)
}

/// The two eigenvalues as a set, sorted by real part then imaginary part.
fn sorted((a, b): (C64, C64)) -> [C64; 2] {
    let mut v = [a, b];
    v.sort_by(|x, y| x.re.total_cmp(&y.re).then(x.im.total_cmp(&y.im)));
    v
}

/// A MILC-like plant (2x2, model and plant apart by a few per cent,
/// weights spread over 16 decades as on the shipped axis) and a DILC one
/// (1x1, padded), each judged with both forms, two gains and three filter
/// gains. Both routes take ~20 flops from the same doubles, through `G`
/// and `G^{-1}` (condition ~10 here): they must agree to 1e-12 relative,
/// far above rounding (1e-15) and far below any difference a formula
/// error would make (the terms `a`, `b` are O(0.1 .. 1)).
#[test]
fn plant_map_shortcut_matches_the_product() {
    let milc = Weights {
        q: vec![2e12, 2e12],
        r: vec![1e-4, 1e-4],
        s: vec![20.0, 20.0],
    };
    let h = M2::new(c(0.8, -0.3), c(-0.5, 0.1), c(0.7, -0.4), c(2.0, 0.6));
    let g = M2::new(c(0.82, -0.28), c(-0.52, 0.12), c(0.66, -0.45), c(2.1, 0.5));
    let dilc = Weights {
        q: vec![2e12],
        r: vec![1e-4],
        s: vec![20.0],
    };
    let one = c(1.0, 0.0);
    let zero = c(0.0, 0.0);
    let hd = M2::new(c(0.9, -0.2), zero, zero, one);
    let gd = M2::new(c(0.95, -0.25), zero, zero, one);
    for (h, g, w) in [(h, g, &milc), (hd, gd, &dilc)] {
        let w = W2::of(w);
        let p = Plant::new(&h, &g, &w).unwrap();
        for form in [QForm::Standard, QForm::Increment] {
            for gamma in [1.0, 0.6] {
                for q in [1.0, 0.45, 0.02] {
                    let (m, eig) = p.map([q, q], form, gamma, &w);
                    let t = iteration_map2(&p.tf, [q, q], form, gamma, w.n);
                    let want = Sandwich::new(&g, &w).unwrap().of(&t, &w);
                    assert!(
                        rel(&m, &want) < 1e-12,
                        "{form:?} {gamma} {q}: {m} vs {want}"
                    );
                    let (a, b) = (sorted(eig.unwrap()), sorted(eig2(&want)));
                    for k in 0..2 {
                        assert!(
                            (a[k] - b[k]).norm() < 1e-12 * b[1].norm().max(b[0].norm()),
                            "{form:?} {gamma} {q}: eigenvalues {a:?} vs {b:?}"
                        );
                    }
                    // The padding of a one-channel map stays zero.
                    if w.n == 1 {
                        assert_eq!(m[(1, 1)], zero);
                        assert_eq!(m[(0, 1)], zero);
                    }
                }
            }
        }
        // Different gains per channel take the product itself.
        if w.n == 2 {
            let (m, eig) = p.map([0.9, 0.3], QForm::Standard, 1.0, &w);
            let t = iteration_map2(&p.tf, [0.9, 0.3], QForm::Standard, 1.0, 2);
            assert!(eig.is_none());
            assert_eq!(m, p.sw.of(&t, &w));
        }
    }
}

/// Both roots square back to `z` (to rounding: 4 ulps of `|z|`) and equal
/// the polar root up to sign, in every quadrant and on the axes.
#[test]
fn csqrt_is_a_square_root() {
    for z in [
        c(3.0, 4.0),
        c(-3.0, 4.0),
        c(-3.0, -4.0),
        c(3.0, -4.0),
        c(-2.0, 0.0),
        c(-2.0, -0.0),
        c(0.0, 5.0),
        c(1e-200, -1e-190),
        c(1e200, 3e199),
        c(0.0, 0.0),
    ] {
        let r = csqrt(z);
        let back = r * r;
        assert!(
            (back - z).norm() <= 4.0 * f64::EPSILON * z.norm(),
            "{z}: {r}^2 = {back}"
        );
        let p = z.sqrt();
        let d = (r - p).norm().min((r + p).norm());
        assert!(d <= 4.0 * f64::EPSILON * p.norm(), "{z}: {r} vs polar {p}");
    }
}
