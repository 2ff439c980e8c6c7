//! Colour alignment before a metric: the 3x3 matrix
//! `Q = argmin_Q sum ||Q p_hat - p||^2` over the masked pixels, so that a
//! prediction `p_hat` differing from the ground truth `p` by a global colour
//! transform (intensity, white balance) is not penalised (Bi et al. 2021,
//! section 6.1).
//!
//! Solved in f64 from the normal equations `Q M = A`, with
//! `M = sum p_hat p_hat^T` and `A = sum p p_hat^T`. **Rank-deficient
//! input** (grey or constant predictions make `M` singular) gets the
//! documented fallback: `Q = A M^+ + (I - M M^+)`, the least-squares solution
//! that acts as the identity on colour directions the prediction never
//! spans. An all-black prediction thus yields `Q = I`; nothing yields NaN.

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AlignError {
    #[error("prediction has {predicted} RGB pixels, ground truth {truth}")]
    Length { predicted: usize, truth: usize },
    #[error("mask has {mask} entries for {pixels} pixels")]
    MaskLength { mask: usize, pixels: usize },
    #[error("pixel {index} is not finite")]
    NotFinite { index: usize },
}

pub type Mat3 = [[f64; 3]; 3];

const IDENTITY: Mat3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

/// Eigenvalues below this fraction of the largest are treated as zero.
pub const RANK_TOLERANCE: f64 = 1e-10;

fn mul(a: &Mat3, b: &Mat3) -> Mat3 {
    std::array::from_fn(|i| std::array::from_fn(|j| (0..3).map(|k| a[i][k] * b[k][j]).sum()))
}

/// Eigen-decomposition of a symmetric 3x3 matrix by cyclic Jacobi
/// rotations: `(eigenvalues, eigenvectors as columns)`.
fn symmetric_eigen(m: &Mat3) -> ([f64; 3], Mat3) {
    let mut a = *m;
    let mut v = IDENTITY;
    for _ in 0..64 {
        let off = a[0][1].abs() + a[0][2].abs() + a[1][2].abs();
        if off <= 1e-300 {
            break;
        }
        for (p, q) in [(0, 1), (0, 2), (1, 2)] {
            if a[p][q].abs() <= 1e-300 {
                continue;
            }
            let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
            let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
            let t = if theta == 0.0 { 1.0 } else { t };
            let c = 1.0 / (t * t + 1.0).sqrt();
            let s = t * c;
            // a <- J^T a J, v <- v J
            let rotate_columns = |m: &mut Mat3| {
                for row in m.iter_mut() {
                    let (xp, xq) = (row[p], row[q]);
                    row[p] = c * xp - s * xq;
                    row[q] = s * xp + c * xq;
                }
            };
            rotate_columns(&mut a);
            let (rp, rq) = (a[p], a[q]);
            a[p] = std::array::from_fn(|k| c * rp[k] - s * rq[k]);
            a[q] = std::array::from_fn(|k| s * rp[k] + c * rq[k]);
            rotate_columns(&mut v);
        }
    }
    ([a[0][0], a[1][1], a[2][2]], v)
}

/// `(M^+, M M^+)` of a symmetric positive semi-definite matrix.
fn pseudo_inverse(m: &Mat3) -> (Mat3, Mat3) {
    let (values, vectors) = symmetric_eigen(m);
    let largest = values.iter().copied().fold(0.0f64, f64::max);
    let mut pinv = [[0.0; 3]; 3];
    let mut projector = [[0.0; 3]; 3];
    for (k, &lambda) in values.iter().enumerate() {
        if largest <= 0.0 || lambda <= RANK_TOLERANCE * largest {
            continue;
        }
        for i in 0..3 {
            for j in 0..3 {
                let vv = vectors[i][k] * vectors[j][k];
                pinv[i][j] += vv / lambda;
                projector[i][j] += vv;
            }
        }
    }
    (pinv, projector)
}

/// The alignment matrix for RGB pixels (`[r, g, b]` per pixel), over the
/// pixels where `mask` is true (all, if `None`).
pub fn colour_alignment(
    predicted: &[[f32; 3]],
    truth: &[[f32; 3]],
    mask: Option<&[bool]>,
) -> Result<Mat3, AlignError> {
    if predicted.len() != truth.len() {
        return Err(AlignError::Length {
            predicted: predicted.len(),
            truth: truth.len(),
        });
    }
    if let Some(m) = mask
        && m.len() != predicted.len()
    {
        return Err(AlignError::MaskLength {
            mask: m.len(),
            pixels: predicted.len(),
        });
    }
    let mut a = [[0.0f64; 3]; 3];
    let mut m = [[0.0f64; 3]; 3];
    for (index, (p_hat, p)) in predicted.iter().zip(truth).enumerate() {
        if mask.is_some_and(|m| !m[index]) {
            continue;
        }
        if p_hat.iter().chain(p).any(|v| !v.is_finite()) {
            return Err(AlignError::NotFinite { index });
        }
        for i in 0..3 {
            for j in 0..3 {
                a[i][j] += f64::from(p[i]) * f64::from(p_hat[j]);
                m[i][j] += f64::from(p_hat[i]) * f64::from(p_hat[j]);
            }
        }
    }
    let (pinv, projector) = pseudo_inverse(&m);
    let fit = mul(&a, &pinv);
    Ok(std::array::from_fn(|i| {
        std::array::from_fn(|j| fit[i][j] + IDENTITY[i][j] - projector[i][j])
    }))
}

/// Applies `q` to every pixel.
pub fn apply(q: &Mat3, pixels: &mut [[f32; 3]]) {
    for p in pixels {
        let v = p.map(f64::from);
        *p = std::array::from_fn(|i| (0..3).map(|k| q[i][k] * v[k]).sum::<f64>() as f32);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &Mat3, b: &Mat3, tol: f64) -> bool {
        (0..3).all(|i| (0..3).all(|j| (a[i][j] - b[i][j]).abs() < tol))
    }

    fn colourful(n: usize) -> Vec<[f32; 3]> {
        (0..n)
            .map(|i| {
                let t = i as f32;
                [
                    (t * 0.37).sin() * 0.5 + 0.5,
                    (t * 0.11).cos() * 0.4 + 0.5,
                    ((t * 0.07).sin() * 0.3 + 0.4).abs(),
                ]
            })
            .collect()
    }

    #[test]
    fn recovers_a_known_colour_transform() {
        let q_true: Mat3 = [[1.2, 0.1, 0.0], [0.05, 0.9, 0.02], [0.0, 0.1, 1.4]];
        let predicted = colourful(500);
        let mut truth = predicted.clone();
        apply(&q_true, &mut truth);
        let q = colour_alignment(&predicted, &truth, None).unwrap();
        assert!(close(&q, &q_true, 1e-5), "{q:?}");
    }

    #[test]
    fn the_mask_limits_the_fit() {
        let predicted = colourful(200);
        let mut truth = predicted.clone();
        apply(
            &[[2.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 2.0]],
            &mut truth,
        );
        // Outside the mask the truth is garbage; the fit must ignore it.
        let mask: Vec<bool> = (0..200).map(|i| i < 150).collect();
        for p in &mut truth[150..] {
            *p = [9.0, -4.0, 1e6];
        }
        let q = colour_alignment(&predicted, &truth, Some(&mask)).unwrap();
        assert!(
            close(
                &q,
                &[[2.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 2.0]],
                1e-5
            ),
            "{q:?}"
        );
    }

    #[test]
    fn grey_predictions_fit_along_grey_and_keep_identity_elsewhere() {
        // Every predicted pixel is grey: M has rank 1.
        let predicted: Vec<[f32; 3]> = (0..100).map(|i| [i as f32 / 100.0; 3]).collect();
        let truth: Vec<[f32; 3]> = predicted
            .iter()
            .map(|p| [p[0] * 0.5, p[0] * 0.6, p[0] * 0.7])
            .collect();
        let q = colour_alignment(&predicted, &truth, None).unwrap();
        assert!(q.iter().flatten().all(|v| v.is_finite()));
        let mut aligned = predicted.clone();
        apply(&q, &mut aligned);
        for (a, t) in aligned.iter().zip(&truth) {
            for k in 0..3 {
                assert!((a[k] - t[k]).abs() < 1e-5, "{a:?} vs {t:?}");
            }
        }
        // Orthogonal to grey, Q is the identity: (1, -1, 0) maps to itself.
        let v = [1.0, -1.0, 0.0];
        let mapped: Vec<f64> = (0..3)
            .map(|i| (0..3).map(|k| q[i][k] * v[k]).sum())
            .collect();
        // Q v = A M^+ v + v - P v with v orthogonal to grey: M^+ v = 0, P v = 0.
        assert!(
            (mapped[0] - 1.0).abs() < 1e-9
                && (mapped[1] + 1.0).abs() < 1e-9
                && mapped[2].abs() < 1e-9,
            "{mapped:?}"
        );
    }

    #[test]
    fn constant_and_black_predictions_never_give_nan() {
        let black = vec![[0.0f32; 3]; 50];
        let truth = colourful(50);
        let q = colour_alignment(&black, &truth, None).unwrap();
        assert!(close(&q, &IDENTITY, 1e-12), "all black: identity, {q:?}");
        let constant = vec![[0.2f32, 0.4, 0.1]; 50];
        let q = colour_alignment(&constant, &truth, None).unwrap();
        assert!(q.iter().flatten().all(|v| v.is_finite()));
        let empty_mask = vec![false; 50];
        let q = colour_alignment(&constant, &truth, Some(&empty_mask)).unwrap();
        assert!(close(&q, &IDENTITY, 1e-12));
    }

    #[test]
    fn bad_inputs_are_typed_errors() {
        let a = colourful(4);
        assert!(matches!(
            colour_alignment(&a, &a[..3], None),
            Err(AlignError::Length { .. })
        ));
        assert!(matches!(
            colour_alignment(&a, &a, Some(&[true])),
            Err(AlignError::MaskLength { .. })
        ));
        let mut b = a.clone();
        b[2][1] = f32::INFINITY;
        assert!(matches!(
            colour_alignment(&a, &b, None),
            Err(AlignError::NotFinite { index: 2 })
        ));
    }
}
